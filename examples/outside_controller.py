"""An outside controller node written from docs/controllers.md alone (no import from map-testbed).

It follows the minimal contract: for each step it waits for ``scenario/step`` (the reference) and
the ``map`` sample of the same step, computes a PI command (the same law as
``examples/minimal_law.py``, so a run with this node equals ``map-testbed simulate ... --controller
examples/minimal_law.py:MinimalPI``), and publishes ``infusion_rate`` stamped with the step's time.
It leaves when the runner says the run ended (``runner/info``).

    map-testbed run paper_tracking --external-controller my_controller \\
        --external-command ".venv/bin/python examples/outside_controller.py" --out results/outside

Parameters (``--ros-args -p name:=value``): ``kp`` [ml/h per mmHg], ``ti_s`` [s], ``period_s``
(the control period) [s], ``max_rate_ml_per_h`` (the pump's limit) [ml/h].
"""

from __future__ import annotations

import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState

MMHG_TO_PA = 133.322387415
RESENT = "resent_at_ns:"  # frame_id prefix of a MAP sample re-sent at a later step
STEP = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                  history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def stamp_ns(msg: object) -> int:
    s = msg.header.stamp  # type: ignore[attr-defined]
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


class OutsideController(Node):
    def __init__(self) -> None:
        super().__init__("my_controller")
        self.kp = float(self.declare_parameter("kp", 7.0).value)
        self.ti_s = float(self.declare_parameter("ti_s", 250.0).value)
        self.h_s = float(self.declare_parameter("period_s", 1.0).value)
        self.max_rate = float(self.declare_parameter("max_rate_ml_per_h", 120.0).value)
        self.x_e = 0.0
        self.steps: dict[int, float] = {}  # stamp [ns] -> reference [mmHg]
        self.maps: dict[int, float] = {}  # step stamp [ns] -> MAP [mmHg]
        self.done = False
        self.pub = self.create_publisher(JointState, "infusion_rate", STEP)
        self.create_subscription(JointState, "scenario/step", self.on_step, STEP)
        self.create_subscription(FluidPressure, "map", self.on_map, STEP)
        self.create_subscription(DiagnosticArray, "runner/info", self.on_runner, LATCHED)

    def on_step(self, msg: JointState) -> None:
        values = dict(zip(msg.name, msg.position, strict=False))
        self.steps[stamp_ns(msg)] = values["reference_mmhg"]
        self.answer()

    def on_map(self, msg: FluidPressure) -> None:
        frame = msg.header.frame_id
        ns = int(frame[len(RESENT):]) if frame.startswith(RESENT) else stamp_ns(msg)
        self.maps[ns] = msg.fluid_pressure / MMHG_TO_PA
        self.answer()

    def answer(self) -> None:
        for ns in sorted(set(self.steps) & set(self.maps)):
            r, y = self.steps.pop(ns), self.maps.pop(ns)
            e = r - y
            rate = self.kp * (e + self.x_e / self.ti_s)
            held = min(max(rate, 0.0), self.max_rate)
            if not ((rate > held and e > 0) or (rate < held and e < 0)):  # no wind-up
                self.x_e = self.x_e + self.h_s * e
            out = JointState()
            out.header.stamp = msg_time(ns)
            out.name = ["infusion_rate_ml_per_h"]
            out.position = [held]
            self.pub.publish(out)

    def on_runner(self, msg: DiagnosticArray) -> None:
        state = {kv.key: kv.value for kv in msg.status[0].values}.get("state", "") \
            if msg.status else ""
        self.done = state in ("complete", "incomplete", "failed")


def msg_time(ns: int):  # type: ignore[no-untyped-def]
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def main() -> int:
    rclpy.init(args=sys.argv)
    node = OutsideController()
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
