"""The runner's bookkeeping without processes: which answers a step waits for, who is blamed when
one is missing, and which node settings must agree (scenarios.ros.lockstep)."""

from __future__ import annotations

import json

import pytest

from map_interfaces import names as n
from map_interfaces.messages import (
    ControllerInfo,
    ControllerStatus,
    EstimatorInfo,
    InfusionCommand,
    MapSample,
    PatientInfo,
    PumpStatus,
    Truth,
)
from map_interfaces.scenario import load_scenario
from map_interfaces.values import SchedulingParameters
from scenarios.ros.lockstep import (
    RUNNER_SETTINGS,
    Answers,
    RunFailed,
    RunnerSettings,
    diagnose,
    effective_scenario,
    pace,
    ready_owners,
)

ORACLE = load_scenario("paper_tracking")
ESTIMATED = ORACLE.with_overrides(scheduling={"source": "estimator"})
CONTROL = [(n.INFUSION_TOPIC, n.CONTROLLER_NODE), (n.CONTROLLER_STATUS_TOPIC, n.CONTROLLER_NODE)]


def test_a_step_waits_for_the_estimate_only_when_scheduled_on_it() -> None:
    assert (n.ESTIMATE_TOPIC, n.ESTIMATOR_NODE) not in Answers(ORACLE, 10**9).expected
    assert (n.ESTIMATE_TOPIC, n.ESTIMATOR_NODE) in Answers(ESTIMATED, 10**9).expected
    assert n.ESTIMATOR_NODE in ready_owners(ESTIMATED, external=False)
    assert ready_owners(ORACLE, external=True) == (n.PATIENT_NODE,)


def test_the_watchdog_blames_the_node_the_others_wait_for() -> None:
    alive = {n.ESTIMATE_TOPIC: 0}
    msg = diagnose(7, 1.0, 2.0, [(n.ESTIMATE_TOPIC, n.ESTIMATOR_NODE), *CONTROL,
                                 (n.PUMP_STATUS_TOPIC, n.PATIENT_NODE)], lambda t: alive.get(t, 1))
    assert msg.startswith(f"watchdog: {n.ESTIMATOR_NODE} did not answer step 7")
    assert "its process is gone" in msg and f"({n.CONTROLLER_NODE} waits for it)" in msg
    msg = diagnose(7, 1.0, 2.0, [*CONTROL, (n.PUMP_STATUS_TOPIC, n.PATIENT_NODE)], lambda t: 1)
    assert msg.startswith(f"watchdog: {n.CONTROLLER_NODE} did not answer step 7")
    msg = diagnose(7, 1.0, 2.0, [(n.MAP_TOPIC, n.PATIENT_NODE),
                                 (n.ESTIMATE_TOPIC, n.ESTIMATOR_NODE), *CONTROL], lambda t: 1)
    assert msg.startswith(f"watchdog: {n.PATIENT_NODE} did not answer step 7")


def _infos(estimator_doc: dict[str, object]) -> dict[str, object]:
    doc = ESTIMATED.model_dump_json()
    return {n.PATIENT_NODE: PatientInfo("ready", "p", 1, 1.0, 0, "tok", doc),
            n.CONTROLLER_NODE: ControllerInfo("ready", "lpv", "p", 1.0, 0, "tok", doc),
            n.ESTIMATOR_NODE: EstimatorInfo("ready", "p", 1.0, 0, json.dumps(estimator_doc))}


def test_the_estimator_must_run_the_controllers_scheduling_settings() -> None:
    same = ESTIMATED.model_dump(mode="json")
    scenario, kind = effective_scenario(ESTIMATED, _infos(same), "lpv")
    assert scenario.scheduling.source == "estimator" and kind == "lpv"
    other = {**same, "scheduling": {"source": "estimator", "estimator": {"delay_step_s": 5.0}}}
    with pytest.raises(RunFailed, match=n.ESTIMATOR_NODE):
        effective_scenario(ESTIMATED, _infos(other), "lpv")
    with pytest.raises(RunFailed, match="the runner's scenario on the oracle"):
        effective_scenario(ORACLE, _infos(same), "lpv")  # the runner would not wait for it


def _patient_answers(answers: Answers, ns: int, pump_alarms: str = "") -> None:
    answers.put(n.MAP_TOPIC, ns, MapSample(ns, ns, 80.0))
    answers.put(n.SCHEDULING_TOPIC, ns, SchedulingParameters(0.5, 250.0, 35.0))
    answers.put(n.TRUTH_TOPIC, ns, Truth(ns / 1e9, 80.0, 0.0, 0.5, 250.0, 35.0))
    answers.put(n.PUMP_STATUS_TOPIC, ns, PumpStatus("commanded", 20.0, 20.0, 20.0, pump_alarms,
                                                    "", 0, 0))


def _controller_answers(answers: Answers, ns: int, alarms: str) -> None:
    answers.put(n.INFUSION_TOPIC, ns, InfusionCommand(20.0, "tok"))
    answers.put(n.CONTROLLER_STATUS_TOPIC, ns, ControllerStatus(
        "auto", 20.0, 20.0, 0.0, False, False, True, alarms, "pi"))


@pytest.mark.parametrize("when", ["after the timeout", "after the row"])
def test_a_late_answers_alarm_is_reported_on_the_next_row(when: str) -> None:
    """A controller that joins mid-step answers after the command timeout: its controller_resync
    must not vanish from the series (it did, under load, in the restart fault scenario)."""
    h = 10**9
    answers = Answers(ORACLE, h)
    answers.now_ns = 0
    _patient_answers(answers, 0, "pump_watchdog")
    if when == "after the timeout":
        _controller_answers(answers, 0, "controller_resync")
    first = answers.record(0, 85.0, timed_out=True)
    answers.done(0)
    if when == "after the row":
        _controller_answers(answers, 0, "controller_resync")  # step 0 is already written
    answers.now_ns = h
    _patient_answers(answers, h)
    _controller_answers(answers, h, "")
    second = answers.record(h, 85.0)
    assert first.mode == "no_command" and first.alarms == "pump_watchdog"
    assert second.mode != "no_command" and second.alarms == "controller_resync"


def _settings(**changes: object) -> RunnerSettings:
    defaults = {name: default for name, default, *_ in RUNNER_SETTINGS}
    return RunnerSettings(**{**defaults, **changes})  # type: ignore[arg-type]


class _WallClock:
    """A wall clock that only ``spin_once`` moves (the pacer's executor)."""

    def __init__(self) -> None:
        self.now_s = 1000.0

    def monotonic(self) -> float:
        return self.now_s

    def spin_once(self, timeout_sec: float) -> None:
        self.now_s += timeout_sec


@pytest.mark.parametrize(("until_s", "paced"), [(0.0, range(0, 50)), (20.0, range(0, 20))])
def test_the_pacer_spends_wall_time_only_before_pace_until_s(
        until_s: float, paced: range, monkeypatch: pytest.MonkeyPatch) -> None:
    import scenarios.ros.lockstep as ls

    clock = _WallClock()
    monkeypatch.setattr(ls.time, "monotonic", clock.monotonic)
    settings, wall0 = _settings(real_time_factor=4.0, pace_until_s=until_s), clock.now_s
    due: dict[int, float] = {}
    for k in range(50):
        before = clock.now_s
        pace(clock, wall0, float(k), settings)
        due[k] = clock.now_s
        assert k in paced or clock.now_s == before  # from pace_until_s on: no wait at all
    for k in paced:  # step k no earlier than k / X wall seconds after step 0
        assert due[k] - wall0 == pytest.approx(k / 4.0)
    pace(clock, wall0, 100.0, _settings(real_time_factor=0.0))
    assert clock.now_s == due[49]
