"""ROS 2 adapter of the control laws: ``lpv_controller_node``.

Thin over :mod:`lpv_controller_node.control` and :mod:`scenarios.closed_loop`: per step ``k`` it
performs step part 2 of docs/architecture.md. When it holds ``map``, ``scheduling`` and
``scenario/step`` all stamped ``t_k`` (buffered by stamp, never by arrival order) it calls
:func:`scenarios.closed_loop.control` and publishes ``infusion_rate`` (the pump command, ml/h) and
``controller/status`` (mode, u_a, x_e, flags), both stamped ``t_k``.

Safety across processes:

- the MAP sample's own ``header.stamp`` is passed as the sample stamp and the step time as the
  supervisor's clock (:func:`scenarios.closed_loop.control` with ``stamp_s``), so stale,
  duplicated and future samples are judged in sim time exactly as in-process;
- every mode transition of the supervisor is published with its reason on ``controller/mode``,
  every alarm with its priority on ``alarms`` (both latched with history: EVENT QoS);
- an operator requests MANUAL (with a rate), AUTO (bumpless) or STOPPED on
  ``controller/operator`` (``diagnostic_msgs/KeyValue``: key ``manual`` / ``auto`` / ``stop``,
  value the manual rate in ml/h); a request takes effect at the next step;
- commands carry this process's commander token in ``header.frame_id`` (announced in the
  latched ``controller/info``); the pump applies only commands that carry it;
- a controller started in the middle of a run (after a crash) re-synchronises from the pump: it
  seeds its law so that its first command equals the rate the pump reported for the previous
  step (``pump/status``), raising ``controller_resync``.

The law is chosen by the ``controller`` parameter (``lpv``, ``pi``, ``manual``; default: the
scenario's first controller); the rest of the configuration comes from the scenario file plus the
overrides in ``scenarios.ros_params.CONTROLLER_PARAMS``.
"""

from __future__ import annotations

import math
import secrets
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure, JointState

from lpv_controller_node.control import CONTROLLER_KINDS, ControlInput, ControllerMode
from lpv_controller_node.safety import SupervisedController, resync_law
from map_patient_node.patient import SchedulingParameters
from scenarios import closed_loop
from scenarios import ros_common as rc
from scenarios.ros_params import (
    CONTROLLER_PARAMS,
    NodeConfigError,
    declare,
    declare_scenario,
    reject_changes,
)

_MODE_LEVEL = {ControllerMode.AUTO: rc.LEVEL_OK, ControllerMode.MANUAL: rc.LEVEL_OK,
               ControllerMode.FALLBACK: rc.LEVEL_WARN, ControllerMode.STOPPED: rc.LEVEL_ERROR}


class ControllerNode(Node):
    """One controller; lockstep over topics (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        overrides = list(kwargs.pop("parameter_overrides", []))
        overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, True))
        super().__init__(rc.CONTROLLER_NODE, parameter_overrides=overrides, **kwargs)
        self.scenario = declare_scenario(self, CONTROLLER_PARAMS)
        self.kind = str(declare(self, "control_law", self.scenario.controllers[0],
                                "Control law: one of " + ", ".join(CONTROLLER_KINDS) +
                                " (default: the scenario's first controller)."))
        if self.kind not in CONTROLLER_KINDS:
            raise NodeConfigError(f"parameter 'control_law': {self.kind!r} is not one of "
                                  + ", ".join(CONTROLLER_KINDS))
        self.exit_on_complete = bool(declare(
            self, "exit_on_complete", True,
            "Exit when the runner reports the run finished [bool]."))
        self.add_on_set_parameters_callback(reject_changes)
        self.controller = closed_loop.build_controller(self.scenario, self.kind)
        self.h_s = self.scenario.control_period_s
        self.h_ns = rc.period_ns(self.h_s)
        self.k: int | None = None  # next step to answer; None until the first step is seen
        self.n_done = 0
        self.maps: dict[int, FluidPressure] = {}
        self.scheds: dict[int, JointState] = {}
        self.steps: dict[int, JointState] = {}
        self.pumps: dict[int, DiagnosticArray] = {}
        self.operator: list[tuple[str, str]] = []
        self.finished: str | None = None
        self.error: str | None = None
        self._ready = False
        self._n_transitions = 0
        self.token = f"{rc.CONTROLLER_NODE}:{secrets.token_hex(8)}"

        self.pub_rate = self.create_publisher(JointState, rc.INFUSION_TOPIC, rc.COMMAND_QOS)
        self.pub_status = self.create_publisher(DiagnosticArray, rc.CONTROLLER_STATUS_TOPIC,
                                                rc.STEP_QOS)
        self.pub_info = self.create_publisher(DiagnosticArray, rc.CONTROLLER_INFO_TOPIC,
                                              rc.INFO_QOS)
        self.pub_mode = self.create_publisher(DiagnosticArray, rc.CONTROLLER_MODE_TOPIC,
                                              rc.EVENT_QOS)
        self.pub_alarm = self.create_publisher(DiagnosticArray, rc.ALARMS_TOPIC, rc.EVENT_QOS)
        self.sub_map = self.create_subscription(FluidPressure, rc.MAP_TOPIC, self._on_map,
                                                rc.RECORDER_QOS)
        self.sub_sched = self.create_subscription(JointState, rc.SCHEDULING_TOPIC,
                                                  self._on_sched, rc.RECORDER_QOS)
        self.sub_step = self.create_subscription(JointState, rc.STEP_TOPIC, self._on_step,
                                                 rc.RECORDER_QOS)
        self.sub_pump = self.create_subscription(DiagnosticArray, rc.PUMP_STATUS_TOPIC,
                                                 self._on_pump, rc.RECORDER_QOS)
        self.sub_operator = self.create_subscription(KeyValue, rc.OPERATOR_TOPIC,
                                                     self._on_operator, rc.COMMAND_QOS)
        self.sub_runner = self.create_subscription(DiagnosticArray, rc.RUNNER_INFO_TOPIC,
                                                   self._on_runner_info, rc.INFO_QOS)
        self._publish_info(rc.LEVEL_WARN, "waiting for peers")
        mode = getattr(self.controller, "mode", ControllerMode.AUTO)
        self._publish_mode(0, 0.0, mode, "not started" if isinstance(
            self.controller, SupervisedController) else f"{self.kind} law, not supervised", "")

    # --- readiness --------------------------------------------------------------------
    def missing_peers(self) -> list[str]:
        missing = []
        for pub, topic, peers in ((self.pub_rate, rc.INFUSION_TOPIC,
                                   (rc.PATIENT_NODE, rc.RUNNER_NODE)),
                                  (self.pub_status, rc.CONTROLLER_STATUS_TOPIC, (rc.RUNNER_NODE,)),
                                  (self.pub_info, rc.CONTROLLER_INFO_TOPIC, (rc.PATIENT_NODE,))):
            if not rc.writer_matched(self, pub, topic, peers):
                missing.append(f"'{topic}' readers ({', '.join(peers)})")
        for sub, topic in ((self.sub_map, rc.MAP_TOPIC), (self.sub_sched, rc.SCHEDULING_TOPIC),
                           (self.sub_step, rc.STEP_TOPIC)):
            if sub.get_publisher_count() < 1:
                missing.append(f"'{topic}' writer")
        return missing

    def poll(self) -> None:
        if not self._ready and not self.missing_peers():
            self._ready = True
            self._publish_info(rc.LEVEL_OK, "ready")
            self.get_logger().info(f"ready ({self.kind}): all peers matched")
            self._progress()

    def _publish_info(self, level: int, message: str) -> None:
        sc = self.scenario
        self.pub_info.publish(rc.diagnostic(0, rc.CONTROLLER_NODE, level, message, {
            "state": message,
            "controller": self.kind,
            "scenario_name": sc.name,
            "control_period_s": sc.control_period_s,
            "n_steps_done": self.n_done,
            "commander_token": self.token,
            "scenario_json": sc.model_dump_json(),
        }))

    def _publish_mode(self, ns: int, t_s: float, mode: ControllerMode, reason: str,
                      previous: str) -> None:
        self.pub_mode.publish(rc.diagnostic(
            ns, rc.CONTROLLER_NODE, _MODE_LEVEL.get(mode, rc.LEVEL_WARN), mode.value,
            {"mode": mode.value, "reason": reason, "t_s": t_s, "previous": previous,
             "controller": self.kind}))

    # --- lockstep -----------------------------------------------------------------------
    def _keep(self, buf: dict[int, Any], ns: int, msg: Any) -> None:
        if self.k is None or ns >= self.k * self.h_ns:
            buf[ns] = msg
            self._progress()

    def _on_map(self, msg: FluidPressure) -> None:
        self._keep(self.maps, rc.delivery_ns(msg), msg)

    def _on_sched(self, msg: JointState) -> None:
        self._keep(self.scheds, rc.stamp_ns(msg.header.stamp), msg)

    def _on_step(self, msg: JointState) -> None:
        self._keep(self.steps, rc.stamp_ns(msg.header.stamp), msg)

    def _on_pump(self, msg: DiagnosticArray) -> None:
        if self.n_done == 0:  # only needed to re-synchronise a (re)started controller
            ns = rc.stamp_ns(msg.header.stamp)
            self.pumps = {ns: msg}
            self._progress()

    def _on_operator(self, msg: KeyValue) -> None:
        self.operator.append((msg.key.strip().lower(), msg.value.strip()))

    def _complete(self, ns: int) -> bool:
        if ns not in self.maps or ns not in self.scheds or ns not in self.steps:
            return False
        # joining a run in progress: wait for the pump's report of the previous step
        return self.n_done > 0 or ns == 0 or (ns - self.h_ns) in self.pumps

    def _progress(self) -> None:
        if not self._ready:
            return
        while True:
            ns = -1 if self.k is None else self.k * self.h_ns
            if not self._complete(ns):
                later = sorted(n for n in self.steps if n > ns and self._complete(n))
                if not later:
                    return
                if self.k is not None:
                    self.get_logger().warn(f"step {self.k} never completed: skipping to "
                                           f"step {later[0] // self.h_ns}")
                ns = later[0]
                self.k = ns // self.h_ns
                for buf in (self.maps, self.scheds, self.steps):
                    for old in [n for n in buf if n < ns]:
                        del buf[old]
            self._answer(ns)
            self.k = (self.k or 0) + 1
            self.n_done += 1

    def _answer(self, ns: int) -> None:
        assert self.k is not None
        map_msg = self.maps.pop(ns)
        sched = rc.named_values(self.scheds.pop(ns))
        step = rc.named_values(self.steps.pop(ns))
        # a malformed message (missing names) gives NaN: the supervisor's conservative path
        nan = math.nan
        rho_hat = SchedulingParameters(sched.get("K_mmhg_h_per_ml", nan), sched.get("T_s", nan),
                                       sched.get("tau_s", nan))
        step.setdefault("reference_mmhg", nan)
        t_s = self.k * self.h_s  # same as closed_loop.step
        stamp_s = rc.stamp_to_s(rc.stamp_ns(map_msg.header.stamp), self.h_s, self.h_ns)
        map_mmhg = rc.pa_to_mmhg(map_msg.fluid_pressure)
        extra: list[str] = []
        if self.n_done == 0 and ns > 0:
            extra.append(self._resync(ns, t_s, stamp_s, map_mmhg, step["reference_mmhg"],
                                      rho_hat))
        self._apply_operator(ns, t_s)
        out = closed_loop.control(self.controller, t_s, map_mmhg, step["reference_mmhg"],
                                  rho_hat, stamp_s=stamp_s)
        alarms = self._publish_events(ns)
        alarms = "|".join(a for a in (alarms, *extra) if a)
        msg = rc.joint_state(ns, rc.INFUSION_NAMES, (out.rate_ml_per_h,))
        msg.header.frame_id = self.token
        self.pub_rate.publish(msg)
        self.pub_status.publish(rc.diagnostic(
            ns, rc.CONTROLLER_NODE, _MODE_LEVEL.get(out.mode, rc.LEVEL_WARN),
            out.mode.value, {
                "mode": out.mode.value,
                "rate_ml_per_h": out.rate_ml_per_h,
                "u_a_ml_per_h": out.u_a_ml_per_h,
                "x_e_mmhg_s": out.x_e_mmhg_s,
                "saturated": out.saturated,
                "scheduling_clamped": out.scheduling_clamped,
                "measurement_valid": out.measurement_valid,
                "alarms": alarms,
                "controller": self.kind,
            }))

    def _resync(self, ns: int, t_s: float, stamp_s: float, map_mmhg: float,
                reference_mmhg: float, rho_hat: SchedulingParameters) -> str:
        """Started mid-run: seed the law so its first command is the pump's current rate."""
        values = rc.diagnostic_values(self.pumps[ns - self.h_ns])
        rate = float(values.get("rate_ml_per_h", "nan"))
        if not math.isfinite(rate):
            return ""
        law = self.controller.law if isinstance(self.controller, SupervisedController) \
            else self.controller
        inp = ControlInput(stamp_s, map_mmhg, reference_mmhg, rho_hat.K_mmhg_h_per_ml,
                           rho_hat.T_s, rho_hat.tau_s)
        if math.isfinite(map_mmhg):
            resync_law(law, rate, inp)
        if isinstance(self.controller, SupervisedController):
            self.controller.rate_ml_per_h = rate
        message = f"joined the run at t = {t_s:g} s: resynchronised to the pump's {rate:g} ml/h"
        self.get_logger().warn(message)
        self.pub_alarm.publish(rc.alarm_msg(ns, rc.CONTROLLER_NODE, "controller_resync", "low",
                                            message, t_s))
        self.pumps.clear()
        return "controller_resync"

    def _apply_operator(self, ns: int, t_s: float) -> None:
        """Operator requests received since the last step take effect at this step."""
        requests, self.operator = self.operator, []
        for key, value in requests:
            ctl = self.controller
            if not isinstance(ctl, SupervisedController):
                self.get_logger().warn(f"operator request {key!r} refused: the {self.kind} law "
                                       "is not supervised")
                continue
            try:
                if key == "manual":
                    ctl.request_manual(t_s, float(value), reason=f"operator: manual {value} ml/h")
                elif key == "auto":
                    ctl.request_auto(t_s, reason="operator: auto")
                elif key == "stop":
                    ctl.request_stop(t_s, reason="operator: stop")
                else:
                    raise ValueError("key must be manual, auto or stop")
            except Exception as exc:  # a bad request never stops the loop
                self.get_logger().warn(f"operator request {key!r} {value!r} refused: {exc}")

    def _publish_events(self, ns: int) -> str:
        """Publish new mode transitions and alarms; return the alarm kinds of this step."""
        ctl = self.controller
        if not isinstance(ctl, SupervisedController):
            return ""
        previous = ctl.transitions[self._n_transitions - 1][1].value \
            if self._n_transitions else ControllerMode.STOPPED.value
        for t, mode, reason in ctl.transitions[self._n_transitions:]:
            self._publish_mode(ns, t, mode, reason, previous)
            previous = mode.value
        self._n_transitions = len(ctl.transitions)
        alarms = ctl.drain_alarms()
        for a in alarms:
            self.pub_alarm.publish(rc.alarm_msg(ns, rc.CONTROLLER_NODE, a.kind.value,
                                                a.priority.value, a.message, a.t_s))
        return "|".join(a.kind.value for a in alarms)

    def _on_runner_info(self, msg: DiagnosticArray) -> None:
        state = rc.diagnostic_values(msg).get("state", "")
        if state in ("complete", "incomplete", "failed"):
            self.finished = state


def main(args: list[str] | None = None) -> int:
    """Console script ``lpv_controller_node`` (accepts ``--ros-args``)."""
    return rc.run_node(ControllerNode, args, name=rc.CONTROLLER_NODE)


if __name__ == "__main__":
    sys.exit(main())
