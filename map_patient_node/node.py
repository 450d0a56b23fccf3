"""ROS 2 adapter of the virtual patient and its bedside devices: ``map_patient_node``.

Thin over :mod:`map_patient_node.step` (the functions the in-process loop calls), driven by
events. Per step ``k``: on ``scenario/step`` for ``t_k``, ``observe`` and publish ``map`` (Pa),
``scheduling`` and ``patient/truth``; on ``infusion_rate`` for ``t_k`` (or
``scenario/command_timeout``), the pump's policy (:mod:`map_patient_node.pump`), ``deliver`` to
``t_{k+1}`` and ``pump/status``. A command is applied only if its ``header.frame_id`` is the
commander token the controller announced in ``controller/info``; each step the graph is checked
for other publishers of ``infusion_rate`` in this namespace (docs/safety.md). Every message is
decoded at the door (:meth:`~map_interfaces.lockstep_peer.LockstepPeer.listen`).
"""

from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import FluidPressure, JointState

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.lockstep_peer import LockstepPeer
from map_interfaces.messages import (
    STATE_WAITING_FOR_PEERS,
    AlarmEvent,
    ControllerInfo,
    InfusionCommand,
    MapSample,
    PatientInfo,
    PumpStatus,
    StepCommand,
    Truth,
)
from map_interfaces.node_runtime import missing_publishers, missing_writers, run_node
from map_interfaces.params import PATIENT_PARAMS, declare
from map_interfaces.stamps import s_to_stamp, stamp_to_s
from map_interfaces.values import AlarmPriority
from map_patient_node.pump import Pump, PumpPolicy
from map_patient_node.step import build_faults, build_patient, deliver, observe

#: Simulated time [s] a command with a foreign token keeps the pump's intruder action on, without
#: the graph's confirmation (its publisher is named, and then judged by the graph, later).
TOKEN_HOLD_S = 2.0


class PatientNode(LockstepPeer):
    """One virtual patient with its monitor and pump; lockstep over topics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(n.PATIENT_NODE, PATIENT_PARAMS, ("step", "rate"), n.PATIENT_INFO_TOPIC,
                         **kwargs)
        self.patient = build_patient(self.scenario)
        self.faults = build_faults(self.scenario, skip_process_level=True)
        self.pump = Pump(PumpPolicy.from_spec(self.scenario.pump))
        self.k = 0
        self.measured = False  # step k measured, waiting for its rate
        self.timeouts: set[int] = set()
        self.commander_token = ""
        # commands whose token is not (yet) announced: a restarted controller's first commands
        # can arrive before its latched controller/info (topics are not ordered between them)
        self.unverified: list[tuple[int, InfusionCommand]] = []
        self.n_stale = 0
        self.n_intruder_msgs = 0
        self.token_intruder_t_s = -math.inf  # the last step a foreign token's command was due

        pub = self.create_publisher
        self.pub_map = pub(FluidPressure, n.MAP_TOPIC, w.STEP_QOS)
        self.pub_sched = pub(JointState, n.SCHEDULING_TOPIC, w.STEP_QOS)
        self.pub_truth = pub(JointState, n.TRUTH_TOPIC, w.STEP_QOS)
        self.pub_pump = pub(DiagnosticArray, n.PUMP_STATUS_TOPIC, w.STEP_QOS)
        self.sub_timeout = self.listen(n.COMMAND_TIMEOUT_TOPIC, self._on_timeout, w.RECORDER_QOS)
        self.sub_ctrl_info = self.listen(n.CONTROLLER_INFO_TOPIC, self._on_controller_info,
                                         w.INFO_QOS)
        self.sub_step = self.listen(n.STEP_TOPIC, lambda ns, v: self._keep("step", ns, v),
                                    w.RECORDER_QOS)
        self.sub_rate = self.listen(n.INFUSION_TOPIC, self._on_rate, w.RECORDER_QOS)
        self.lifeline = self.sub_step
        self._publish_info(w.LEVEL_WARN, STATE_WAITING_FOR_PEERS)

    def _declare_own(self) -> None:
        # an outside controller (minimal contract): known by its node name only, no token
        self.external = str(declare(self, "commander_node", "", "Node name of an outside "
                                    "controller whose commands the pump applies without a "
                                    "commander token; '' = the shipped lpv_controller_node."))
        self.commander = self.external or n.CONTROLLER_NODE

    # --- readiness --------------------------------------------------------------------
    def missing_peers(self) -> list[str]:
        """What is not matched yet (empty when every writer has its readers)."""
        both = (self.commander, n.RUNNER_NODE)
        optional = (n.RUNNER_NODE,) if self.external else both  # the minimal contract reads map
        est = (n.ESTIMATOR_NODE,) if self.scenario.scheduling.source == "estimator" else ()
        missing = missing_writers((  # with the estimator the controller does not read scheduling
            (self, self.pub_map, n.MAP_TOPIC, both + est),
            (self, self.pub_sched, n.SCHEDULING_TOPIC, (n.RUNNER_NODE,) if est else optional),
            (self, self.pub_truth, n.TRUTH_TOPIC, (n.RUNNER_NODE,)),
            (self, self.pub_pump, n.PUMP_STATUS_TOPIC, optional + est)))
        missing += missing_publishers(((self.sub_step, n.STEP_TOPIC, "runner"),
                                       (self.sub_rate, n.INFUSION_TOPIC, "controller")))
        if not self.commander_token and not self.external:
            missing.append(f"commander token ('{n.CONTROLLER_INFO_TOPIC}')")
        return missing

    def _info(self, level: int, state: str) -> DiagnosticArray:
        sc = self.scenario
        return w.encode_patient_info(level, PatientInfo(
            state, sc.name, sc.seed, sc.control_period_s, self.k, self.commander_token,
            sc.model_dump_json()))

    # --- lockstep -----------------------------------------------------------------------
    def _on_controller_info(self, _ns: int, info: ControllerInfo) -> None:
        token = info.commander_token
        if token and token != self.commander_token:
            if self.commander_token:
                self.get_logger().warn("new commander token: the controller restarted")
            self.commander_token = token
            held, self.unverified = self.unverified, []
            for ns, command in held:
                self._on_rate(ns, command)

    def _on_rate(self, ns: int, command: InfusionCommand) -> None:
        if not self.external and (command.token != self.commander_token
                                  or not self.commander_token):
            self.unverified.append((ns, command))  # judged at its step's actuation
            return
        current = self.k * self.h_ns
        if ns > current or (ns == current and ns not in self.timeouts):
            self.buffer.put("rate", ns, command)
            self._progress()
        else:  # for a step already actuated (e.g. after a command timeout): never applied
            self.n_stale += 1
            self.pump.stale_command(self.k * self.h_s, stamp_to_s(ns, self.h_s, self.h_ns))

    def _on_timeout(self, ns: int, _step_index: int) -> None:
        if ns >= self.k * self.h_ns:
            self.timeouts.add(ns)
            self._progress()

    def _progress(self) -> None:
        while self.error is None:
            ns = self.k * self.h_ns
            if not self.measured:
                step = self.buffer.pop("step", ns)
                if step is None:
                    return
                self._measure(ns, step)
                self.measured = True
                continue
            rate = self.buffer.pop("rate", ns)
            if rate is None and ns not in self.timeouts:
                return
            self.timeouts.discard(ns)
            self._actuate(ns, None if rate is None else rate.rate_ml_per_h)
            self.k += 1
            self.measured = False
            self.buffer.advance(self.k * self.h_ns)

    def _measure(self, ns: int, step: StepCommand) -> None:
        """Step part 1: what the monitor and the scheduling source report at ``t_k``."""
        t_s = self.k * self.h_s  # same as the in-process loop
        obs = observe(self.patient, self.scenario, t_s, self.faults)
        meas = obs.measurement
        if (sent := step.output_disturbance_mmhg) != meas.output_disturbance_mmhg:
            return self._fail(f"step {self.k}: the output disturbance on '{n.STEP_TOPIC}' "
                              f"({sent!r} mmHg) differs from this patient's scenario "
                              f"({meas.output_disturbance_mmhg!r} mmHg): nodes were started "
                              f"with different scenarios, or another node publishes it "
                              f"({self.guard.labels(n.STEP_TOPIC)})")
        stamp = ns if self.faults is None else s_to_stamp(obs.stamp_s, self.h_s, self.h_ns)
        self.pub_map.publish(w.encode_map(MapSample(stamp, ns, obs.map_mmhg)))
        self.pub_sched.publish(w.encode_scheduling(ns, obs.rho_hat))
        self.pub_truth.publish(w.encode_truth(ns, Truth(
            meas.t_s, meas.map_true_mmhg, meas.output_disturbance_mmhg, meas.K_mmhg_h_per_ml,
            meas.T_s, meas.tau_s)))

    def _actuate(self, ns: int, command: float | None) -> None:
        """Step part 3: the pump's decision, the injected pump fault, the plant, pump/status."""
        t_s = self.k * self.h_s
        self._reject_unverified(ns, t_s)
        self._check_commanders(t_s)
        decision = self.pump.step(t_s, command)
        if command is None:  # a new controller node soon is its restart, not a second bed
            self.guard.controller_silent()
        delivered = deliver(self.patient, self.scenario, t_s, decision.rate_ml_per_h, self.faults)
        self.pub_pump.publish(w.encode_pump_status(ns, PumpStatus(
            decision.state.value, decision.commanded_ml_per_h, decision.rate_ml_per_h,
            delivered, "|".join(a.kind.value for a in decision.alarms),
            "|".join(f.kind for f in self.scenario.faults if f.active(t_s)), self.n_stale,
            self.n_intruder_msgs, w.counts_text(self.guard.counts))))
        for a in decision.alarms:
            self.pub_alarm.publish(w.encode_alarm(ns, AlarmEvent(
                a.kind.value, a.priority.value, a.t_s, w.PUMP_STATUS_NAME, a.message)))
            text = f"t = {a.t_s:g} s: {a.kind.value}: {a.message}"
            if a.priority is AlarmPriority.HIGH:  # rclpy: one severity per call site
                self.get_logger().error(text)
            else:
                self.get_logger().warn(text)

    def _reject_unverified(self, ns: int, t_s: float) -> None:
        """Commands for steps up to ``ns`` whose token was never announced come from an intruder."""
        due = [c for s, c in self.unverified if s <= ns]
        self.unverified = [(s, c) for s, c in self.unverified if s > ns]
        for command in due:
            self.n_intruder_msgs += 1
            self.pump.intruder(t_s, f"sender frame_id {command.token!r}")
            self.token_intruder_t_s = t_s

    def _check_commanders(self, t_s: float) -> None:
        """Graph check: every publisher of the command topic must be our controller (a nameless
        one is judged after the guard's naming grace; its commands face the token meanwhile)."""
        others = self.guard.strangers(n.INFUSION_TOPIC, self.commander)
        for e in others:
            if self.pump.intruder(t_s, e.label, key=e.gid):
                self.get_logger().error(f"intruder on '{n.INFUSION_TOPIC}': {e.label}")
        # present from the first evidence: a command with a foreign token counts until the graph
        # names its publisher (which may take seconds of wall time under load)
        self.pump.intruder_present = bool(others) or t_s - self.token_intruder_t_s <= TOKEN_HOLD_S


def main(args: list[str] | None = None) -> int:
    """Console script ``map_patient_node`` (accepts ``--ros-args``)."""
    return run_node(PatientNode, args, name=n.PATIENT_NODE)


if __name__ == "__main__":
    sys.exit(main())
