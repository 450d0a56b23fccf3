"""The patient and controller nodes (and the estimator node, when the scenario schedules on it)
in ONE process and one executor, with a stub runner (ros2/examples' composed.py pattern):
readiness, stamp buffering and the lockstep protocol are tested without separate processes, and
the rows equal the in-process loop's; and the skeleton they share
(map_interfaces.lockstep_peer) with a one-stream peer."""

from __future__ import annotations

import time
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


class StubRunner:
    """Just enough of the runner: publishes ``scenario/step``, collects the answers by stamp."""

    def __init__(self, ctx: Any, scenario: Any) -> None:
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        self.node = Node(n.RUNNER_NODE, context=ctx)
        self.scenario = scenario
        self.pub_step = self.node.create_publisher(JointState, n.STEP_TOPIC, w.STEP_QOS)
        self.got: dict[str, dict[int, Any]] = {}
        self.ready: dict[str, str] = {}
        for topic in (n.MAP_TOPIC, n.SCHEDULING_TOPIC, n.TRUTH_TOPIC, n.INFUSION_TOPIC,
                      n.CONTROLLER_STATUS_TOPIC, n.PUMP_STATUS_TOPIC, n.ESTIMATE_TOPIC):
            self.got[topic] = {}
            self.node.create_subscription(
                w.TOPICS[topic][0], topic, lambda m, t=topic: self.got[t].__setitem__(
                    w.header_ns(m), w.DECODERS[t](m)), w.RECORDER_QOS)
        for topic in (n.PATIENT_INFO_TOPIC, n.CONTROLLER_INFO_TOPIC, n.ESTIMATOR_INFO_TOPIC):
            self.node.create_subscription(
                w.TOPICS[topic][0], topic, lambda m, t=topic: self.ready.__setitem__(
                    t, w.DECODERS[t](m).state), w.RECORDER_INFO_QOS)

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


def test_lockstep_peer_skeleton(context: Any, tmp_path: Path) -> None:
    """map_interfaces.lockstep_peer alone, with a one-stream peer: parameters fixed and sim time
    forced, nothing taken before ready, the buffered step taken at ready, done steps refused,
    an error said on the latched info, and the two ways a run ends for a peer."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from map_interfaces.lockstep_peer import LockstepPeer
    from map_interfaces.messages import STATE_WAITING_FOR_PEERS, EstimatorInfo, RunnerInfo
    from map_interfaces.params import ESTIMATOR_PARAMS, declare

    class Peer(LockstepPeer):
        def __init__(self, **kwargs: Any) -> None:
            super().__init__("lockstep_peer_test", ESTIMATOR_PARAMS, ("step",),
                             n.ESTIMATOR_INFO_TOPIC, **kwargs)
            self.blocked = ["a peer"]
            self.done: list[int] = []
            self.sub_step = self.create_subscription(
                JointState, n.STEP_TOPIC, lambda m: self._keep("step", w.header_ns(m), m),
                w.RECORDER_QOS)
            self.lifeline = self.sub_step
            self._publish_info(w.LEVEL_WARN, STATE_WAITING_FOR_PEERS)

        def _declare_own(self) -> None:
            self.own = declare(self, "own_setting", 2.0, "A test parameter [-].")

        def missing_peers(self) -> list[str]:
            return list(self.blocked)

        def _info(self, level: int, state: str) -> DiagnosticArray:
            return w.encode_estimator_info(level, EstimatorInfo(
                state, self.scenario.name, self.h_s, len(self.done), ""))

        def _progress(self) -> None:
            if not self._ready:
                return
            while self.buffer.has("step", ns := len(self.done) * self.h_ns):
                self.buffer.pop("step", ns)
                self.done.append(ns)
                self.buffer.advance(ns + self.h_ns)

    path = tmp_path / "composed.yaml"
    path.write_text(yaml.safe_dump(SCENARIO), encoding="utf-8")
    peer = Peer(context=context, parameter_overrides=[Parameter("scenario_file", value=str(path))])
    assert peer.get_parameter("use_sim_time").value is True and peer.own == 2.0
    assert not peer.set_parameters([Parameter("own_setting", value=3.0)])[0].successful
    runner = Node(n.RUNNER_NODE, context=context)
    pub_step = runner.create_publisher(JointState, n.STEP_TOPIC, w.STEP_QOS)
    pub_runner = runner.create_publisher(DiagnosticArray, n.RUNNER_INFO_TOPIC, w.INFO_QOS)
    infos: list[tuple[int, str]] = []
    runner.create_subscription(DiagnosticArray, n.ESTIMATOR_INFO_TOPIC, lambda m: infos.append(
        (w.diagnostic_level(m), w.decode_estimator_info(m).state)), w.RECORDER_INFO_QOS)
    ex = SingleThreadedExecutor(context=context)
    for node in (peer, runner):
        ex.add_node(node)

    def spin_until(cond: Any, what: str) -> None:
        end = time.monotonic() + 20.0
        while not cond():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            ex.spin_once(timeout_sec=0.01)

    def step(k: int) -> None:
        pub_step.publish(w.encode_step(k * peer.h_ns, StepCommand(70.0, 0.0, k)))

    try:
        spin_until(lambda: peer.sub_step.get_publisher_count() == 1 and infos, "discovery")
        assert infos[-1] == (w.LEVEL_WARN, STATE_WAITING_FOR_PEERS)
        step(0)
        spin_until(lambda: peer.buffer.has("step", 0), "step 0 buffered")
        peer.poll()
        assert not peer._ready and peer.done == []  # a peer is missing: nothing is taken
        peer.blocked = []
        peer.poll()
        assert peer.done == [0]  # ready: the step buffered meanwhile is taken at once
        spin_until(lambda: infos[-1] == (w.LEVEL_OK, "ready"), "ready on the info topic")
        step(0)  # done already: refused
        step(1)
        spin_until(lambda: len(peer.done) == 2, "step 1")
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert peer.done == [0, peer.h_ns]
        peer._fail("step 2: it broke")
        assert peer.error == "step 2: it broke"
        spin_until(lambda: infos[-1] == (w.LEVEL_ERROR, "step 2: it broke"), "the error")
        peer.poll()
        assert peer.finished is None  # the runner is still there
        pub_runner.publish(w.encode_runner_info(0, w.LEVEL_OK,
                                                RunnerInfo("complete", "composed", "", 2)))
        spin_until(lambda: peer.finished == "complete", "the runner's final state")
        peer.finished = None
        runner.destroy_publisher(pub_step)
        spin_until(lambda: peer.sub_step.get_publisher_count() == 0, "the runner leaving")
        peer.poll()
        assert peer.finished == "runner gone"
    finally:
        ex.shutdown()
        for node in (peer, runner):
            node.destroy_node()
