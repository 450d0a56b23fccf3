"""`map-testbed simulate` and `report` from the command line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios.cli import main
from scenarios.engine.results import read_timeseries

REQUIRED_COLUMNS = {"t_s", "map_mmhg", "map_true_mmhg", "reference_mmhg", "infusion_ml_per_h",
                    "K_mmhg_h_per_ml", "T_s", "tau_s"}


def test_simulate_writes_a_complete_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["simulate", "paper_tracking", "--controller", "pi", "--out", str(out),
                 "--quiet"]) == 0
    for name in ("manifest.json", "timeseries.csv", "metrics.json", "map_infusion.png",
                 "scheduling.png", "summary.md"):
        assert (out / name).exists(), name
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is True and manifest["n_steps_written"] == 3600
    series = read_timeseries(out)
    assert REQUIRED_COLUMNS <= set(series)
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("mean_rise_time_s", "mean_settling_time_s", "max_overshoot_pct", "iae_mmhg_s",
                "time_in_band_fraction", "time_below_hypotension_s", "total_drug_ml"):
        assert key in metrics


@pytest.mark.slow
def test_report_overlays_runs(tmp_path: Path) -> None:
    dirs = []
    for kind in ("pi", "manual"):
        d = tmp_path / kind
        assert main(["simulate", "paper_tracking", "--controller", kind, "--out", str(d),
                     "--duration-s", "600", "--quiet"]) == 0
        dirs.append(str(d))
    assert main(["report", *dirs, "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "comparison.md").read_text()
    assert "PI (in-process)" in md and "MANUAL (in-process)" in md
    assert (tmp_path / "rep" / "comparison.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("content", "field"),
    [
        ("name: x\nduration_s: -5\nreference: [{t_s: 0, map_mmhg: 80}]\n", "duration_s"),
        ("name: x\nduration_s: 60\nreference: [{t_s: 0, map_mmhg: 80}]\ncontrollers: []\n",
         "controllers"),
        ("name: x\nduration_s: 60\nreference: [{t_s: 0, map_mmhg: 80}, {t_s: 50, map_mmhg: 80},"
         " {t_s: 10, map_mmhg: 80}]\n", "reference"),
    ],
)
@pytest.mark.slow
def test_invalid_scenario_exits_non_zero_with_one_line(tmp_path: Path, content: str,
                                                       field: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(content)
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "simulate", str(p), "--out",
                           str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"field '{field}'" in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()  # nothing half-started


@pytest.mark.slow
def test_interrupted_run_leaves_an_incomplete_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "simulate", "paper_tracking",
                             "--controller", "pi", "--out", str(out), "--duration-s", "3000000",
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=dict(os.environ))
    csv = out / "timeseries.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if csv.exists() and csv.stat().st_size > 50_000:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is False
    assert "interrupted" in manifest["reason"]
    assert 0 < manifest["n_steps_written"] < 3000000
    assert len(read_timeseries(out)["t_s"]) == manifest["n_steps_written"]
    assert (out / "summary.md").read_text().count("INCOMPLETE") >= 1
