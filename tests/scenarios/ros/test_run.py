"""Full short runs across three processes: result folder, determinism, recording, Ctrl-C."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from map_interfaces.names import RUNNER_NODE
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.engine.results import read_manifest, read_timeseries
from scenarios.ros.harness import Harness, run_scenario
from scenarios.ros.recording import read_messages

pytestmark = pytest.mark.ros


def _max_abs_diff(run_dir: Path, records: list[StepRecord]) -> dict[str, float]:
    series = read_timeseries(run_dir)
    diffs = {}
    for i, name in enumerate(StepRecord.columns()):
        ref = [r.row()[i] for r in records]
        if isinstance(ref[0] if ref else 0.0, str):  # mode, faults, alarms
            got = [("" if isinstance(v, float) and np.isnan(v) else str(v))
                   for v in series[name]]
            assert got == [str(v) for v in ref], name
            continue
        a = np.asarray(series[name], dtype=float)
        b = np.asarray(ref, dtype=float)
        assert a.shape == b.shape, name
        diffs[name] = float(np.max(np.abs(a - b))) if len(a) else 0.0
    return diffs


def test_full_short_run_writes_result_folder(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = run_scenario(short_scenario, out, controller="pi", timeout_s=120)
    assert result.ok, result.message
    assert result.node_returncodes == {"map_patient_node": 0, "lpv_controller_node": 0,
                                       "scenario_runner_node": 0}
    for name in ("manifest.json", "timeseries.csv", "metrics.json", "summary.md",
                 "map_infusion.png", "scheduling.png", "recording.mcap"):
        assert (out / name).exists(), name
    manifest = read_manifest(out)
    assert manifest["complete"] is True
    assert manifest["path"] == "ros2-three-process"
    assert manifest["n_steps_written"] == 150
    assert json.loads((out / "metrics.json").read_text())["complete"] is True


@pytest.mark.parametrize("kind", ["pi", "lpv"])
def test_three_processes_match_simulate(kind: str, short_scenario: Path, tmp_path: Path) -> None:
    scenario = load_scenario(short_scenario)
    result = run_scenario(short_scenario, tmp_path / kind, controller=kind, record=False,
                          plots=False, timeout_s=120)
    assert result.ok, result.message
    reference = simulate(scenario, kind)
    assert reference.complete
    diffs = _max_abs_diff(tmp_path / kind, reference.records)
    worst = max(diffs, key=lambda k: diffs[k])
    assert diffs[worst] <= 1e-9, f"{worst} differs by {diffs[worst]}"


def test_recording_reads_back(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec"
    result = run_scenario(short_scenario, out, controller="pi", plots=False, timeout_s=120,
                          scenario_overrides={"duration_s": 60.0})
    assert result.ok, result.message
    from mcap.reader import make_reader

    with (out / "recording.mcap").open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert summary is not None
    encodings = {c.message_encoding for c in summary.channels.values()}
    assert encodings == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    messages = read_messages(out / "recording.mcap")
    counts: dict[str, int] = {}
    for topic, _, _ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    for topic in ("/clock", "/scenario/step", "/map", "/scheduling", "/patient/truth",
                  "/infusion_rate", "/controller/status"):
        assert counts.get(topic) == 60, (topic, counts)
    for topic in ("/patient/info", "/controller/info", "/runner/info"):
        assert counts.get(topic, 0) >= 1, topic
    series = read_timeseries(out)
    maps = [m for t, _, m in messages if t == "/map"]
    got = np.array([m.fluid_pressure / 133.322387415 for m in maps])
    np.testing.assert_allclose(got, series["map_mmhg"], rtol=0, atol=1e-12)
    rates = [m.position[0] for t, _, m in messages if t == "/infusion_rate"]
    assert rates == list(series["infusion_ml_per_h"])
    stamps = [m.header.stamp.sec for t, _, m in messages if t == "/map"]
    assert stamps == list(range(60))


def test_ctrl_c_on_runner_marks_folder_incomplete(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    with Harness(short_scenario, out, controller="pi", real_time_factor=50.0) as h:
        csv = out / "timeseries.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if csv.exists() and len(csv.read_text().splitlines()) > 5:
                break
            time.sleep(0.1)
        h.procs[RUNNER_NODE].send_signal(signal.SIGINT)
        result = h.wait(60)
    assert result.returncode == 130, result.message
    manifest = read_manifest(out)
    assert manifest["complete"] is False
    assert "interrupted" in manifest["reason"]
    assert 0 < manifest["n_steps_written"] < 150
    # the recording was flushed and is readable
    messages = read_messages(out / "recording.mcap")
    assert any(t == "/map" for t, _, _ in messages)
