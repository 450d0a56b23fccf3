"""ROS 2 adapter of the control laws: ``lpv_controller_node``.

Thin over :mod:`lpv_controller_node.control` and :mod:`scenarios.closed_loop`: per step ``k`` it
performs step part 2 of docs/architecture.md. When it holds ``map``, ``scheduling`` and
``scenario/step`` all stamped ``t_k`` (buffered by stamp, never by arrival order) it calls
:func:`scenarios.closed_loop.control` and publishes ``infusion_rate`` (the pump command, ml/h) and
``controller/status`` (mode, u_a, x_e, flags), both stamped ``t_k``.

The law is chosen by the ``controller`` parameter (``lpv``, ``pi``, ``manual``; default: the
scenario's first controller); the rest of the configuration comes from the scenario file plus the
overrides in ``scenarios.ros_params.CONTROLLER_PARAMS``.
"""

from __future__ import annotations

import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure, JointState

from lpv_controller_node.control import CONTROLLER_KINDS, ControllerMode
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
        self.k = 0
        self.maps: dict[int, FluidPressure] = {}
        self.scheds: dict[int, JointState] = {}
        self.steps: dict[int, JointState] = {}
        self.finished: str | None = None
        self.error: str | None = None
        self._ready = False

        self.pub_rate = self.create_publisher(JointState, rc.INFUSION_TOPIC, rc.COMMAND_QOS)
        self.pub_status = self.create_publisher(DiagnosticArray, rc.CONTROLLER_STATUS_TOPIC,
                                                rc.STEP_QOS)
        self.pub_info = self.create_publisher(DiagnosticArray, rc.CONTROLLER_INFO_TOPIC,
                                              rc.INFO_QOS)
        self.sub_map = self.create_subscription(FluidPressure, rc.MAP_TOPIC, self._on_map,
                                                rc.RECORDER_QOS)
        self.sub_sched = self.create_subscription(JointState, rc.SCHEDULING_TOPIC,
                                                  self._on_sched, rc.RECORDER_QOS)
        self.sub_step = self.create_subscription(JointState, rc.STEP_TOPIC, self._on_step,
                                                 rc.RECORDER_QOS)
        self.sub_runner = self.create_subscription(DiagnosticArray, rc.RUNNER_INFO_TOPIC,
                                                   self._on_runner_info, rc.INFO_QOS)
        self._publish_info(rc.LEVEL_WARN, "waiting for peers")

    # --- readiness --------------------------------------------------------------------
    def missing_peers(self) -> list[str]:
        missing = []
        for pub, topic, peers in ((self.pub_rate, rc.INFUSION_TOPIC,
                                   (rc.PATIENT_NODE, rc.RUNNER_NODE)),
                                  (self.pub_status, rc.CONTROLLER_STATUS_TOPIC, (rc.RUNNER_NODE,))):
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

    def _publish_info(self, level: int, message: str) -> None:
        sc = self.scenario
        self.pub_info.publish(rc.diagnostic(0, rc.CONTROLLER_NODE, level, message, {
            "state": message,
            "controller": self.kind,
            "scenario_name": sc.name,
            "control_period_s": sc.control_period_s,
            "n_steps_done": self.k,
            "scenario_json": sc.model_dump_json(),
        }))

    # --- lockstep -----------------------------------------------------------------------
    def _keep(self, buf: dict[int, Any], msg: Any) -> None:
        ns = rc.stamp_ns(msg.header.stamp)
        if ns >= self.k * self.h_ns:
            buf[ns] = msg
            self._progress()

    def _on_map(self, msg: FluidPressure) -> None:
        self._keep(self.maps, msg)

    def _on_sched(self, msg: JointState) -> None:
        self._keep(self.scheds, msg)

    def _on_step(self, msg: JointState) -> None:
        self._keep(self.steps, msg)

    def _progress(self) -> None:
        while True:
            ns = self.k * self.h_ns
            if ns not in self.maps or ns not in self.scheds or ns not in self.steps:
                return
            map_msg = self.maps.pop(ns)
            sched = rc.named_values(self.scheds.pop(ns))
            step = rc.named_values(self.steps.pop(ns))
            rho_hat = SchedulingParameters(sched["K_mmhg_h_per_ml"], sched["T_s"], sched["tau_s"])
            t_s = self.k * self.h_s  # same as closed_loop.step
            out = closed_loop.control(self.controller, t_s, rc.pa_to_mmhg(map_msg.fluid_pressure),
                                      step["reference_mmhg"], rho_hat)
            alarms = closed_loop.drain_alarms(self.controller)
            self.pub_rate.publish(rc.joint_state(ns, rc.INFUSION_NAMES, (out.rate_ml_per_h,)))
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
            self.k += 1

    def _on_runner_info(self, msg: DiagnosticArray) -> None:
        state = rc.diagnostic_values(msg).get("state", "")
        if state in ("complete", "incomplete", "failed"):
            self.finished = state


def main(args: list[str] | None = None) -> int:
    """Console script ``lpv_controller_node`` (accepts ``--ros-args``)."""
    return rc.run_node(ControllerNode, args, name=rc.CONTROLLER_NODE)


if __name__ == "__main__":
    sys.exit(main())
