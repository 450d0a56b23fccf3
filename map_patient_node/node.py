"""ROS 2 adapter of the virtual patient: ``map_patient_node``.

Thin over :mod:`map_patient_node.patient` and :mod:`scenarios.closed_loop`: per step ``k`` it
performs step parts 1 and 3 of docs/architecture.md, in order, driven by events (never by a
timer):

1. on ``scenario/step`` stamped ``t_k``: :func:`scenarios.closed_loop.measure`, then publish
   ``map`` (FluidPressure, Pa), ``scheduling`` (the estimate) and ``patient/truth``, stamped t_k;
3. on ``infusion_rate`` stamped ``t_k`` (or on ``scenario/command_timeout`` for ``t_k``: the
   runner gave up waiting for the controller): the pump's policy (:mod:`scenarios.pump`: limits,
   stale-command rejection, watchdog), then :func:`scenarios.closed_loop.actuate` to ``t_{k+1}``
   and ``pump/status`` (commanded and delivered rate, pump state, pump alarms, active faults).

The node also hosts the scenario's in-process faults (:class:`scenarios.faults.FaultInjector`)
exactly where :func:`scenarios.closed_loop.step` applies them: the scheduling estimate and the
monitor's sample before publishing, the pump fault between the pump's decision and the plant.

Who may command the pump: a command is applied only if its ``header.frame_id`` is the commander
token the controller announced in its latched ``controller/info``; and each step the graph is
checked for publishers of ``infusion_rate`` other than ``lpv_controller_node`` in this namespace.
Either finding raises ``intruder_publisher`` (docs/safety.md explains what this does and does not
protect against).

Messages are buffered by stamp, never used in arrival order. Configuration: the scenario file
plus parameter overrides (``scenarios.ros_params.PATIENT_PARAMS``).
"""

from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure, JointState

from scenarios import closed_loop
from scenarios import ros_common as rc
from scenarios.faults import FaultInjector
from scenarios.pump import Pump, PumpPolicy
from scenarios.ros_params import PATIENT_PARAMS, declare, declare_scenario, reject_changes


class PatientNode(Node):
    """One virtual patient; lockstep over topics (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        overrides = list(kwargs.pop("parameter_overrides", []))
        overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, True))
        super().__init__(rc.PATIENT_NODE, parameter_overrides=overrides, **kwargs)
        self.scenario = declare_scenario(self, PATIENT_PARAMS)
        self.exit_on_complete = bool(declare(
            self, "exit_on_complete", True,
            "Exit when the runner reports the run finished [bool]."))
        self.add_on_set_parameters_callback(reject_changes)
        self.patient = closed_loop.build_patient(self.scenario)
        self.h_s = self.scenario.control_period_s
        self.h_ns = rc.period_ns(self.h_s)
        in_process = [f for f in self.scenario.faults if not f.process_level]
        self.faults = FaultInjector(in_process, self.h_s) if in_process else None
        self.pump = Pump(PumpPolicy.from_spec(self.scenario.pump))
        self.k = 0
        self.measured = False  # step k measured, waiting for its rate
        self.steps: dict[int, JointState] = {}
        self.rates: dict[int, JointState] = {}
        self.timeouts: set[int] = set()
        self.commander_token = ""
        # commands whose token is not (yet) announced: a restarted controller's first commands
        # can arrive before its latched controller/info (topics are not ordered between them)
        self.unverified: list[JointState] = []
        self.n_stale = 0
        self.n_intruder_msgs = 0
        self.finished: str | None = None
        self.error: str | None = None
        self._ready = False

        self.pub_map = self.create_publisher(FluidPressure, rc.MAP_TOPIC, rc.STEP_QOS)
        self.pub_sched = self.create_publisher(JointState, rc.SCHEDULING_TOPIC, rc.STEP_QOS)
        self.pub_truth = self.create_publisher(JointState, rc.TRUTH_TOPIC, rc.STEP_QOS)
        self.pub_info = self.create_publisher(DiagnosticArray, rc.PATIENT_INFO_TOPIC,
                                              rc.INFO_QOS)
        self.pub_pump = self.create_publisher(DiagnosticArray, rc.PUMP_STATUS_TOPIC, rc.STEP_QOS)
        self.pub_alarm = self.create_publisher(DiagnosticArray, rc.ALARMS_TOPIC, rc.EVENT_QOS)
        self.sub_timeout = self.create_subscription(JointState, rc.COMMAND_TIMEOUT_TOPIC,
                                                    self._on_timeout, rc.RECORDER_QOS)
        self.sub_ctrl_info = self.create_subscription(DiagnosticArray, rc.CONTROLLER_INFO_TOPIC,
                                                      self._on_controller_info, rc.INFO_QOS)
        self.sub_step = self.create_subscription(JointState, rc.STEP_TOPIC, self._on_step,
                                                 rc.RECORDER_QOS)
        self.sub_rate = self.create_subscription(JointState, rc.INFUSION_TOPIC, self._on_rate,
                                                 rc.RECORDER_QOS)
        self.sub_runner = self.create_subscription(DiagnosticArray, rc.RUNNER_INFO_TOPIC,
                                                   self._on_runner_info, rc.INFO_QOS)
        self._publish_info(rc.LEVEL_WARN, "waiting for peers")

    # --- readiness --------------------------------------------------------------------
    def missing_peers(self) -> list[str]:
        """What is not matched yet (empty when every writer has its readers)."""
        missing = []
        both = (rc.CONTROLLER_NODE, rc.RUNNER_NODE)
        for pub, topic, peers in ((self.pub_map, rc.MAP_TOPIC, both),
                                  (self.pub_sched, rc.SCHEDULING_TOPIC, both),
                                  (self.pub_truth, rc.TRUTH_TOPIC, (rc.RUNNER_NODE,)),
                                  (self.pub_pump, rc.PUMP_STATUS_TOPIC, both)):
            if not rc.writer_matched(self, pub, topic, peers):
                missing.append(f"'{topic}' readers ({', '.join(peers)})")
        if self.sub_step.get_publisher_count() < 1:
            missing.append(f"'{rc.STEP_TOPIC}' writer (runner)")
        if self.sub_rate.get_publisher_count() < 1:
            missing.append(f"'{rc.INFUSION_TOPIC}' writer (controller)")
        if not self.commander_token:
            missing.append(f"commander token ('{rc.CONTROLLER_INFO_TOPIC}')")
        return missing

    def poll(self) -> None:
        """Called by the spin loop: announce readiness once every peer is matched."""
        if not self._ready and not self.missing_peers():
            self._ready = True
            self._publish_info(rc.LEVEL_OK, "ready")
            self.get_logger().info("ready: all peers matched")

    def _publish_info(self, level: int, message: str) -> None:
        sc = self.scenario
        self.pub_info.publish(rc.diagnostic(0, rc.PATIENT_NODE, level, message, {
            "state": message,
            "scenario_name": sc.name,
            "seed": sc.seed,
            "control_period_s": sc.control_period_s,
            "n_steps_done": self.k,
            "commander_token": self.commander_token,
            "scenario_json": sc.model_dump_json(),
        }))

    # --- lockstep -----------------------------------------------------------------------
    def _on_step(self, msg: JointState) -> None:
        ns = rc.stamp_ns(msg.header.stamp)
        if ns >= self.k * self.h_ns:
            self.steps[ns] = msg
            self._progress()

    def _on_controller_info(self, msg: DiagnosticArray) -> None:
        token = rc.diagnostic_values(msg).get("commander_token", "")
        if token and token != self.commander_token:
            if self.commander_token:
                self.get_logger().warn(f"new commander token from {rc.CONTROLLER_NODE} "
                                       "(controller restarted)")
            self.commander_token = token
            held, self.unverified = self.unverified, []
            for m in held:
                self._on_rate(m)

    def _on_rate(self, msg: JointState) -> None:
        if msg.header.frame_id != self.commander_token or not self.commander_token:
            self.unverified.append(msg)  # judged when its step is actuated (_reject_unverified)
            return
        ns = rc.stamp_ns(msg.header.stamp)
        t_s = self.k * self.h_s
        current = self.k * self.h_ns
        if ns > current or (ns == current and ns not in self.timeouts):
            self.rates[ns] = msg
            self._progress()
        else:  # for a step already actuated (e.g. after a command timeout): never applied
            self.n_stale += 1
            self.pump.stale_command(t_s, rc.stamp_to_s(ns, self.h_s, self.h_ns))

    def _on_timeout(self, msg: JointState) -> None:
        ns = rc.stamp_ns(msg.header.stamp)
        if ns >= self.k * self.h_ns:
            self.timeouts.add(ns)
            self._progress()

    def _progress(self) -> None:
        while self.error is None:
            ns = self.k * self.h_ns
            if not self.measured:
                step = self.steps.pop(ns, None)
                if step is None:
                    return
                self._measure(ns, step)
                self.measured = True
            else:
                rate = self.rates.pop(ns, None)
                if rate is None and ns not in self.timeouts:
                    return
                self.timeouts.discard(ns)
                command = None if rate is None else rc.named_values(rate).get(
                    "infusion_rate_ml_per_h", float("nan"))
                self._actuate(ns, command)
                self.k += 1
                self.measured = False

    def _reject_unverified(self, ns: int, t_s: float) -> None:
        """Commands for steps up to ``ns`` whose token was never announced come from an intruder."""
        keep = []
        for m in self.unverified:
            if rc.stamp_ns(m.header.stamp) <= ns:
                self.n_intruder_msgs += 1
                self.pump.intruder(t_s, f"sender frame_id {m.header.frame_id!r}")
            else:
                keep.append(m)
        self.unverified = keep

    def _check_commanders(self, t_s: float) -> None:
        """Graph check: every publisher of the command topic must be our controller."""
        ns_ = self.get_namespace()
        present = False
        for info in self.get_publishers_info_by_topic(self.resolve_topic_name(rc.INFUSION_TOPIC)):
            if info.node_name == rc.CONTROLLER_NODE and info.node_namespace == ns_:
                continue
            present = True
            gid = bytes(info.endpoint_gid).hex()
            name = info.node_name if "UNKNOWN" not in info.node_name else "(name not yet known)"
            who = f"{info.node_namespace.rstrip('/')}/{name} (gid {gid[:16]})".replace(
                "_NODE_NAMESPACE_UNKNOWN_", "")
            if self.pump.intruder(t_s, who, key=gid):
                self.get_logger().error(f"intruder on '{rc.INFUSION_TOPIC}': {who}")
        self.pump.intruder_present = present

    def _actuate(self, ns: int, command: float | None) -> None:
        """Step part 3: the pump's decision, the injected pump fault, the plant, pump/status."""
        t_s = self.k * self.h_s  # same as closed_loop.step
        self._reject_unverified(ns, t_s)
        self._check_commanders(t_s)
        decision = self.pump.step(t_s, command)
        delivered = (self.faults.pump(t_s, decision.rate_ml_per_h) if self.faults is not None
                     else decision.rate_ml_per_h)
        closed_loop.actuate(self.patient, delivered, self.h_s)
        kinds = "|".join(a.kind.value for a in decision.alarms)
        self.pub_pump.publish(rc.diagnostic(
            ns, "pump", rc.LEVEL_OK if not decision.alarms else rc.LEVEL_WARN,
            decision.state.value, {
                "state": decision.state.value,
                "commanded_ml_per_h": decision.commanded_ml_per_h,
                "rate_ml_per_h": decision.rate_ml_per_h,
                "delivered_ml_per_h": delivered,
                "alarms": kinds,
                "faults": "|".join(f.kind for f in self.scenario.faults if f.active(t_s)),
                "stale_commands": self.n_stale,
                "intruder_messages": self.n_intruder_msgs,
            }))
        for a in decision.alarms:
            self.pub_alarm.publish(rc.alarm_msg(ns, "pump", a.kind.value, a.priority,
                                                a.message, a.t_s))
            text = f"t = {a.t_s:g} s: {a.kind.value}: {a.message}"
            if a.priority == "high":
                self.get_logger().error(text)
            else:
                self.get_logger().warn(text)

    def _measure(self, ns: int, step: JointState) -> None:
        t_s = self.k * self.h_s  # same as closed_loop.step
        meas, rho_hat = closed_loop.measure(self.patient, self.scenario, t_s)
        stamp_ns, map_seen = ns, meas.map_mmhg
        if self.faults is not None:  # the same calls, in the same order, as closed_loop.step
            rho_hat = self.faults.scheduling(t_s, rho_hat)
            stamp_s, map_seen = self.faults.sensor(t_s, meas.map_mmhg)
            stamp_ns = rc.s_to_stamp(stamp_s, self.h_s, self.h_ns)
        sent = rc.named_values(step).get("output_disturbance_mmhg", math.nan)
        if sent != meas.output_disturbance_mmhg:
            self._fail(f"step {self.k}: the runner's output disturbance {sent!r} mmHg differs "
                       f"from this patient's scenario ({meas.output_disturbance_mmhg!r} mmHg): "
                       "nodes were started with different scenarios")
            return
        frame = "" if stamp_ns == ns else f"{rc.RESENT_PREFIX}{ns}"
        self.pub_map.publish(rc.fluid_pressure(stamp_ns, map_seen, frame_id=frame))
        self.pub_sched.publish(rc.joint_state(
            ns, rc.SCHEDULING_NAMES, (rho_hat.K_mmhg_h_per_ml, rho_hat.T_s, rho_hat.tau_s)))
        self.pub_truth.publish(rc.joint_state(
            ns, rc.TRUTH_NAMES, (meas.t_s, meas.map_true_mmhg, meas.output_disturbance_mmhg,
                                 meas.K_mmhg_h_per_ml, meas.T_s, meas.tau_s)))

    def _fail(self, message: str) -> None:
        self.error = message
        self.get_logger().error(message)
        self._publish_info(rc.LEVEL_ERROR, message)

    def _on_runner_info(self, msg: DiagnosticArray) -> None:
        state = rc.diagnostic_values(msg).get("state", "")
        if state in ("complete", "incomplete", "failed"):
            self.finished = state


def main(args: list[str] | None = None) -> int:
    """Console script ``map_patient_node`` (accepts ``--ros-args``)."""
    return rc.run_node(PatientNode, args, name=rc.PATIENT_NODE)


if __name__ == "__main__":
    sys.exit(main())
