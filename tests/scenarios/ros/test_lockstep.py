"""The runner's bookkeeping without processes: which answers a step waits for, who is blamed when
one is missing, and which node settings must agree (scenarios.ros.lockstep)."""

from __future__ import annotations

import json

import pytest

from map_interfaces import names as n
from map_interfaces.messages import ControllerInfo, EstimatorInfo, PatientInfo
from map_interfaces.scenario import load_scenario
from scenarios.ros.lockstep import Answers, RunFailed, diagnose, effective_scenario, ready_owners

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
