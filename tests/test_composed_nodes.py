"""The patient and controller nodes (and the estimator node, when the scenario schedules on it)
in ONE process and one executor, with a stub runner (ros2/examples' composed.py pattern):
readiness, stamp buffering and the lockstep protocol are tested without separate processes, and
the rows equal the in-process loop's."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.messages import StepCommand
from map_interfaces.scenario import load_scenario

pytestmark = pytest.mark.ros

SCENARIO = {"schema_version": 1, "name": "composed", "duration_s": 60.0, "seed": 3,
            "reference": [{"t_s": 0, "map_mmhg": 70}, {"t_s": 5, "map_mmhg": 80}],
            "disturbances": [{"shape": "step", "start_s": 30, "amplitude_mmhg": -3}],
            "noise": {"intensity_mmhg2_s": 1e-3}, "controllers": ["pi"]}


@pytest.fixture
def context() -> Iterator[Any]:
    import rclpy
    from rclpy.context import Context

    from scenarios.ros.processes import DomainLock, clean_fastdds_shm

    lock = DomainLock()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lock.domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)
    clean_fastdds_shm()
    lock.release()


class StubRunner:
    """Just enough of the runner: publishes ``scenario/step``, collects the answers by stamp."""

    def __init__(self, ctx: Any, scenario: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from sensor_msgs.msg import FluidPressure, JointState

        self.node = Node(n.RUNNER_NODE, context=ctx)
        self.scenario = scenario
        self.pub_step = self.node.create_publisher(JointState, n.STEP_TOPIC, w.STEP_QOS)
        self.got: dict[str, dict[int, Any]] = {}
        self.ready: dict[str, str] = {}
        for topic, msg_type, decode in (
                (n.MAP_TOPIC, FluidPressure, w.decode_map),
                (n.SCHEDULING_TOPIC, JointState, w.decode_scheduling),
                (n.TRUTH_TOPIC, JointState, w.decode_truth),
                (n.INFUSION_TOPIC, JointState, w.decode_infusion),
                (n.CONTROLLER_STATUS_TOPIC, DiagnosticArray, w.decode_controller_status),
                (n.PUMP_STATUS_TOPIC, DiagnosticArray, w.decode_pump_status),
                (n.ESTIMATE_TOPIC, JointState, w.decode_estimate)):
            self.got[topic] = {}
            self.node.create_subscription(
                msg_type, topic, lambda m, t=topic, d=decode: self.got[t].__setitem__(
                    w.header_ns(m), d(m)), w.RECORDER_QOS)
        for topic, decode in ((n.PATIENT_INFO_TOPIC, w.decode_patient_info),
                              (n.CONTROLLER_INFO_TOPIC, w.decode_controller_info),
                              (n.ESTIMATOR_INFO_TOPIC, w.decode_estimator_info)):
            self.node.create_subscription(
                DiagnosticArray, topic, lambda m, t=topic, d=decode: self.ready.__setitem__(
                    t, d(m).state), w.RECORDER_INFO_QOS)

    def publish_step(self, k: int) -> None:
        t = k * self.scenario.control_period_s
        self.pub_step.publish(w.encode_step(k * 10**9, StepCommand(
            self.scenario.reference_at(t), self.scenario.disturbance_at(t), k)))


@pytest.mark.parametrize("source", ["oracle", "estimator"])
def test_patient_and_controller_nodes_in_one_process(context: Any, tmp_path: Path,
                                                     source: str) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from lpv_controller_node.node import ControllerNode
    from map_patient_node.node import PatientNode
    from scenarios.engine.closed_loop import simulate
    from scheduling_estimator.node import EstimatorNode

    path = tmp_path / "composed.yaml"
    path.write_text(yaml.safe_dump({**SCENARIO, "scheduling": {"source": source}}),
                    encoding="utf-8")
    scenario = load_scenario(path)
    over = [Parameter("scenario_file", value=str(path))]
    patient = PatientNode(context=context, parameter_overrides=over)
    controller = ControllerNode(context=context, parameter_overrides=over)
    nodes: list[Any] = [patient, controller]
    if source == "estimator":
        nodes.append(EstimatorNode(context=context, parameter_overrides=over))
    runner = StubRunner(context, scenario)
    ex = SingleThreadedExecutor(context=context)
    for node in (*nodes, runner.node):
        ex.add_node(node)

    def spin_until(cond: Any, what: str, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            ex.spin_once(timeout_sec=0.01)
            for node in nodes:
                node.poll()

    infos = [n.PATIENT_INFO_TOPIC, n.CONTROLLER_INFO_TOPIC] + (
        [n.ESTIMATOR_INFO_TOPIC] if source == "estimator" else [])
    try:
        spin_until(lambda: all(runner.ready.get(t) == "ready" for t in infos), "readiness")
        # nothing moves before a step is published
        assert patient.k == 0 and controller.n_done == 0
        for k in range(scenario.n_steps):
            runner.publish_step(k)
            spin_until(lambda k=k: k * 10**9 in runner.got[n.PUMP_STATUS_TOPIC], f"step {k}")
        reference = simulate(scenario, "pi").records
        got = runner.got
        for k, rec in enumerate(reference):
            ns = k * 10**9
            assert got[n.INFUSION_TOPIC][ns].rate_ml_per_h == rec.infusion_ml_per_h
            assert got[n.MAP_TOPIC][ns].map_mmhg == rec.map_mmhg
            assert got[n.TRUTH_TOPIC][ns].map_true_mmhg == rec.map_true_mmhg
            assert got[n.CONTROLLER_STATUS_TOPIC][ns].x_e_mmhg_s == rec.x_e_mmhg_s
            assert got[n.PUMP_STATUS_TOPIC][ns].delivered_ml_per_h == rec.delivered_ml_per_h
            if source == "estimator":  # the controller was scheduled on the estimate of t_k
                est = got[n.ESTIMATE_TOPIC][ns]
                assert (est.K_mmhg_h_per_ml, est.tau_s, est.tau_sd_s) == \
                    (rec.K_est_mmhg_h_per_ml, rec.tau_est_s, rec.tau_sd_s)
        assert (rec.scheduling_source, len(got[n.ESTIMATE_TOPIC])) == \
            ((source, scenario.n_steps) if source == "estimator" else (source, 0))
        assert patient.k == controller.n_done == scenario.n_steps
        # a late, duplicated step message is refused by the buffers (its step is done)
        runner.publish_step(0)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert patient.k == scenario.n_steps and controller.n_done == scenario.n_steps
    finally:
        ex.shutdown()
        for node in (*nodes, runner.node):
            node.destroy_node()
