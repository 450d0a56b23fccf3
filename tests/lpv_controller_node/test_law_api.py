"""The control-law API: the registry resolves every kind of spec, the runner applies the limits
and reports failures in one line, the Smith predictor removes the delay from the loop."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from lpv_controller_node.law import ControlInput, ControllerConfig, LawRunner, PumpLimits
from lpv_controller_node.registry import BUILTIN, build_user_law, describe, fingerprint, resolve, slug
from map_interfaces.errors import ControlLawError, ControllerConfigError
from map_interfaces.scenario import load_scenario, parse_scenario
from scenarios.engine.closed_loop import simulate
from tests.fixtures.laws import ConstantRate, FailsAt, SeesScheduling

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = "tests.fixtures.laws"


def test_every_kind_of_spec_resolves() -> None:
    for name in BUILTIN:
        assert resolve(name)[1] == "built-in"
    assert resolve(f"{FIXTURES}:ConstantRate") == (ConstantRate, "module")
    factory, origin = resolve(f"{ROOT}/examples/minimal_law.py:MinimalPI")
    assert origin == "file" and factory.__name__ == "MinimalPI"
    assert slug(f"{ROOT}/examples/minimal_law.py:MinimalPI") == "MinimalPI"


@pytest.mark.parametrize(("spec", "needle"), [
    ("mpc", "not a known law"), ("no_such_module_xyz:Law", "cannot load"),
    (f"{FIXTURES}:Missing", "has no 'Missing'"), ("/no/such/file.py:Law", "no such file"),
    (f"{FIXTURES}:NoStep", "has no step()")])
def test_bad_specs_give_one_line_naming_the_spec(spec: str, needle: str) -> None:
    with pytest.raises(ControllerConfigError, match=needle) as exc:
        build_user_law(spec, ControllerConfig(), {})
    assert spec.split(":")[0] in str(exc.value) and "\n" not in str(exc.value)


def test_bad_parameters_are_refused_with_the_spec() -> None:
    with pytest.raises(ControllerConfigError, match="bad parameters"):
        build_user_law(f"{FIXTURES}:ConstantRate", ControllerConfig(), {"nope": 1})


def test_runner_clips_and_reports_what_was_delivered() -> None:
    cfg = ControllerConfig(limits=PumpLimits(50.0, max_slew_ml_per_h_per_s=20.0))
    run = LawRunner(ConstantRate(cfg, rate_ml_per_h=500.0), cfg)
    rates = [run.step(ControlInput(float(k), 80.0, 80.0)).rate_ml_per_h for k in range(4)]
    assert rates == [20.0, 40.0, 50.0, 50.0]  # slew, then the max
    assert run.law_input(ControlInput(4.0, 80.0, 80.0)).previous_rate_ml_per_h == 50.0


def test_a_failing_law_stops_with_one_line() -> None:
    run = LawRunner(FailsAt(ControllerConfig(), fail_at_s=3.0), ControllerConfig())
    for k in range(3):
        run.step(ControlInput(float(k), 80.0, 80.0))
    with pytest.raises(ControlLawError, match=r"'fails-at' failed at t = 3 s: ZeroDivisionError"):
        run.step(ControlInput(3.0, 80.0, 80.0))


def test_a_failing_law_in_simulate_keeps_the_rows_and_marks_incomplete(tmp_path: Path) -> None:
    from scenarios.cli import main

    out = tmp_path / "failing"
    code = main(["simulate", "paper_tracking", "--controller", f"{FIXTURES}:FailsAt",
                 "--law-param", "fail_at_s=120", "--duration-s", "300", "--out", str(out),
                 "--quiet"])
    assert code == 1
    manifest = (out / "manifest.json").read_text()
    assert '"complete": false' in manifest and "failed at t = 120 s" in manifest
    assert len((out / "timeseries.csv").read_text().splitlines()) == 1 + 120


@pytest.mark.slow
def test_describe_lists_the_parameters() -> None:
    info = describe("smith-pi")
    assert ("closed_loop_time_constant_s", "float", "35.0") in info.parameters
    proc = subprocess.run([str(Path(sys.executable).parent / "map-testbed"), "controllers"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "smith-pi" in proc.stdout and "lpv" in proc.stdout


def test_entry_point_registers_a_name(tmp_path: Path) -> None:
    """An installed package registers a law in the group map_testbed.controllers."""
    (tmp_path / "my_laws.py").write_text(textwrap.dedent('''
        class Half:
            """Half the reference deviation as a rate."""
            name = "half"
            def __init__(self, config, gain: float = 0.5):
                self.gain = gain
            def reset(self):
                pass
            def step(self, inp):
                return self.gain * (inp.reference_mmhg - inp.map_mmhg)
        '''))
    dist = tmp_path / "my_laws-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-laws\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[map_testbed.controllers]\nhalf = my_laws:Half\n")
    code = ("from lpv_controller_node.registry import available, describe\n"
            "assert 'half' in available(), available()\n"
            "print(describe('half').origin)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env={"PYTHONPATH": f"{tmp_path}:{ROOT}",
                                           "PATH": "/usr/bin:/bin", "HOME": str(tmp_path),
                                           "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "entry point"


def _constant_patient(tau_s: float) -> dict:
    doc = load_scenario("paper_tracking").model_dump(mode="json")
    doc["duration_s"] = 900.0
    doc["patient"]["constant_parameters"] = {"K_mmhg_h_per_ml": 0.5, "T_s": 200.0,
                                             "tau_s": tau_s}
    doc["controller"]["limits"]["max_rate_ml_per_h"] = 1000.0  # no saturation: a linear loop
    # noise-free MAP stays exactly at baseline for tau s after the infusion starts, which the
    # supervisor would take for a frozen monitor: this test is about the law alone
    doc["controller"]["safety"]["enabled"] = False
    return doc


def test_smith_predictor_removes_the_delay_from_the_loop() -> None:
    """With an exact model the Smith loop is the delay-free loop followed by the delay: the same
    infusion, and y(t) = y_delay-free(t - tau) (Smith 1957)."""
    tau = 30
    with_delay = simulate(parse_scenario(_constant_patient(float(tau))), "smith-pi").records
    no_delay = simulate(parse_scenario(_constant_patient(0.0)), "smith-pi").records
    u1 = np.array([r.infusion_ml_per_h for r in with_delay])
    u0 = np.array([r.infusion_ml_per_h for r in no_delay])
    y1 = np.array([r.map_true_mmhg for r in with_delay])
    y0 = np.array([r.map_true_mmhg for r in no_delay])
    assert np.max(np.abs(u1 - u0)) < 1e-9
    assert np.max(np.abs(y1[tau:] - y0[:-tau])) < 1e-9
    assert np.max(np.abs(y1[:tau] - 70.0)) < 1e-12  # nothing arrives before the delay
    assert not math.isclose(float(np.max(u0)), 0.0)


def test_built_in_laws_have_a_code_fingerprint() -> None:
    """A cohort's cache keys on it: a built-in law's code or shipped design changing must re-run
    (it used to be '' for built-ins, so edited built-ins returned stale cached runs)."""
    prints = {name: fingerprint(name) for name in ("lpv", "smith-pi", "lpv-2dof")}
    assert all(len(v) == 64 for v in prints.values()), prints
    assert len(set(prints.values())) == 3  # control.py, smith.py, two_dof.py
    assert fingerprint("lpv") == fingerprint("pi")  # same module (control.py)
    import hashlib

    pkg = ROOT / "lpv_controller_node"
    # the PI reads no design file: its source alone (a new gain grid must not re-run PI cohorts)
    assert fingerprint("pi") == hashlib.sha256((pkg / "control.py").read_bytes()).hexdigest()
    assert fingerprint("lpv-2dof") == hashlib.sha256(
        (pkg / "two_dof.py").read_bytes() + (pkg / "data" / "lpv_2dof_design.json").read_bytes()
    ).hexdigest()


@pytest.mark.parametrize("source", ["oracle", "estimator"])
def test_a_law_receives_the_scheduling_and_its_uncertainty(source: str) -> None:
    """The law's K, T, tau and their sd are the recorded scheduling: the estimator's estimate
    and sd on estimates; on the oracle the true values (this scenario has no oracle error)
    with sd 0."""
    import lpv_controller_node.step as step

    sc = load_scenario(ROOT / "scenarios" / "paper_tracking.yaml").with_overrides(
        duration_s=400.0, scheduling={"source": source})
    laws: list[SeesScheduling] = []
    build = step.build_user_law

    def keep(spec: str, config: ControllerConfig, params: dict[str, object]) -> object:
        law = build(spec, config, params)
        laws.append(law)  # type: ignore[arg-type]
        return law

    step.build_user_law = keep  # type: ignore[assignment]
    try:
        result = simulate(sc, f"{FIXTURES}:SeesScheduling")
    finally:
        step.build_user_law = build  # type: ignore[assignment]
    assert result.complete and len(laws) == 1
    seen = {inp.t_s: inp for inp in laws[0].seen}
    assert len(seen) == len(result.records) == 400
    for rec in result.records:
        inp = seen[rec.t_s]
        assert (inp.K_mmhg_h_per_ml, inp.T_s, inp.tau_s) == (
            rec.K_est_mmhg_h_per_ml, rec.T_est_s, rec.tau_est_s)
        assert (inp.K_sd_mmhg_h_per_ml, inp.T_sd_s, inp.tau_sd_s) == (
            rec.K_sd_mmhg_h_per_ml, rec.T_sd_s, rec.tau_sd_s)
    sds = np.array([[r.K_sd_mmhg_h_per_ml, r.T_sd_s, r.tau_sd_s] for r in result.records])
    if source == "oracle":
        assert not sds.any()
        assert all(r.K_est_mmhg_h_per_ml == r.K_mmhg_h_per_ml for r in result.records)
    else:
        assert (sds > 0).all()
        assert sds[-1, 0] < sds[0, 0]  # 400 s of infusion at 30 ml/h: K is learnt
