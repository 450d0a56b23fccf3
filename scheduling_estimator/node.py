"""ROS 2 adapter of the scheduling estimator: ``scheduling_estimator_node`` (the fourth process).

Thin over :class:`scheduling_estimator.estimator.SchedulingEstimator`. It subscribes
only to what a bedside system sees: ``map`` (the monitor's sample with its acquisition stamp)
and ``pump/status`` (the rate the pump delivered). Per step ``k``, when it holds the sample
delivered at ``t_k`` and, after the first step, the pump's report of step ``k - 1`` (the rate
delivered over ``[t_{k-1}, t_k)``), both buffered by stamp, it calls ``update`` exactly as the
in-process loop does (:func:`scenarios.engine.closed_loop.step`) and publishes
``scheduling/estimate`` stamped ``t_k``; the controller waits for it before computing step
``k``. Readiness and the effective scenario go on the latched ``estimator/info``; the node
leaves with the runner. Its settings come from the scenario's ``scheduling.estimator`` section,
plus ``control_period_s`` and ``patient.baseline_map_mmhg`` (``map_interfaces.params``).
"""

from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.lockstep_peer import LockstepPeer
from map_interfaces.messages import STATE_WAITING_FOR_PEERS, EstimatorInfo
from map_interfaces.node_runtime import missing_publishers, missing_writers, run_node
from map_interfaces.params import ESTIMATOR_PARAMS
from map_interfaces.stamps import stamp_to_s
from scheduling_estimator.estimator import SchedulingEstimator, estimator_config


class EstimatorNode(LockstepPeer):
    """One scheduling estimator; lockstep over topics (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(n.ESTIMATOR_NODE, ESTIMATOR_PARAMS, ("map", "pump"),
                         n.ESTIMATOR_INFO_TOPIC, **kwargs)
        self.estimator = SchedulingEstimator(estimator_config(self.scenario))
        # load (or, once per machine, compile) the kernel now, before the node says it is ready:
        # the runner's watchdog would otherwise count the compilation against step 0
        self.estimator.update(0.0, math.nan, None)
        self.estimator.reset()
        self.k: int | None = None  # next step to estimate; None until the first sample is seen
        self.n_done = 0

        self.pub_estimate = self.create_publisher(JointState, n.ESTIMATE_TOPIC, w.STEP_QOS)
        self.sub_map = self.listen(n.MAP_TOPIC, lambda ns, v: self._keep("map", ns, v),
                                   w.RECORDER_QOS)
        self.sub_pump = self.listen(n.PUMP_STATUS_TOPIC, lambda ns, v: self._keep("pump", ns, v),
                                    w.RECORDER_QOS)
        self._publish_info(w.LEVEL_WARN, STATE_WAITING_FOR_PEERS)

    # --- readiness --------------------------------------------------------------------
    def missing_peers(self) -> list[str]:
        """What is not matched yet (empty when every writer has its readers)."""
        missing = missing_writers(((self, self.pub_estimate, n.ESTIMATE_TOPIC,
                                    (n.CONTROLLER_NODE, n.RUNNER_NODE)),))
        return missing + missing_publishers(((self.sub_map, n.MAP_TOPIC, n.PATIENT_NODE),
                                             (self.sub_pump, n.PUMP_STATUS_TOPIC, n.PATIENT_NODE)))

    def _info(self, level: int, state: str) -> DiagnosticArray:
        sc = self.scenario
        return w.encode_estimator_info(level, EstimatorInfo(
            state, sc.name, sc.control_period_s, self.n_done, sc.model_dump_json()))

    # --- lockstep -----------------------------------------------------------------------
    def _progress(self) -> None:
        if not self._ready:
            return
        while True:
            if self.k is None:
                first = self.buffer.stamps("map")
                if not first:
                    return
                self.k = first[0] // self.h_ns
                if self.k > 0:
                    self.get_logger().warn(f"joined the run at step {self.k}: estimating from "
                                           "the priors")
            ns = self.k * self.h_ns
            if not self.buffer.has("map", ns) or (
                    self.n_done > 0 and not self.buffer.has("pump", ns - self.h_ns)):
                return
            self._answer(ns)
            self.k += 1
            self.n_done += 1
            self.buffer.advance(ns)  # keeps this step's pump report, needed by the next step

    def _answer(self, ns: int) -> None:
        """One period, with the arguments the in-process loop passes (same floats, same order)."""
        assert self.k is not None
        sample = self.buffer.pop("map", ns)
        pump = self.buffer.pop("pump", ns - self.h_ns) if self.n_done > 0 else None
        rate = None if pump is None else pump.delivered_ml_per_h
        if pump is not None and not math.isfinite(pump.commanded_ml_per_h):
            self.guard.controller_silent()  # a new controller node soon is its restart
        estimate = self.estimator.update(self.k * self.h_s, sample.map_mmhg, rate,
                                         stamp_to_s(sample.stamp_ns, self.h_s, self.h_ns))
        self.pub_estimate.publish(w.encode_estimate(ns, estimate))


def main(args: list[str] | None = None) -> int:
    """Console script ``scheduling_estimator_node`` (accepts ``--ros-args``)."""
    return run_node(EstimatorNode, args, name=n.ESTIMATOR_NODE)


if __name__ == "__main__":
    sys.exit(main())
