"""What the three ROS 2 processes share: topic names, QoS profiles, message conversions, sim time.

This module (and the node / harness modules) is the only place that imports ``rclpy``; the pure
cores never do. Everything about the wire lives here so that the topic table in ``docs/ros.md``
has one source:

=========================  ==============================  ==========================  ==========
topic (relative)           type                            publisher                   QoS
=========================  ==============================  ==========================  ==========
``/clock``                 rosgraph_msgs/Clock             scenario_runner_node        CLOCK
``scenario/step``          sensor_msgs/JointState          scenario_runner_node        STEP
``map``                    sensor_msgs/FluidPressure [Pa]  map_patient_node            STEP
``scheduling``             sensor_msgs/JointState          map_patient_node            STEP
``patient/truth``          sensor_msgs/JointState          map_patient_node            STEP
``infusion_rate``          sensor_msgs/JointState          lpv_controller_node         COMMAND
``controller/status``      diagnostic_msgs/DiagnosticArray lpv_controller_node         STEP
``controller/mode``        diagnostic_msgs/DiagnosticArray lpv_controller_node         EVENT
``controller/operator``    diagnostic_msgs/KeyValue        operator (any)              COMMAND
``pump/status``            diagnostic_msgs/DiagnosticArray map_patient_node (pump)     STEP
``alarms``                 diagnostic_msgs/DiagnosticArray controller and pump         EVENT
``scenario/command_timeout`` sensor_msgs/JointState        scenario_runner_node        STEP
``patient/info`` ...       diagnostic_msgs/DiagnosticArray each node (readiness)       INFO
=========================  ==============================  ==========================  ==========

Stamps: step ``k`` is stamped ``t_k = k h`` as an integer number of nanoseconds (``k * h_ns``),
so matching by stamp is exact; the float ``t_s = k * h`` the cores see is computed from ``k`` the
same way :func:`scenarios.closed_loop.step` computes it.
"""

from __future__ import annotations

import contextlib
import fcntl
import glob
import math
import os
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from scenarios.units import MMHG_TO_PA, pa_to_mmhg  # noqa: F401  (re-exported for the nodes)

# --------------------------------------------------------------------------------------------
# Node and topic names (relative, so that a namespace ``-r __ns:=/bed2`` makes a bed).
# --------------------------------------------------------------------------------------------
PATIENT_NODE = "map_patient_node"
CONTROLLER_NODE = "lpv_controller_node"
RUNNER_NODE = "scenario_runner_node"

CLOCK_TOPIC = "/clock"
STEP_TOPIC = "scenario/step"
MAP_TOPIC = "map"
SCHEDULING_TOPIC = "scheduling"
TRUTH_TOPIC = "patient/truth"
INFUSION_TOPIC = "infusion_rate"
CONTROLLER_STATUS_TOPIC = "controller/status"
PATIENT_INFO_TOPIC = "patient/info"
CONTROLLER_INFO_TOPIC = "controller/info"
RUNNER_INFO_TOPIC = "runner/info"
CONTROLLER_MODE_TOPIC = "controller/mode"
OPERATOR_TOPIC = "controller/operator"
PUMP_STATUS_TOPIC = "pump/status"
ALARMS_TOPIC = "alarms"
COMMAND_TIMEOUT_TOPIC = "scenario/command_timeout"

# JointState ``name`` entries (unit-suffixed, so ``echo`` output is self-describing).
STEP_NAMES = ("reference_mmhg", "output_disturbance_mmhg", "step_index")
SCHEDULING_NAMES = ("K_mmhg_h_per_ml", "T_s", "tau_s")
TRUTH_NAMES = ("t_s", "map_true_mmhg", "output_disturbance_mmhg", "K_mmhg_h_per_ml", "T_s", "tau_s")
INFUSION_NAMES = ("infusion_rate_ml_per_h",)

# --------------------------------------------------------------------------------------------
# QoS: one profile per kind of topic (docs/ros.md explains each choice).
# --------------------------------------------------------------------------------------------
#: Per-step data (inputs, measurements, status): reliable, volatile (no replay to late joiners).
#: Lockstep keeps at most a few samples in flight, so depth 100 never overflows.
STEP_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
#: Commands to the pump: reliable and VOLATILE - a late joiner must never receive an old rate.
COMMAND_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
#: /clock: reliable writer so a reliable recorder can match; nodes' time sources read it best
#: effort, depth 1 (rclpy's TimeSource), which is compatible.
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
#: Latched readiness / configuration / final state: the last sample is kept for late joiners.
INFO_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Events (mode transitions with their reason, alarms): latched with history, so a late joiner
#: (an operator console, a restarted recorder) gets the last 200 events, not just the last one.
EVENT_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Recorder and lockstep subscriptions: KEEP_ALL so that nothing is dropped under a burst.
RECORDER_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_ALL, durability=DurabilityPolicy.VOLATILE)
#: Recorder subscription for the latched topics (receives the retained sample).
RECORDER_INFO_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               history=HistoryPolicy.KEEP_LAST,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)

LEVEL_OK = 0
LEVEL_WARN = 1
LEVEL_ERROR = 2

# --------------------------------------------------------------------------------------------
# Sim time and stamps.
# --------------------------------------------------------------------------------------------


MAX_STAMP_NS = 2**31 * 1_000_000_000


def period_ns(period_s: float) -> int:
    """The control period as integer nanoseconds (stamps are ``k * period_ns``)."""
    return int(round(period_s * 1e9))


def time_msg(ns: int) -> Time:
    """``builtin_interfaces/Time`` for ``ns`` nanoseconds of sim time.

    ``sec`` is an int32 on the wire: a stamp outside [0, 2**31 s) would wrap silently, so it is
    refused (ValueError).
    """
    if not 0 <= ns < MAX_STAMP_NS:
        raise ValueError(f"stamp {ns} ns outside [0, 2**31 s)")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def clock_msg(ns: int) -> Clock:
    return Clock(clock=time_msg(ns))


# --------------------------------------------------------------------------------------------
# Conversions (the edge where units change: mmHg <-> Pa).
# --------------------------------------------------------------------------------------------


def mmhg_to_pa_exact(map_mmhg: float) -> float:
    """Pressure [Pa] for ``map_mmhg`` [mmHg], chosen so that ``pa / MMHG_TO_PA`` gives it back.

    ``(x * c) / c == x`` fails for about 4 % of doubles. Among the doubles next to ``x * c`` we
    pick one that decodes to ``x`` exactly. One exists whenever the Pa spacing is finer than the
    mmHg spacing, i.e. when the mantissa of ``x`` (``x / 2**floor(log2 x)``) is below
    ``2**8 / c`` = 1.9202: every MAP in [64, 122.9) mmHg and most elsewhere, but *not* always
    in the bands [122.9, 128), [61.4, 64), [30.7, 32), ... mmHg, where about half of the values
    get the plain product (1 ulp off after decoding; tests/ros/test_conversions.py). Samples in
    [64, 122.9) mmHg - all the controller integrates in the shipped scenarios - are therefore
    bit-identical across processes; a spike artifact above that is off by at most 1 ulp.
    """
    pa = map_mmhg * MMHG_TO_PA
    if not math.isfinite(pa) or pa / MMHG_TO_PA == map_mmhg:
        return pa
    lo = hi = pa
    for _ in range(4):
        lo = math.nextafter(lo, -math.inf)
        hi = math.nextafter(hi, math.inf)
        for cand in (lo, hi):
            if cand / MMHG_TO_PA == map_mmhg:
                return cand
    return pa


def fluid_pressure(ns: int, map_mmhg: float, frame_id: str = "") -> FluidPressure:
    """Measured MAP as ``sensor_msgs/FluidPressure`` [Pa]; ``variance`` 0 = unknown (REP 145)."""
    msg = FluidPressure()
    msg.header.stamp = time_msg(ns)
    msg.header.frame_id = frame_id
    msg.fluid_pressure = mmhg_to_pa_exact(map_mmhg)
    msg.variance = 0.0
    return msg


#: ``header.frame_id`` of a MAP sample the simulated monitor re-sends (sensor_dropout): the old
#: sample keeps its acquisition stamp; the lockstep step it was delivered at follows the prefix.
RESENT_PREFIX = "resent_at_ns:"


def delivery_ns(msg: Any) -> int:
    """Lockstep key of a per-step message: its stamp, or the step a re-sent sample belongs to."""
    fid = str(msg.header.frame_id)
    if fid.startswith(RESENT_PREFIX):
        try:
            return int(fid[len(RESENT_PREFIX):])
        except ValueError:
            return -1
    return stamp_ns(msg.header.stamp)


def stamp_to_s(ns: int, period_s: float, period_ns_: int) -> float:
    """Seconds of a stamp, computed as ``k * h`` when it is a step time (as the cores do)."""
    if period_ns_ > 0 and ns % period_ns_ == 0:
        return (ns // period_ns_) * period_s
    return ns * 1e-9


def s_to_stamp(t_s: float, period_s: float, period_ns_: int) -> int:
    """Inverse of :func:`stamp_to_s` (integer ns; exact for step times ``k * h``)."""
    if not math.isfinite(t_s):
        return -1
    k = round(t_s / period_s)
    if k * period_s == t_s:
        return int(k) * period_ns_
    return int(round(t_s * 1e9))


def alarm_msg(ns: int, source: str, kind: str, priority: str, message: str,
              t_s: float) -> DiagnosticArray:
    """One alarm on ``alarms``: status name = kind, level from the priority (high = ERROR)."""
    level = {"high": LEVEL_ERROR, "medium": LEVEL_WARN}.get(priority, LEVEL_OK)
    return diagnostic(ns, kind, level, message, {"kind": kind, "priority": priority,
                                                 "t_s": t_s, "source": source})


def joint_state(ns: int, names: Sequence[str], values: Sequence[float]) -> JointState:
    """A ``sensor_msgs/JointState`` used as a named float64 vector (``name`` / ``position``)."""
    msg = JointState()
    msg.header.stamp = time_msg(ns)
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def named_values(msg: JointState) -> dict[str, float]:
    """``name -> position`` of a JointState used as a named vector."""
    return dict(zip(msg.name, msg.position, strict=False))


def _kv_text(value: object) -> str:
    if isinstance(value, float):
        return repr(value)  # repr round-trips a double exactly
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def diagnostic(ns: int, name: str, level: int, message: str,
               values: Mapping[str, object], hardware_id: str = "") -> DiagnosticArray:
    """A one-status ``diagnostic_msgs/DiagnosticArray`` (floats written with ``repr``: exact)."""
    arr = DiagnosticArray()
    arr.header.stamp = time_msg(ns)
    status = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=k, value=_kv_text(v)) for k, v in values.items()]
    arr.status = [status]
    return arr


def diagnostic_values(msg: DiagnosticArray) -> dict[str, str]:
    """``key -> value`` of the first status of a DiagnosticArray (empty if none)."""
    if not msg.status:
        return {}
    return {kv.key: kv.value for kv in msg.status[0].values}


def diagnostic_level(msg: DiagnosticArray) -> int:
    if not msg.status:
        return DiagnosticStatus.STALE[0] if isinstance(DiagnosticStatus.STALE, bytes) else 3
    lvl = msg.status[0].level
    return lvl[0] if isinstance(lvl, bytes | bytearray) else int(lvl)




def parse_bool(text: str) -> bool:
    return text.strip().lower() in ("true", "1", "yes")


# --------------------------------------------------------------------------------------------
# Processes and Fast DDS shared memory.
# --------------------------------------------------------------------------------------------


def clean_fastdds_shm(shm_dir: str = "/dev/shm") -> list[str]:
    """Remove Fast DDS shared-memory segments nobody uses any more (like ``fastdds shm clean``).

    A live participant holds an ``flock`` on each segment's ``*_el`` file; a segment whose lock
    can be taken belongs to a dead process, and it and its mutex are removed. Returns the
    removed file names.
    """
    removed: list[str] = []
    for el in glob.glob(os.path.join(shm_dir, "fastrtps_*_el")):
        try:
            fd = os.open(el, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue  # in use
        base = el[: -len("_el")]
        name = os.path.basename(base)
        for path in (base, el, os.path.join(shm_dir, f"sem.{name}_mutex")):
            try:
                os.unlink(path)
                removed.append(os.path.basename(path))
            except OSError:
                pass
        os.close(fd)
    # Segments whose lock file is already gone: remove them if no process maps them.
    orphans = [p for p in glob.glob(os.path.join(shm_dir, "fastrtps_*"))
               if not p.endswith("_el") and not os.path.exists(p + "_el")]
    if orphans:
        mapped = _mapped_shm_names()
        for base in orphans:
            name = os.path.basename(base)
            if name in mapped:
                continue
            for path in (base, os.path.join(shm_dir, f"sem.{name}_mutex")):
                try:
                    os.unlink(path)
                    removed.append(os.path.basename(path))
                except OSError:
                    pass
    return removed


def _mapped_shm_names() -> set[str]:
    """Names of /dev/shm files mapped by any process we can inspect."""
    names: set[str] = set()
    for maps in glob.glob("/proc/[0-9]*/maps"):
        try:
            with open(maps, encoding="utf-8", errors="replace") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        names.add(os.path.basename(line.split()[-1]))
        except OSError:
            continue
    return names


def resolve_path(text: str) -> Path:
    return Path(os.path.expanduser(text)).resolve()


# --------------------------------------------------------------------------------------------
# The spin loop shared by the three console scripts.
# --------------------------------------------------------------------------------------------


class LockstepNode(Protocol):
    """What :func:`run_node` needs from a node besides ``rclpy.node.Node``."""

    finished: str | None
    error: str | None
    exit_on_complete: bool

    def poll(self) -> None: ...

    def get_name(self) -> str: ...

    def destroy_node(self) -> None: ...


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def teardown(executor: Any, node: Any) -> None:
    """Shut down an executor, destroy a node and rclpy, ignoring a second Ctrl-C / SIGTERM
    (which must not raise inside rclpy's C++ destructors)."""
    import rclpy

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if executor is not None:
        with contextlib.suppress(Exception):
            executor.shutdown(timeout_sec=1.0)
    if node is not None:
        with contextlib.suppress(Exception):
            node.destroy_node()
    rclpy.try_shutdown()


def run_node(factory: Callable[[], Any], args: list[str] | None = None,
             on_interrupt: Callable[[Any], int] | None = None, name: str = "") -> int:
    """Init rclpy, build the node, ``spin_once`` until it is done; return the exit code.

    rclpy's own signal handlers are off: SIGINT / SIGTERM raise :class:`KeyboardInterrupt` in
    the loop so the node can still publish and flush (``on_interrupt``) before shutting down.
    Configuration errors print one line and return 2.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from lpv_controller_node.control import ControllerConfigError
    from lpv_controller_node.gain_grid import GainGridError
    from map_patient_node.patient import PatientConfigError
    from scenarios.ros_params import NodeConfigError
    from scenarios.schema import ScenarioError

    signal.signal(signal.SIGTERM, _raise_interrupt)
    code = init_rclpy(args, name or _exe_name())
    if code:
        return code
    node: Any = None
    executor: Any = None
    try:
        try:
            node = factory()
        except (NodeConfigError, ScenarioError, GainGridError, ControllerConfigError,
                PatientConfigError, OSError) as exc:
            print(f"{name or _exe_name()}: error: {exc}", file=sys.stderr, flush=True)
            return 2
        executor = make_executor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            node.poll()
            if node.error is not None:
                return 1
            if node.finished is not None and node.exit_on_complete:
                return 0
        return 0
    except KeyboardInterrupt:
        if node is not None and on_interrupt is not None:
            return on_interrupt(node)
        return 130
    except ExternalShutdownException:
        return 0
    finally:
        teardown(executor, node)


def init_rclpy(args: list[str] | None, name: str) -> int:
    """``rclpy.init`` without signal handlers; a bad ``--ros-args`` / ``--params-file`` prints
    one line naming the problem and returns 2 (0 when initialised)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=args if args is not None else sys.argv,
                   signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # RCLError: unparsable arguments or parameters file
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        text = text.split(", at /")[0]
        print(f"{name}: error: {text}", file=sys.stderr, flush=True)
        return 2
    return 0


def make_executor() -> Any:
    """The executor of the spin loops, always driven by ``spin_once`` (signals stay handled).

    rclpy's ``EventsExecutor`` by default: on 2 cores it runs the one-hour lockstep 2.4x faster
    than ``SingleThreadedExecutor`` (5.5 s vs 13 s), whose per-callback wait-set rebuild in
    Python dominates. ``MAP_TESTBED_EXECUTOR=single`` selects the classic one.
    """
    if os.environ.get("MAP_TESTBED_EXECUTOR", "events") != "single":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def _exe_name() -> str:
    return os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "node"


def writer_matched(node: Any, publisher: Any, topic: str, required: Sequence[str]) -> bool:
    """True once ``publisher`` is matched with every reader of ``topic`` the graph shows, and
    the graph shows a reader from each node in ``required``.

    Counting matches alone is fooled by an extra reader (``map-testbed echo``) that matched
    before a required peer; the graph alone is fooled by discovery running ahead of matching.
    """
    infos = node.get_subscriptions_info_by_topic(node.resolve_topic_name(topic))
    names = {i.node_name for i in infos}
    if not set(required) <= names:
        return False
    return bool(publisher.get_subscription_count() >= len(infos))
