"""``map-testbed topics`` and ``map-testbed echo``: a small stand-in for the ``ros2 topic`` CLI.

The ``ros2`` CLI is not installable from PyPI; these commands use rclpy only. ``echo`` prints
each message as YAML like ``ros2 topic echo`` (``---`` between messages) and, for
``sensor_msgs/FluidPressure``, adds a comment with the pressure in mmHg.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from typing import Any

from map_interfaces.units import pa_to_mmhg


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, bytes | bytearray):
        return str(value[0]) if len(value) == 1 else repr(list(value))
    if isinstance(value, str):
        if value == "" or value.lower() in ("true", "false", "null", "yes", "no", "~") or \
                _is_number(value) or any(c in value for c in ":#{}[]'\"\n,&*!|>%@`") or \
                value.strip() != value:
            return "'" + value.replace("'", "''") + "'"
        return value
    return str(value)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def message_to_yaml(msg: Any, indent: int = 0) -> str:
    """YAML text of a ROS message in ``ros2 topic echo`` layout."""
    pad = "  " * indent
    lines: list[str] = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{pad}{name}:")
            lines.append(message_to_yaml(value, indent + 1))
        elif isinstance(value, list | tuple) or (hasattr(value, "tolist")
                                                  and not isinstance(value, str | bytes)):
            items = list(value.tolist() if hasattr(value, "tolist") else value)
            if not items:
                lines.append(f"{pad}{name}: []")
                continue
            lines.append(f"{pad}{name}:")
            for item in items:
                if hasattr(item, "get_fields_and_field_types"):
                    sub = message_to_yaml(item, indent + 1).splitlines()
                    first = sub[0].strip()
                    lines.append(f"{pad}- {first}")
                    lines.extend(f"{pad}{ln[len(pad):]}" if ln.startswith(pad) else ln
                                 for ln in sub[1:])
                else:
                    lines.append(f"{pad}- {_yaml_scalar(item)}")
        else:
            lines.append(f"{pad}{name}: {_yaml_scalar(value)}")
    return "\n".join(lines)


def _msg_class(type_name: str) -> Any:
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _start(name: str) -> tuple[Any, Any]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, start_parameter_services=False)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    return node, ex


def list_topics(wait_s: float = 2.0, verbose: bool = False) -> int:
    """Print the topics seen in this ROS domain (after ``wait_s`` of discovery)."""
    import rclpy

    node, ex = _start("map_testbed_topics")
    try:
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
        topics = sorted(node.get_topic_names_and_types())
        if not topics:
            print("no topics (is a run going on in this ROS_DOMAIN_ID?)", file=sys.stderr)
            return 1
        for name, types in topics:
            if not verbose:
                print(f"{name} [{', '.join(types)}]")
                continue
            pubs = sorted({i.node_name for i in node.get_publishers_info_by_topic(name)})
            subs = sorted({i.node_name for i in node.get_subscriptions_info_by_topic(name)})
            print(f"{name} [{', '.join(types)}]\n  publishers: {', '.join(pubs) or '-'}\n"
                  f"  subscribers: {', '.join(subs) or '-'}")
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def choose_qos(offered: list[Any]) -> Any:
    """A subscription QoS that matches every publisher, as ``ros2 topic echo`` chooses it.

    Reliable if every publisher is reliable, else best effort; transient local if every
    publisher is (so a late console gets the latched samples: the mode transitions and alarms
    so far), else volatile; keep last with the largest publisher depth (at least 10).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offered)
    depth = max([10, *(int(q.depth) for q in offered if q.history == HistoryPolicy.KEEP_LAST)])
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


def echo(topic: str, once: bool = False, count: int = 0, timeout_s: float = 0.0,
         type_wait_s: float = 30.0, out: Any = None) -> int:
    """Print messages of ``topic`` as YAML until Ctrl-C, ``--once`` or ``count`` messages."""
    import rclpy

    out = out or sys.stdout
    node, ex = _start("map_testbed_echo")
    try:
        fq = node.resolve_topic_name(topic)
        end = time.monotonic() + type_wait_s
        type_name = None
        publishers: list[Any] = []
        while type_name is None:
            # Wait for a publisher, not just the topic: a subscriber alone (the runner's) names
            # the type before the publisher's QoS is known, and a volatile guess loses the latch.
            publishers = node.get_publishers_info_by_topic(fq)
            if publishers:
                type_name = publishers[0].topic_type
            else:
                if time.monotonic() > end:
                    print(f"map-testbed echo: no publisher of '{fq}' seen within "
                          f"{type_wait_s:g} s", file=sys.stderr)
                    return 1
                ex.spin_once(timeout_sec=0.1)
        msg_type = _msg_class(type_name)
        qos = choose_qos([i.qos_profile for i in publishers])
        seen = [0]
        limit = 1 if once else count

        def cb(msg: Any) -> None:
            text = message_to_yaml(msg)
            if type_name == "sensor_msgs/msg/FluidPressure":
                text += f"\n# MAP = {pa_to_mmhg(msg.fluid_pressure):.6g} mmHg"
            print(text + "\n---", file=out, flush=True)
            seen[0] += 1

        node.create_subscription(msg_type, fq, cb, qos)
        stop = time.monotonic() + timeout_s if timeout_s > 0 else math.inf
        while (limit == 0 or seen[0] < limit) and time.monotonic() < stop:
            ex.spin_once(timeout_sec=0.1)
        if limit and seen[0] < limit:
            print(f"map-testbed echo: {seen[0]} of {limit} messages on '{fq}' before the "
                  "timeout", file=sys.stderr)
            return 1
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
