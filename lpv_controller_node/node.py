"""ROS 2 adapter of the control laws: ``lpv_controller_node``.

Thin over :mod:`lpv_controller_node.step`: per step ``k``, when it holds ``map``, ``scheduling``
(``scheduling/estimate`` when the scenario's ``scheduling.source`` is the estimator) and
``scenario/step`` all for ``t_k`` (buffered by stamp, never by arrival order) it calls
:func:`~lpv_controller_node.step.control` and publishes ``infusion_rate`` (the pump command,
ml/h, carrying this process's commander token) and ``controller/status``, both stamped ``t_k``.

The MAP sample's own stamp is passed as the sample stamp and the step time as the supervisor's
clock, so stale, duplicated and future samples are judged in sim time exactly as in-process.
Every mode transition is published with its reason on ``controller/mode``, every alarm on
``alarms``; an operator requests MANUAL / AUTO / STOPPED on ``controller/operator`` (effective at
the next step). A controller started in the middle of a run (after a crash) re-synchronises from
the pump's last reported rate (``pump/status``), raising ``controller_resync``. The law is chosen
by the ``control_law`` parameter; the rest of the configuration comes from the scenario file plus
the overrides in ``map_interfaces.params.CONTROLLER_PARAMS``. Every message is decoded at the
door (:meth:`~map_interfaces.lockstep_peer.LockstepPeer.listen`); the commander token is
announced only once the node is ready (a refused second controller never announces one).
"""

from __future__ import annotations

import math
import secrets
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from lpv_controller_node.law import ControlInput
from lpv_controller_node.operator import apply_operator_requests, new_events, rejoin
from lpv_controller_node.registry import resolve
from lpv_controller_node.safety import SupervisedController
from lpv_controller_node.step import build_controller, control
from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.errors import ControlLawError, ControllerConfigError, NodeConfigError
from map_interfaces.lockstep_peer import LockstepPeer
from map_interfaces.messages import (
    STATE_WAITING_FOR_PEERS,
    AlarmEvent,
    ControllerInfo,
    ControllerStatus,
    InfusionCommand,
    ModeEvent,
    OperatorRequest,
    PumpStatus,
)
from map_interfaces.node_runtime import missing_publishers, missing_writers, run_node
from map_interfaces.params import CONTROLLER_PARAMS, declare
from map_interfaces.stamps import stamp_to_s
from map_interfaces.values import AlarmKind, AlarmPriority, ControllerMode


class ControllerNode(LockstepPeer):
    """One controller; lockstep over topics (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(n.CONTROLLER_NODE, CONTROLLER_PARAMS, ("map", "scheduling", "step"),
                         n.CONTROLLER_INFO_TOPIC, **kwargs)
        self.controller = build_controller(self.scenario, self.kind)
        self.k: int | None = None  # next step to answer; None until the first step is seen
        self.n_done = 0
        self.estimated = self.scenario.scheduling.source == "estimator"
        self.sched_topic = n.ESTIMATE_TOPIC if self.estimated else n.SCHEDULING_TOPIC
        self.pumps: dict[int, PumpStatus] = {}
        # joined mid-run: re-synchronise until the pump reports one of our commands applied (a
        # first answer that arrives after the step's command timeout is dropped as stale)
        self.resyncing = False
        self.operator: list[OperatorRequest] = []
        self._n_transitions = 0
        self.token = f"{n.CONTROLLER_NODE}:{secrets.token_hex(8)}"

        pub = self.create_publisher
        self.pub_rate = pub(JointState, n.INFUSION_TOPIC, w.COMMAND_QOS)
        self.pub_status = pub(DiagnosticArray, n.CONTROLLER_STATUS_TOPIC, w.STEP_QOS)
        self.pub_mode = pub(DiagnosticArray, n.CONTROLLER_MODE_TOPIC, w.EVENT_QOS)
        listen, q = self.listen, w.RECORDER_QOS
        self.sub_map = listen(n.MAP_TOPIC, lambda ns, v: self._keep("map", ns, v), q)
        self.sub_sched = listen(self.sched_topic, lambda ns, v: self._keep("scheduling", ns, v), q)
        self.sub_step = listen(n.STEP_TOPIC, lambda ns, v: self._keep("step", ns, v), q)
        self.sub_pump = listen(n.PUMP_STATUS_TOPIC, self._on_pump, q)
        self.sub_operator = listen(n.OPERATOR_TOPIC, lambda _, v: self.operator.append(v),
                                   w.COMMAND_QOS)
        self.lifeline = self.sub_step
        self._publish_info(w.LEVEL_WARN, STATE_WAITING_FOR_PEERS)
        supervised = isinstance(self.controller, SupervisedController)
        mode = getattr(self.controller, "mode", ControllerMode.AUTO)
        self._publish_mode(0, ModeEvent(mode.value, "not started" if supervised else
                                        f"{self.kind} law, not supervised", 0.0, "", self.kind))

    def _declare_own(self) -> None:
        self.kind = str(declare(self, "control_law", self.scenario.controllers[0],
                                "Control law: a built-in or registered name, "
                                "package.module:ClassName or file.py:ClassName (default: the "
                                "scenario's first controller; map-testbed controllers lists them)."))
        try:
            resolve(self.kind)
        except ControllerConfigError as exc:
            raise NodeConfigError(f"parameter 'control_law': {exc}") from None
        self.ready_note = f" ({self.kind})"

    # --- readiness --------------------------------------------------------------------
    def missing_peers(self) -> list[str]:
        missing = missing_writers((
            (self, self.pub_rate, n.INFUSION_TOPIC, (n.PATIENT_NODE, n.RUNNER_NODE)),
            (self, self.pub_status, n.CONTROLLER_STATUS_TOPIC, (n.RUNNER_NODE,)),
            (self, self.pub_info, n.CONTROLLER_INFO_TOPIC, (n.PATIENT_NODE,))))
        return missing + missing_publishers((
            (self.sub_map, n.MAP_TOPIC, ""), (self.sub_sched, self.sched_topic, ""),
            (self.sub_step, n.STEP_TOPIC, "")))

    def _info(self, level: int, state: str) -> DiagnosticArray:
        sc = self.scenario
        return w.encode_controller_info(level, ControllerInfo(
            state, self.kind, sc.name, sc.control_period_s, self.n_done,
            self.token if self._ready else "", sc.model_dump_json()))

    def _publish_mode(self, ns: int, event: ModeEvent) -> None:
        self.pub_mode.publish(w.encode_mode(ns, event))

    # --- lockstep -----------------------------------------------------------------------
    def _on_pump(self, ns: int, pump: PumpStatus) -> None:
        if self.n_done == 0 or self.resyncing:  # only to re-synchronise a (re)started controller
            self.pumps = {ns: pump}
            self._progress()

    def _complete(self, ns: int) -> bool:
        # joining a run in progress: wait for the pump's report of the previous step
        return self.buffer.complete(ns) and (
            (self.n_done > 0 and not self.resyncing) or ns == 0 or (ns - self.h_ns) in self.pumps)

    def _progress(self) -> None:
        if not self._ready:
            return
        while self.error is None:
            ns = -1 if self.k is None else self.k * self.h_ns
            if not self._complete(ns):
                later = [s for s in self.buffer.stamps("step") if s > ns and self._complete(s)]
                if not later:
                    return
                if self.k is not None:
                    self.get_logger().warn(f"step {self.k} never completed: skipping to "
                                           f"step {later[0] // self.h_ns}")
                ns = later[0]
                self.k = ns // self.h_ns
                self.buffer.advance(ns)
            self._answer(ns)
            self.k = (self.k or 0) + 1
            self.n_done += 1
            self.buffer.advance(self.k * self.h_ns)

    def _answer(self, ns: int) -> None:
        assert self.k is not None
        sample = self.buffer.pop("map", ns)
        sched = self.buffer.pop("scheduling", ns)
        rho_hat = sched.scheduling if self.estimated else sched
        reference = self.buffer.pop("step", ns).reference_mmhg
        t_s = self.k * self.h_s  # same as the in-process loop
        stamp_s = stamp_to_s(sample.stamp_ns, self.h_s, self.h_ns)
        extra = ""
        if (self.n_done == 0 and ns > 0) or self.resyncing:
            extra = self._resync(ns, t_s, ControlInput(
                stamp_s, sample.map_mmhg, reference, rho_hat.K_mmhg_h_per_ml, rho_hat.T_s,
                rho_hat.tau_s, rho_hat.K_sd_mmhg_h_per_ml, rho_hat.T_sd_s, rho_hat.tau_sd_s))
        for warning in apply_operator_requests(self.controller, self.kind, t_s, self.operator):
            self.get_logger().warn(warning)
        self.operator = []
        try:
            out = control(self.controller, t_s, sample.map_mmhg, reference, rho_hat, stamp_s=stamp_s)
        except ControlLawError as exc:  # the run stops with one line; the rows so far are kept
            return self._fail(str(exc))
        alarms = "|".join(a for a in (self._publish_events(ns), extra) if a)
        self.pub_rate.publish(w.encode_infusion(ns, InfusionCommand(out.rate_ml_per_h,
                                                                    self.token)))
        self.pub_status.publish(w.encode_controller_status(ns, ControllerStatus(
            out.mode.value, out.rate_ml_per_h, out.u_a_ml_per_h, out.x_e_mmhg_s, out.saturated,
            out.scheduling_clamped, out.measurement_valid, alarms, self.kind,
            w.counts_text(self.guard.counts))))

    def _resync(self, ns: int, t_s: float, inp: ControlInput) -> str:
        """Started mid-run: seed the law so its first command is the pump's current rate; again
        at the next step if the pump did not apply that command (it came after the timeout)."""
        pump = self.pumps[ns - self.h_ns]
        again = self.resyncing
        self.resyncing = False
        if again and math.isfinite(pump.commanded_ml_per_h):  # the pump applied our command
            self.pumps.clear()
            return ""
        rate = pump.rate_ml_per_h
        if not math.isfinite(rate):  # the pump reported no rate
            return ""
        rejoin(self.controller, rate, inp)
        self.resyncing = True  # confirmed by the pump's report of this step
        message = (f"{'re-joined' if again else 'joined'} the run at t = {t_s:g} s: "
                   f"resynchronised to the pump's {rate:g} ml/h"
                   + (" (the first command came after the step's timeout)" if again else ""))
        self.get_logger().warn(message)
        self.pub_alarm.publish(w.encode_alarm(ns, AlarmEvent(
            AlarmKind.CONTROLLER_RESYNC.value, AlarmPriority.LOW.value, t_s, n.CONTROLLER_NODE,
            message)))
        self.pumps.clear()
        return AlarmKind.CONTROLLER_RESYNC.value

    def _publish_events(self, ns: int) -> str:
        """Publish new mode transitions and alarms; return the alarm kinds of this step."""
        modes, alarms = new_events(self.controller, self._n_transitions, self.kind,
                                   n.CONTROLLER_NODE)
        for event in modes:
            self._publish_mode(ns, event)
        self._n_transitions += len(modes)
        for alarm in alarms:
            self.pub_alarm.publish(w.encode_alarm(ns, alarm))
        return "|".join(a.kind for a in alarms)


def main(args: list[str] | None = None) -> int:
    """Console script ``lpv_controller_node`` (accepts ``--ros-args``)."""
    return run_node(ControllerNode, args, name=n.CONTROLLER_NODE)


if __name__ == "__main__":
    sys.exit(main())
