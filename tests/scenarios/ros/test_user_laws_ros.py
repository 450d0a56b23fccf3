"""Bring your own controller across processes: a user law hosted by the controller node, an
outside controller node written from docs/controllers.md, a failing law, and an echo that
follows the publishers' QoS."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.law_options import with_law_params
from scenarios.engine.results import read_manifest, read_timeseries
from scenarios.ros.harness import Harness, run_scenario

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[3]
MINIMAL = f"{ROOT}/examples/minimal_law.py:MinimalPI"
COLUMNS = ("infusion_ml_per_h", "map_mmhg", "map_true_mmhg", "delivered_ml_per_h")


def _in_process(scenario_path: Path, law: str, **params: float) -> dict[str, np.ndarray]:
    scenario = with_law_params(load_scenario(scenario_path), {law: params} if params else {})
    rec = simulate(scenario, law).records
    return {c: np.array([getattr(r, c) for r in rec]) for c in COLUMNS}


def test_user_law_hosted_by_the_controller_node(short_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "hosted"
    scenario = with_law_params(load_scenario(short_scenario), {MINIMAL: {"kp": 5.0}})
    result = run_scenario(short_scenario, out, controller=MINIMAL, plots=False,
                          scenario_overrides={"controller": scenario.controller.model_dump(
                              mode="json")})
    assert result.ok, result.message
    got, want = read_timeseries(out), _in_process(short_scenario, MINIMAL, kp=5.0)
    for c in COLUMNS:
        assert np.max(np.abs(got[c] - want[c])) == 0.0, c
    assert read_manifest(out)["controller"] == MINIMAL


def test_outside_controller_node_equals_the_same_law_in_process(short_scenario: Path,
                                                                 tmp_path: Path) -> None:
    out = tmp_path / "outside"
    result = run_scenario(short_scenario, out, plots=False, external_controller="my_controller",
                          external_command=[sys.executable, str(ROOT / "examples" /
                                                                "outside_controller.py")])
    assert result.ok, result.message
    got, want = read_timeseries(out), _in_process(short_scenario, MINIMAL)
    assert len(got["t_s"]) == load_scenario(short_scenario).n_steps
    for c in COLUMNS:
        assert np.max(np.abs(got[c] - want[c])) <= 1e-9, c
    assert set(got["mode"]) == {"external"}
    manifest = read_manifest(out)
    assert manifest["complete"] is True and manifest["controller"] == "my_controller"
    assert (out / "logs" / "my_controller.log").exists()


def test_a_failing_law_fails_the_run_quickly_with_its_message(short_scenario: Path,
                                                               tmp_path: Path) -> None:
    out = tmp_path / "failing"
    spec = "tests.fixtures.laws:FailsAt"
    scenario = with_law_params(load_scenario(short_scenario), {spec: {"fail_at_s": 40.0}})
    started = time.monotonic()
    result = run_scenario(short_scenario, out, controller=spec, plots=False, watchdog_timeout_s=60,
                          scenario_overrides={"controller": scenario.controller.model_dump(
                              mode="json")}, extra_env={"PYTHONPATH": str(ROOT)})
    assert not result.ok
    assert "failed at t = 40 s: ZeroDivisionError" in result.message, result.message
    assert time.monotonic() - started < 30  # not the 60 s watchdog
    manifest = read_manifest(out)
    assert manifest["complete"] is False and manifest["n_steps_written"] == 40


_ECHO = str(Path(sys.executable).parent / "map-testbed")


def test_late_echo_gets_the_latched_transitions(short_scenario: Path, tmp_path: Path) -> None:
    """echo follows the publishers' QoS: controller/mode is transient local, so a console started
    after the first transitions still prints them (like ros2 topic echo)."""
    import os

    out = tmp_path / "late"
    with Harness(short_scenario, out, controller="pi", real_time_factor=5.0, plots=False) as h:
        csv = out / "timeseries.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (csv.exists() and
                                                   len(csv.read_text().splitlines()) > 5):
            time.sleep(0.1)
        env = dict(os.environ, ROS_DOMAIN_ID=str(h.domain_id),
                   ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        echo = subprocess.run([_ECHO, "echo", "controller/mode", "--count", "2",
                               "--timeout-s", "20"], capture_output=True, text=True, env=env,
                              timeout=60)
        h.interrupt_runner()
        h.wait(30)
    assert echo.returncode == 0, echo.stderr
    assert "not started" in echo.stdout and "first valid measurement" in echo.stdout
