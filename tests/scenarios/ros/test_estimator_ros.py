"""The fourth process: a run scheduled on the estimator across four processes equals the in-process
run, the estimates are recorded, a killed estimator is named, and nothing outlives the launcher."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from map_interfaces.names import CONTROLLER_NODE, ESTIMATOR_NODE, PATIENT_NODE, RUNNER_NODE
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.results import read_manifest, read_timeseries
from scenarios.ros.harness import Harness, run_scenario
from scenarios.ros.recording import read_messages
from tests.scenarios.ros.conftest import write_scenario
from tests.scenarios.ros.test_run import _max_abs_diff
from tests.scenarios.ros.test_stopping import processes_of, wait_gone, wait_rows

pytestmark = pytest.mark.ros
ESTIMATED = {"scheduling": {"source": "estimator"}}


@pytest.fixture
def estimated_scenario(tmp_path: Path) -> Path:
    return write_scenario(tmp_path / "ros_short_estimated.yaml", **ESTIMATED)


@pytest.mark.parametrize("law", ["lpv", "lpv-2dof"])
def test_four_processes_match_simulate(law: str, estimated_scenario: Path, tmp_path: Path) -> None:
    """An LPV on the estimator: the same series as in-process to 1e-9 (the MAP stays in the band
    that crosses the wire exactly), the estimate of every step in the recording. lpv-2dof also
    uses the estimate's sd (its cautious delay), so its sd crosses the wire as in-process."""
    out = tmp_path / "four"
    result = run_scenario(estimated_scenario, out, controller=law, timeout_s=180)
    assert result.ok, result.message
    assert result.node_returncodes == {PATIENT_NODE: 0, ESTIMATOR_NODE: 0, CONTROLLER_NODE: 0,
                                       RUNNER_NODE: 0}
    reference = simulate(load_scenario(estimated_scenario), law)
    diffs = _max_abs_diff(out, reference.records)
    worst = max(diffs, key=lambda k: diffs[k])
    assert diffs[worst] <= 1e-9, f"{worst} differs by {diffs[worst]}"
    series = read_timeseries(out)
    assert set(series["scheduling_source"]) == {"estimator"} and series["tau_sd_s"].min() > 0
    estimates = [m for t, _, m in read_messages(out / "recording.mcap")
                 if t == "/scheduling/estimate"]
    assert [m.header.stamp.sec for m in estimates] == list(range(len(series["t_s"])))
    got = [dict(zip(m.name, m.position, strict=True))["tau_s"] for m in estimates]
    np.testing.assert_array_equal(got, series["tau_est_s"])
    assert (out / "estimation.png").exists() and "estimation" in (out / "metrics.json").read_text()


def test_oracle_runs_start_no_estimator(short_scenario: Path, tmp_path: Path) -> None:
    h = Harness(short_scenario, tmp_path / "oracle", controller="pi")
    assert ESTIMATOR_NODE not in h.nodes
    assert ESTIMATOR_NODE in Harness(write_scenario(tmp_path / "e.yaml", **ESTIMATED),
                                     tmp_path / "est", controller="pi").nodes


def test_killed_estimator_is_named(estimated_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    with Harness(estimated_scenario, out, controller="pi", real_time_factor=40.0,
                 watchdog_timeout_s=2.0, plots=False) as h:
        wait_rows(out / "timeseries.csv", 10)
        h.kill(ESTIMATOR_NODE, signal.SIGKILL)
        result = h.wait(60)
    assert not result.ok
    assert f"{ESTIMATOR_NODE} died during the run (killed by SIGKILL)" in result.message
    assert f"watchdog: {ESTIMATOR_NODE} did not answer step" in result.message
    assert f"({CONTROLLER_NODE} waits for it)" in result.message
    assert read_manifest(out)["complete"] is False


def test_killed_launcher_takes_the_estimator_along(estimated_scenario: Path,
                                                   tmp_path: Path) -> None:
    """SIGKILL to `map-testbed run` (no chance to clean up): the lifeline stops all four."""
    out = tmp_path / "lifeline"
    cli = str(Path(sys.executable).parent / "map-testbed")
    launcher = subprocess.Popen([cli, "run", str(estimated_scenario), "--controller", "pi",
                                 "--real-time-factor", "20", "--out", str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
    try:
        wait_rows(out / "timeseries.csv", 10)
        assert len(processes_of(str(out))) >= 4  # patient, estimator, controller, runner
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(10)
        assert not wait_gone(str(out), 15.0)
    finally:
        for pid in processes_of(str(out)):
            subprocess.run(["kill", "-9", str(pid)], check=False)
        if launcher.poll() is None:
            launcher.kill()
    time.sleep(0.5)
    assert read_manifest(out)["complete"] is False
