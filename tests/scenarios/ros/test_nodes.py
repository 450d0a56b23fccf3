"""Parameters (--params-file, --ros-args -p), namespaces (two beds), a killed node, the CLI."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from map_interfaces.names import CONTROLLER_NODE, PATIENT_NODE, RUNNER_NODE
from map_interfaces.scenario import load_scenario, parse_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.results import read_manifest, read_timeseries
from scenarios.ros.harness import Harness, run_scenario
from scenarios.ros.processes import DomainLock

from .conftest import write_scenario

pytestmark = pytest.mark.ros

# The console script of the environment under test (CI does not put the venv's bin on PATH).
MAP_TESTBED = str(Path(sys.executable).parent / "map-testbed")


def _assert_matches_simulate(run_dir: Path, scenario_data: dict, kind: str) -> None:
    reference = simulate(parse_scenario(scenario_data), kind)
    series = read_timeseries(run_dir)
    for name in ("map_mmhg", "map_true_mmhg", "infusion_ml_per_h", "T_s", "tau_est_s"):
        ref = np.array([getattr(r, name) for r in reference.records])
        assert np.max(np.abs(series[name] - ref)) <= 1e-9, name


def test_params_file_overrides(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "overrides"
    result = run_scenario(
        short_scenario, out, controller="pi", record=False, plots=False, timeout_s=120,
        node_params={PATIENT_NODE: {"patient.T0_s": 0.0, "oracle_error.tau_scale": 0.5},
                     CONTROLLER_NODE: {"controller.limits.max_rate_ml_per_h": 15.0}})
    assert result.ok, result.message
    series = read_timeseries(out)
    assert np.all(series["T_s"] == 100.0)  # T0 = 0: the printed law pins T at T_min
    np.testing.assert_array_equal(series["tau_est_s"], 0.5 * series["tau_s"])
    assert series["infusion_ml_per_h"].max() <= 15.0
    assert series["infusion_ml_per_h"].max() == 15.0  # the limit is reached
    data = load_scenario(short_scenario).model_dump(mode="json")
    data["patient"]["T0_s"] = 0.0
    data["oracle_error"]["tau_scale"] = 0.5
    data["controller"]["limits"]["max_rate_ml_per_h"] = 15.0
    _assert_matches_simulate(out, data, "pi")
    manifest = read_manifest(out)
    assert manifest["scenario"]["patient"]["T0_s"] == 0.0  # the effective scenario is recorded


def _node_cmd(module: str, *ros_args: str) -> list[str]:
    return [sys.executable, "-m", module, "--ros-args", *ros_args]


def test_ros_args_p_and_namespace(short_scenario: Path, tmp_path: Path,
                                  ros_env: dict[str, str]) -> None:
    """The console-script way: three processes with ``-p`` and ``-r __ns:=``."""
    out = tmp_path / "bed9"
    sc = f"scenario_file:={short_scenario}"
    ns = "__ns:=/bed9"
    cmds = {
        PATIENT_NODE: _node_cmd("map_patient_node.node", "-p", sc, "-p", "seed:=11", "-r", ns),
        CONTROLLER_NODE: _node_cmd("lpv_controller_node.node", "-p", sc, "-p", "control_law:=pi",
                              "-p", "controller.limits.max_rate_ml_per_h:=12.0", "-r", ns),
        RUNNER_NODE: _node_cmd("scenarios.ros.runner_node", "-p", sc, "-p", f"out_dir:={out}",
                          "-p", "duration_s:=80.0", "-p", "plots:=false", "-r", ns),
    }
    procs = {n: subprocess.Popen(c, env=ros_env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, start_new_session=True)
             for n, c in cmds.items()}
    try:
        logs = {n: p.communicate(timeout=90)[0].decode() for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    assert {n: p.returncode for n, p in procs.items()} == {PATIENT_NODE: 0, CONTROLLER_NODE: 0,
                                                           RUNNER_NODE: 0}, logs
    series = read_timeseries(out)
    assert len(series["t_s"]) == 80
    assert series["infusion_ml_per_h"].max() <= 12.0
    manifest = read_manifest(out)
    assert manifest["seed"] == 11 and manifest["ros"]["namespace"] == "/bed9"
    from scenarios.ros.recording import read_messages

    topics = {t for t, _, _ in read_messages(out / "recording.mcap")}
    assert "/bed9/map" in topics and "/clock" in topics


def test_bad_parameter_fails_at_start_naming_it(short_scenario: Path,
                                                ros_env: dict[str, str]) -> None:
    bad = subprocess.run(
        _node_cmd("map_patient_node.node", "-p", f"scenario_file:={short_scenario}",
                  "-p", "oracle_error.K_scale:=0.0"),
        env=ros_env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "oracle_error.K_scale" in bad.stderr
    missing = subprocess.run(_node_cmd("lpv_controller_node.node"), env=ros_env,
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "scenario_file" in missing.stderr


def test_two_beds_side_by_side_without_crosstalk(tmp_path: Path) -> None:
    s1 = write_scenario(tmp_path / "bed1.yaml", seed=1, duration_s=120.0)
    s2 = write_scenario(tmp_path / "bed2.yaml", seed=2, duration_s=120.0,
                        reference=[{"t_s": 0, "map_mmhg": 70}, {"t_s": 5, "map_mmhg": 90}])
    lock = DomainLock()  # both beds in ONE domain: only the namespace separates them
    try:
        with Harness(s1, tmp_path / "r1", controller="pi", namespace="/bed1",
                     domain_id=lock.domain_id, record=False, plots=False) as h1, \
             Harness(s2, tmp_path / "r2", controller="pi", namespace="/bed2",
                     domain_id=lock.domain_id, record=False, plots=False) as h2:
            r1, r2 = h1.wait(120), h2.wait(120)
    finally:
        lock.release()
    assert r1.ok, r1.message
    assert r2.ok, r2.message
    for run_dir, path in ((tmp_path / "r1", s1), (tmp_path / "r2", s2)):
        _assert_matches_simulate(run_dir, load_scenario(path).model_dump(mode="json"), "pi")


def test_killed_node_is_reported(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    with Harness(short_scenario, out, controller="pi", real_time_factor=40.0,
                 watchdog_timeout_s=2.0, plots=False) as h:
        csv = out / "timeseries.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if csv.exists() and len(csv.read_text().splitlines()) > 10:
                break
            time.sleep(0.05)
        h.kill(CONTROLLER_NODE, signal.SIGKILL)
        result = h.wait(60)
    assert not result.ok
    assert "lpv_controller_node died during the run (killed by SIGKILL)" in result.message
    assert "watchdog: lpv_controller_node did not answer step" in result.message
    manifest = read_manifest(out)
    assert manifest["complete"] is False
    assert "lpv_controller_node" in manifest["reason"]
    assert result.node_returncodes[PATIENT_NODE] == 0  # the patient left cleanly on 'failed'


def test_cli_run_and_clear_errors(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    ok = subprocess.run([MAP_TESTBED, "run", str(short_scenario), "--out", str(out),
                         "--controller", "pi", "--duration-s", "40"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert read_manifest(out)["complete"] is True
    bad = subprocess.run([MAP_TESTBED, "run", "no_such_scenario", "--out", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no_such_scenario" in bad.stderr
