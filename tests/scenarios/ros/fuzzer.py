"""A foreign node that fuzzes a bed (test helper; ``python fuzzer.py PHASE1_S PHASE2_S``).

It reads from the graph which topics the bed's nodes subscribe to (the shipped nodes in its own
namespace and ROS domain) and sends malformed messages of each topic's type: empty and mismatched
name / position arrays, NaN and infinite values, huge arrays, bogus stamps, junk diagnostics and
texts, stamped (where it has a stamp) either bogus or at the step the bed is on. Phase 1 (PHASE1_S
wall seconds, from when every bed node reading a topic is matched with its publisher) fuzzes only
the topics on which a foreign publisher does not stop a run (``/clock``, the operator, the events,
the pump's command topic); phase 2 then fuzzes every topic, from when its new publishers are
matched too (sent earlier, a well-stamped message can stop the run before the bed's graph names
its sender). It prints
``phase2 <sim time ns>`` when phase 2 starts and ``sent <count>`` at the end; it exits with 3 if a
topic has a type it cannot fuzz (the test then fails: every subscribed topic must be covered).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from map_interfaces import names as n
from map_interfaces import wire as w

NAME = "fuzzer"
TYPES = {"sensor_msgs/msg/JointState": JointState, "sensor_msgs/msg/FluidPressure": FluidPressure,
         "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
         "diagnostic_msgs/msg/KeyValue": KeyValue, "rosgraph_msgs/msg/Clock": Clock}
BAD_STAMPS = ((-5, 0), (1, 2_000_000_000), (-2**31, 4_294_967_295))
BAD_VALUES = (math.nan, math.inf, -math.inf, 1e308, -1e308)
JUNK_TEXTS = ("nan", "12,5", "dancing", "", "x" * 5000, "resent_at_ns:zz", "1e999")


def stamps(now_ns: int) -> Iterator[Time]:
    """Bogus stamps, then the step the bed is on (so that a message can match a step)."""
    for sec, nanosec in BAD_STAMPS:
        t = Time()
        t.sec, t.nanosec = sec, nanosec
        yield t
    yield w.time_msg(now_ns)


def joint_states(topic: str, now_ns: int, huge: bool) -> Iterator[JointState]:
    names = list(w.REQUIRED_NAMES.get(topic, ("x",)))
    big = [([f"n{i}" for i in range(1000)], [0.0] * 1000)] if huge else []
    for stamp in stamps(now_ns):
        for labels, values in ((names, [1.0]), ([], []), (names, [math.nan] * len(names)),
                               (names, [math.inf] * len(names)), ([], [1.0, 2.0]), *big,
                               (names, [-1.5] * len(names)), (names + ["extra"], [0.0] * 99)):
            msg = JointState(name=labels, position=values)
            msg.header.stamp = stamp
            msg.header.frame_id = "resent_at_ns:zz"
            yield msg
    for value in BAD_VALUES:  # the right names, at the bed's step, values no bed sends
        msg = JointState(name=names, position=[value] * len(names))
        msg.header.stamp = w.time_msg(now_ns)
        yield msg


def pressures(now_ns: int, _huge: bool) -> Iterator[FluidPressure]:
    for stamp in stamps(now_ns):
        for value in BAD_VALUES:
            msg = FluidPressure(fluid_pressure=value, variance=-1.0)
            msg.header.stamp = stamp
            msg.header.frame_id = "resent_at_ns:99999999999999999999999"
            yield msg


JUNK_KEYS = ("state", "mode", "rate_ml_per_h", "delivered_ml_per_h", "stale_commands",
             "n_steps_done", "seed", "commander_token", "scenario_json", "priority", "t_s",
             "control_period_s")


def diagnostics(now_ns: int, huge: bool) -> Iterator[DiagnosticArray]:
    many = [KeyValue(key=str(i), value="1") for i in range(2000 if huge else 65)]
    junk = [[DiagnosticStatus(level=b"\xff", name=NAME, message=text,
                              values=[KeyValue(key=k, value=text) for k in JUNK_KEYS])]
            for text in JUNK_TEXTS]
    for stamp in stamps(now_ns):
        for statuses in ([], [DiagnosticStatus()] * 20, [DiagnosticStatus(name="x", values=many)],
                         *junk):
            msg = DiagnosticArray(status=list(statuses))
            msg.header.stamp = stamp
            yield msg


def key_values(_now_ns: int, _huge: bool) -> Iterator[KeyValue]:
    """Requests no operator console makes: junk keys, and manual with rates that do not read
    (a valid request would be an operator's command, not a malformed message)."""
    for key in ("manual", "MANUAL ", "x" * 10000, ""):
        for value in JUNK_TEXTS + ("inf", "-inf"):
            yield KeyValue(key=key, value=value)


def clocks(now_ns: int, _huge: bool) -> Iterator[Clock]:
    for stamp in list(stamps(now_ns))[:-1]:  # only bogus times: a valid one is not malformed
        yield Clock(clock=stamp)


def messages(topic: str, msg_type: Any, now_ns: int, huge: bool) -> Iterator[Any]:
    """The malformed messages of one round on ``topic`` (huge arrays only when ``huge``)."""
    if msg_type is JointState:
        return joint_states(topic, now_ns, huge)
    return {FluidPressure: pressures, DiagnosticArray: diagnostics, KeyValue: key_values,
            Clock: clocks}[msg_type](now_ns, huge)


def main() -> int:
    phase1_s, phase2_s = float(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node(NAME)
    now = [0]

    def on_clock(msg: Clock) -> None:  # the runner's time (this node's own bogus ones skipped)
        if 0 <= msg.clock.sec and msg.clock.nanosec < 1_000_000_000:
            now[0] = max(now[0], w.decode_clock(msg))
    node.create_subscription(Clock, n.CLOCK_TOPIC, on_clock, w.CLOCK_QOS)
    topics: dict[str, Any] = {}
    readers: dict[str, set[str]] = {}  # topic -> the bed nodes subscribed to it
    end = time.monotonic() + 10.0
    while time.monotonic() < end and len(topics) < 15:  # the bed's subscriptions (graph)
        rclpy.spin_once(node, timeout_sec=0.1)
        known = {name for name, ns in node.get_node_names_and_namespaces() if ns == "/"}
        for bed_node in {n.PATIENT_NODE, n.CONTROLLER_NODE, n.RUNNER_NODE} & known:
            for topic, types in node.get_subscriber_names_and_types_by_node(bed_node, "/"):
                if types[0] not in TYPES:
                    print(f"cannot fuzz {topic} of type {types[0]}", flush=True)
                    return 3
                topics[topic] = TYPES[types[0]]
                readers.setdefault(topic, set()).add(bed_node)
    print("topics", " ".join(sorted(topics)), flush=True)
    stops = {f"/{t}" for t in n.PUBLISHER_OF if t != n.INFUSION_TOPIC}

    def publishers(chosen: list[str]) -> dict[str, Any]:  # a publisher is on the graph at once
        return {t: node.create_publisher(topics[t], t, w.TOPICS.get(
            t.lstrip("/"), w.TOPICS.get(t, (None, w.STEP_QOS)))[1]) for t in chosen}

    def matched(chosen: dict[str, Any]) -> None:
        """Wait (at most 10 s) until every bed node reading a topic is matched with its publisher:
        under load discovery takes seconds, and a message sent before is lost to that node."""
        end = time.monotonic() + 10.0
        while time.monotonic() < end and any(
                pub.get_subscription_count() < len(readers[t]) for t, pub in chosen.items()):
            rclpy.spin_once(node, timeout_sec=0.05)

    pubs = publishers([t for t in topics if t not in stops])
    matched(pubs)
    sent, t0, phase2, huge = 0, time.monotonic(), False, set(pubs)
    while (elapsed := time.monotonic() - t0) < phase1_s + phase2_s:
        if elapsed >= phase1_s and not phase2:
            phase2 = True
            print(f"phase2 {now[0]}", flush=True)
            new = publishers([t for t in topics if t in stops])
            matched(new)  # the bed's graph names a publisher about when it matches it
            pubs.update(new)
            huge |= set(new)
        for topic, pub in pubs.items():  # huge arrays in the first round of a topic only
            for msg in messages(topic.lstrip("/"), topics[topic], now[0], topic in huge):
                pub.publish(msg)
                sent += 1
        huge.clear()
        rclpy.spin_once(node, timeout_sec=0.25)
    print(f"sent {sent}", flush=True)
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
