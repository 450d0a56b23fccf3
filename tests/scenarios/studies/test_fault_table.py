"""Fault injection and the fault scenarios' pass criteria (in-process closed loop)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from map_interfaces.scenario import FaultSpec, load_scenario
from map_interfaces.values import SchedulingParameters
from map_patient_node.faults import FaultInjector
from scenarios.engine.closed_loop import simulate
from scenarios.studies.fault_table import _rejected_not_integrated, evaluate, fault_scenarios, run_fault_table

CASES = [(p, kind) for p in fault_scenarios() for kind in load_scenario(p).controllers]


def test_one_fault_scenario_per_kind_is_shipped() -> None:
    kinds = {f.kind for p in fault_scenarios() for f in load_scenario(p).faults}
    assert kinds == {"sensor_dropout", "frozen_value", "spike", "nan_burst", "transducer_offset",
                     "pump_occlusion", "scheduling_bias"}


@pytest.mark.parametrize(("path", "kind"), CASES, ids=[f"{p.stem}-{k}" for p, k in CASES])
def test_fault_scenario_meets_its_pass_criteria(path: Path, kind: str) -> None:
    scenario = load_scenario(path)
    outcome = evaluate(scenario, kind, simulate(scenario, kind).records)
    failed = [c for c in outcome.checks if not c.passed]
    assert not failed, failed


def test_criteria_fail_when_the_fault_is_not_injected() -> None:
    scenario = load_scenario("sensor_dropout")
    clean = scenario.with_overrides(faults=[])
    outcome = evaluate(scenario, "pi", simulate(clean, "pi").records)
    assert not outcome.passed
    assert {c.name for c in outcome.checks if not c.passed} >= {"alarm:stale_measurement",
                                                                "fallback_within_s"}


def test_an_absent_alarm_that_is_raised_fails() -> None:
    """``absent_alarms`` catches a false alarm: spike raises ``spike``, so forbidding it fails."""
    scenario = load_scenario("spike")
    records = simulate(scenario, "pi").records
    assert evaluate(scenario, "pi", records).passed
    strict = scenario.with_overrides(expect=scenario.expect.model_copy(
        update={"absent_alarms": ["spike"]}))
    failed = {c.name for c in evaluate(strict, "pi", records).checks if not c.passed}
    assert failed == {"no_alarm:spike"}


def test_integration_check_detects_an_integrated_rejection() -> None:
    scenario = load_scenario("nan_burst")
    rec = simulate(scenario, "pi").records
    assert _rejected_not_integrated(rec)
    i = next(i for i, r in enumerate(rec) if "non_finite_measurement" in r.alarms)
    tampered = list(rec)
    tampered[i + 1] = dataclasses.replace(rec[i + 1], x_e_mmhg_s=rec[i + 1].x_e_mmhg_s + 1.0)
    assert not _rejected_not_integrated(tampered)


def test_injector_sensor_faults() -> None:
    inj = FaultInjector([FaultSpec(kind="sensor_dropout", start_s=2, duration_s=2)], 1.0)
    assert [inj.sensor(float(t), 80.0 + t) for t in range(5)] == [
        (0.0, 80.0), (1.0, 81.0), (1.0, 81.0), (1.0, 81.0), (4.0, 84.0)]
    inj = FaultInjector([FaultSpec(kind="frozen_value", start_s=2, duration_s=2)], 1.0)
    assert [inj.sensor(float(t), 80.0 + t)[1] for t in range(5)] == [80, 81, 81, 81, 84]
    inj = FaultInjector([FaultSpec(kind="spike", start_s=1, spike_mmhg=50, spike_interval_s=2)], 1.0)
    assert [inj.sensor(float(t), 80.0)[1] for t in range(5)] == [80, 130, 80, 130, 80]
    inj = FaultInjector([FaultSpec(kind="nan_burst", start_s=1, duration_s=1),
                         FaultSpec(kind="transducer_offset", start_s=0, offset_mmhg=-3)], 1.0)
    values = [inj.sensor(float(t), 80.0)[1] for t in range(3)]
    assert values[0] == 77.0 and math.isnan(values[1]) and values[2] == 77.0


def test_injector_pump_and_scheduling_faults() -> None:
    inj = FaultInjector([FaultSpec(kind="pump_occlusion", start_s=5, duration_s=5,
                                   delivered_fraction=0.25),
                         FaultSpec(kind="scheduling_bias", start_s=0, K_scale=0.5, tau_bias_s=-40)],
                        1.0)
    assert inj.pump(4.0, 40.0) == 40.0 and inj.pump(5.0, 40.0) == 10.0 and inj.pump(10.0, 40.0) == 40.0
    rho = inj.scheduling(0.0, SchedulingParameters(0.6, 200.0, 30.0))
    assert rho == SchedulingParameters(0.3, 200.0, 0.0)
    assert inj.active_kinds(6.0) == "pump_occlusion|scheduling_bias"


def test_fault_table_is_generated(tmp_path: Path) -> None:
    paths = [p for p in fault_scenarios() if p.stem in ("spike", "nan_burst")]
    outcomes = run_fault_table(tmp_path, paths=paths)
    md = (tmp_path / "fault_table.md").read_text()
    assert "fault_spike" in md and "fault_nan_burst" in md and "FAIL" not in md
    assert all(o.samples_lost == 0 for o in outcomes)
    rows = json.loads((tmp_path / "fault_table.json").read_text(),  # strict JSON: no NaN
                      parse_constant=lambda c: pytest.fail(f"fault_table.json holds {c}"))
    assert [r["scenario"] for r in rows] == [o.scenario for o in outcomes]


def test_a_silent_run_holds_the_last_rate_the_pump_received() -> None:
    """``delivered_holds_last_command``: a command that reached the pump in the first silent step
    (after the runner's grace) is the rate held; a rate that changes with no new command fails."""
    from map_interfaces.values import NO_COMMAND

    scenario = load_scenario("watchdog_hold")
    rows = simulate(scenario.with_overrides(faults=[], duration_s=400.0), "pi").records

    def silence(late_ml_per_h: float | None, drift_at_s: float | None) -> list:
        out, held = list(rows), rows[299].delivered_ml_per_h
        for i in range(300, 327):
            rate = late_ml_per_h if late_ml_per_h is not None else held
            if drift_at_s is not None and rows[i].t_s >= drift_at_s:
                rate += 1.0
            cmd = late_ml_per_h if late_ml_per_h is not None else rows[299].infusion_ml_per_h
            out[i] = dataclasses.replace(rows[i], mode=NO_COMMAND, infusion_ml_per_h=cmd,
                                         delivered_ml_per_h=rate)
        return out

    def check(records: list) -> bool:
        return next(c for c in evaluate(scenario, "pi", records).checks
                    if c.name == "delivered_holds_last_command").passed

    assert check(silence(None, None))
    assert check(silence(rows[299].delivered_ml_per_h - 0.13, None))  # the killed one's last answer
    assert not check(silence(None, 310.0))
    assert not check(silence(rows[299].delivered_ml_per_h - 0.13, 310.0))
