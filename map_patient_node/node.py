"""ROS 2 adapter of the virtual patient: ``map_patient_node``.

Thin over :mod:`map_patient_node.patient` and :mod:`scenarios.closed_loop`: per step ``k`` it
performs step parts 1 and 3 of docs/architecture.md, in order, driven by events (never by a
timer):

1. on ``scenario/step`` stamped ``t_k``: :func:`scenarios.closed_loop.measure`, then publish
   ``map`` (FluidPressure, Pa), ``scheduling`` (the estimate) and ``patient/truth``, stamped t_k;
3. on ``infusion_rate`` stamped ``t_k``: :func:`scenarios.closed_loop.actuate` to ``t_{k+1}``.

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
        self.k = 0
        self.measured = False  # step k measured, waiting for its rate
        self.steps: dict[int, JointState] = {}
        self.rates: dict[int, JointState] = {}
        self.finished: str | None = None
        self.error: str | None = None
        self._ready = False

        self.pub_map = self.create_publisher(FluidPressure, rc.MAP_TOPIC, rc.STEP_QOS)
        self.pub_sched = self.create_publisher(JointState, rc.SCHEDULING_TOPIC, rc.STEP_QOS)
        self.pub_truth = self.create_publisher(JointState, rc.TRUTH_TOPIC, rc.STEP_QOS)
        self.pub_info = self.create_publisher(DiagnosticArray, rc.PATIENT_INFO_TOPIC,
                                              rc.INFO_QOS)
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
                                  (self.pub_truth, rc.TRUTH_TOPIC, (rc.RUNNER_NODE,))):
            if not rc.writer_matched(self, pub, topic, peers):
                missing.append(f"'{topic}' readers ({', '.join(peers)})")
        if self.sub_step.get_publisher_count() < 1:
            missing.append(f"'{rc.STEP_TOPIC}' writer (runner)")
        if self.sub_rate.get_publisher_count() < 1:
            missing.append(f"'{rc.INFUSION_TOPIC}' writer (controller)")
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
            "scenario_json": sc.model_dump_json(),
        }))

    # --- lockstep -----------------------------------------------------------------------
    def _on_step(self, msg: JointState) -> None:
        ns = rc.stamp_ns(msg.header.stamp)
        if ns >= self.k * self.h_ns:
            self.steps[ns] = msg
            self._progress()

    def _on_rate(self, msg: JointState) -> None:
        ns = rc.stamp_ns(msg.header.stamp)
        if ns >= self.k * self.h_ns:
            self.rates[ns] = msg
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
                if rate is None:
                    return
                values = rc.named_values(rate)
                closed_loop.actuate(self.patient, values["infusion_rate_ml_per_h"], self.h_s)
                self.k += 1
                self.measured = False

    def _measure(self, ns: int, step: JointState) -> None:
        t_s = self.k * self.h_s  # same as closed_loop.step
        meas, rho_hat = closed_loop.measure(self.patient, self.scenario, t_s)
        sent = rc.named_values(step).get("output_disturbance_mmhg", math.nan)
        if sent != meas.output_disturbance_mmhg:
            self._fail(f"step {self.k}: the runner's output disturbance {sent!r} mmHg differs "
                       f"from this patient's scenario ({meas.output_disturbance_mmhg!r} mmHg): "
                       "nodes were started with different scenarios")
            return
        self.pub_map.publish(rc.fluid_pressure(ns, meas.map_mmhg))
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
