"""The wire: QoS profiles, stamps, and one encode/decode pair per topic (imports rclpy messages).

=========================  ==============================  ==========================  ==========
topic (relative)           type                            publisher                   QoS
=========================  ==============================  ==========================  ==========
``/clock``                 rosgraph_msgs/Clock             scenario_runner_node        CLOCK
``scenario/step``          sensor_msgs/JointState          scenario_runner_node        STEP
``map``                    sensor_msgs/FluidPressure [Pa]  map_patient_node            STEP
``scheduling``             sensor_msgs/JointState          map_patient_node            STEP
``scheduling/estimate``    sensor_msgs/JointState          scheduling_estimator_node   STEP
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

Stamps are integer nanoseconds (:mod:`map_interfaces.stamps`). Content types and key constants are in
:mod:`map_interfaces.messages`; ``tests/map_interfaces/test_wire.py`` round-trips every pair. The
DiagnosticArray payloads travel through one codec driven by their dataclass
(:func:`payload_values`, :func:`decode_payload`: keys = field names, in field order).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, TypeVar

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from map_interfaces import names
from map_interfaces.errors import MalformedMessageError
from map_interfaces.messages import (
    COMMAND_TIMEOUT_NAMES,
    ESTIMATE_FLAGS,
    ESTIMATE_NAMES,
    FINAL_STATES,
    INFUSION_NAMES,
    OPERATOR_KEYS,
    RESENT_PREFIX,
    SCHEDULING_NAMES,
    STEP_NAMES,
    TRUTH_NAMES,
    AlarmEvent,
    ControllerInfo,
    ControllerStatus,
    EstimatorInfo,
    InfusionCommand,
    MapSample,
    ModeEvent,
    OperatorRequest,
    PatientInfo,
    PumpStatus,
    RunnerInfo,
    StepCommand,
    Truth,
)
from map_interfaces.stamps import MAX_STAMP_NS
from map_interfaces.units import MMHG_TO_PA, pa_to_mmhg
from map_interfaces.values import (
    AlarmPriority,
    ControllerMode,
    SchedulingEstimate,
    SchedulingParameters,
)

P = TypeVar("P")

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

#: Type and publisher QoS of every topic (the recorder's channel metadata, the topic table).
TOPICS: dict[str, tuple[Any, QoSProfile]] = {
    names.CLOCK_TOPIC: (Clock, CLOCK_QOS),
    names.STEP_TOPIC: (JointState, STEP_QOS),
    names.MAP_TOPIC: (FluidPressure, STEP_QOS),
    names.SCHEDULING_TOPIC: (JointState, STEP_QOS),
    names.ESTIMATE_TOPIC: (JointState, STEP_QOS),
    names.TRUTH_TOPIC: (JointState, STEP_QOS),
    names.INFUSION_TOPIC: (JointState, COMMAND_QOS),
    names.CONTROLLER_STATUS_TOPIC: (DiagnosticArray, STEP_QOS),
    names.CONTROLLER_MODE_TOPIC: (DiagnosticArray, EVENT_QOS),
    names.OPERATOR_TOPIC: (KeyValue, COMMAND_QOS),
    names.PUMP_STATUS_TOPIC: (DiagnosticArray, STEP_QOS),
    names.ALARMS_TOPIC: (DiagnosticArray, EVENT_QOS),
    names.COMMAND_TIMEOUT_TOPIC: (JointState, STEP_QOS),
    names.PATIENT_INFO_TOPIC: (DiagnosticArray, INFO_QOS),
    names.CONTROLLER_INFO_TOPIC: (DiagnosticArray, INFO_QOS),
    names.RUNNER_INFO_TOPIC: (DiagnosticArray, INFO_QOS),
    names.ESTIMATOR_INFO_TOPIC: (DiagnosticArray, INFO_QOS),
}

LEVEL_OK = 0
LEVEL_WARN = 1
LEVEL_ERROR = 2
LEVEL_STALE = 3

# --------------------------------------------------------------------------------------------
# Sim time and stamps.
# --------------------------------------------------------------------------------------------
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


def header_ns(msg: Any) -> int:
    """Integer nanoseconds of a message's ``header.stamp``."""
    return stamp_ns(msg.header.stamp)


def encode_clock(ns: int) -> Clock:
    return Clock(clock=time_msg(ns))


def decode_clock(msg: Clock) -> int:
    return stamp_ns(msg.clock)


# --------------------------------------------------------------------------------------------
# Generic layouts: JointState as a named float vector, DiagnosticArray as one key/value status.
# --------------------------------------------------------------------------------------------
def joint_state(ns: int, labels: Sequence[str], values: Sequence[float]) -> JointState:
    """A ``sensor_msgs/JointState`` used as a named float64 vector (``name`` / ``position``)."""
    msg = JointState()
    msg.header.stamp = time_msg(ns)
    msg.name = list(labels)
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
    """Level of the first status (STALE when there is none)."""
    if not msg.status:
        return LEVEL_STALE
    lvl = msg.status[0].level
    return lvl[0] if isinstance(lvl, bytes | bytearray) else int(lvl)


def parse_bool(text: str) -> bool:
    return text.strip().lower() in ("true", "1", "yes")


# --------------------------------------------------------------------------------------------
# DiagnosticArray payloads: one dataclass of map_interfaces.messages each, one key per field.
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Field:
    """How one payload field travels: its key, how its text is read, its value when absent."""

    key: str
    parse: Callable[[str], Any]
    expected: str  # what the text must be, for the error message
    absent: Any  # value when the key is missing; _REQUIRED: a missing key is an error
    optional: bool


_REQUIRED = object()
_ABSENT_BY_TYPE: dict[type, Any] = {float: math.nan, int: 0, bool: False, str: ""}
_PARSE_BY_TYPE: dict[type, tuple[Callable[[str], Any], str]] = {
    float: (float, "a number"), int: (int, "an integer"), bool: (parse_bool, "a flag"),
    str: (str, "text")}
_LAYOUTS: dict[type, tuple[_Field, ...]] = {}


def _payload_fields(cls: type) -> tuple[_Field, ...]:
    """The wire layout of ``cls``, read once per class (:func:`_layout`)."""
    layout = _LAYOUTS.get(cls)
    if layout is None:
        layout = _LAYOUTS[cls] = _layout(cls)
    return layout


def _layout(cls: type) -> tuple[_Field, ...]:
    """The wire layout of the payload dataclass ``cls``, from its fields and annotations.

    Types: ``float`` (``repr`` on the wire, absent = NaN), ``int`` (absent = 0), ``bool``
    (``true`` / ``false``; any other text reads False), ``str`` (absent = ''), an ``Enum`` (its
    value; absent = an error) and ``X | None`` (None = the key is left out). A field's own
    default, when it has one, is its value when absent.
    """
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp, optional = hints[f.name], False
        if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
            rest = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(rest) != 1 or len(typing.get_args(tp)) != 2:
                raise TypeError(f"{cls.__name__}.{f.name}: only 'X | None' unions travel")
            tp, optional = rest[0], True
        if isinstance(tp, type) and issubclass(tp, Enum):
            members = {_kv_text(m.value): m for m in tp}
            parse: Callable[[str], Any] = functools.partial(_enum_member, members)
            expected, absent = f"one of {', '.join(members)}", _REQUIRED
        elif tp in _PARSE_BY_TYPE:
            (parse, expected), absent = _PARSE_BY_TYPE[tp], _ABSENT_BY_TYPE[tp]
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: type {tp!r} does not travel")
        if f.default is not dataclasses.MISSING:
            absent = f.default
        out.append(_Field(f.name, parse, expected, None if optional else absent, optional))
    return tuple(out)


def _enum_member(members: Mapping[str, Enum], text: str) -> Enum:
    try:
        return members[text]
    except KeyError:
        raise ValueError(text) from None


def payload_values(payload: Any, omit: Collection[str] = ()) -> dict[str, object]:
    """``key -> value`` of a payload dataclass in field order (enums by value, None left out),
    for :func:`diagnostic`; fields in ``omit`` travel elsewhere (a status message)."""
    values: dict[str, object] = {}
    for f in _payload_fields(type(payload)):
        value = getattr(payload, f.key)
        if f.key in omit or (f.optional and value is None):
            continue
        values[f.key] = value.value if isinstance(value, Enum) else value
    return values


def decode_payload(cls: type[P], values: Mapping[str, str],
                   missing: Mapping[str, Any] | None = None) -> P:
    """The payload dataclass ``cls`` from the key/value texts of a status.

    A missing key takes the field's absent value (``missing`` overrides it per key); extra keys
    are ignored. A text that does not read as the field's type, an unknown enum member or a
    missing enum raise :class:`~map_interfaces.errors.MalformedMessageError` naming the field.
    """
    kwargs: dict[str, Any] = {}
    for f in _payload_fields(cls):
        text = values.get(f.key)
        if text is None:
            absent = missing[f.key] if missing and f.key in missing else f.absent
            if absent is _REQUIRED:
                raise MalformedMessageError(f"{cls.__name__}.{f.key}: missing, must be "
                                            f"{f.expected}")
            kwargs[f.key] = absent
            continue
        try:
            kwargs[f.key] = f.parse(text)
        except ValueError:
            raise MalformedMessageError(f"{cls.__name__}.{f.key}: must be {f.expected}, got "
                                        f"{shown(text)}") from None
    return cls(**kwargs)


# --------------------------------------------------------------------------------------------
# MAP: mmHg at the edge, Pa on the wire.
# --------------------------------------------------------------------------------------------
def mmhg_to_pa_exact(map_mmhg: float) -> float:
    """Pressure [Pa] for ``map_mmhg`` [mmHg], chosen so that ``pa / MMHG_TO_PA`` gives it back.

    ``(x * c) / c == x`` fails for about 4 % of doubles. Among the doubles next to ``x * c`` we
    pick one that decodes to ``x`` exactly. One exists whenever the Pa spacing is finer than the
    mmHg spacing, i.e. when the mantissa of ``x`` (``x / 2**floor(log2 x)``) is below
    ``2**8 / c`` = 1.9202: every MAP in [64, 122.9) mmHg and most elsewhere, but *not* always
    in the bands [122.9, 128), [61.4, 64), [30.7, 32), ... mmHg, where about half of the values
    get the plain product (1 ulp off after decoding; tests/map_interfaces/test_wire.py). Samples
    in [64, 122.9) mmHg - all the controller integrates in the shipped scenarios - are therefore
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


def encode_map(sample: MapSample) -> FluidPressure:
    """Measured MAP as ``sensor_msgs/FluidPressure`` [Pa]; ``variance`` 0 = unknown (REP 145).

    A re-sent sample (delivered at a later step than it was acquired) says so in
    ``header.frame_id`` (``RESENT_PREFIX`` + the delivery step's stamp).
    """
    msg = FluidPressure()
    msg.header.stamp = time_msg(sample.stamp_ns)
    msg.header.frame_id = ("" if sample.delivery_ns == sample.stamp_ns
                           else f"{RESENT_PREFIX}{sample.delivery_ns}")
    msg.fluid_pressure = mmhg_to_pa_exact(sample.map_mmhg)
    msg.variance = 0.0
    return msg


def delivery_ns(msg: Any) -> int:
    """Lockstep key of a per-step message: its stamp, or the step a re-sent sample belongs to
    (a ``resent_at_ns:`` suffix that is not a stamp raises MalformedMessageError)."""
    fid = str(msg.header.frame_id)
    if fid.startswith(RESENT_PREFIX):
        text = fid[len(RESENT_PREFIX):]
        if not text.isdigit() or int(text) >= MAX_STAMP_NS:
            raise MalformedMessageError(f"header.frame_id: must be {RESENT_PREFIX}<stamp ns>, "
                                        f"got {shown(fid)}")
        return int(text)
    return header_ns(msg)


def decode_map(msg: FluidPressure) -> MapSample:
    return MapSample(header_ns(msg), delivery_ns(msg), pa_to_mmhg(msg.fluid_pressure))


# --------------------------------------------------------------------------------------------
# JointState topics.
# --------------------------------------------------------------------------------------------
def encode_step(ns: int, step: StepCommand) -> JointState:
    return joint_state(ns, STEP_NAMES, (step.reference_mmhg, step.output_disturbance_mmhg,
                                        float(step.step_index)))


def decode_step(msg: JointState) -> StepCommand:
    """A missing value decodes to NaN (:func:`receive` refuses such a message); the step index
    must be a whole number >= 0 (else MalformedMessageError)."""
    v = named_values(msg)
    return StepCommand(v.get(STEP_NAMES[0], math.nan), v.get(STEP_NAMES[1], math.nan),
                       step_index(v.get(STEP_NAMES[2], 0.0), "step_index"))


def step_index(value: float, field: str) -> int:
    """``value`` as a step index (a whole number >= 0 below 2**31 s of steps), else
    MalformedMessageError naming ``field``."""
    if not (math.isfinite(value) and value >= 0 and value == int(value)
            and value * 1e9 < MAX_STAMP_NS):
        raise MalformedMessageError(f"{field}: must be a whole number >= 0, got {value!r}")
    return int(value)


def encode_scheduling(ns: int, rho: SchedulingParameters) -> JointState:
    return joint_state(ns, SCHEDULING_NAMES, (rho.K_mmhg_h_per_ml, rho.T_s, rho.tau_s))


def decode_scheduling(msg: JointState) -> SchedulingParameters:
    v = named_values(msg)
    return SchedulingParameters(*(v.get(n, math.nan) for n in SCHEDULING_NAMES))


def encode_estimate(ns: int, e: SchedulingEstimate) -> JointState:
    """The estimate with its sd; ``header.frame_id`` carries the rejection reason ('' = used)."""
    msg = joint_state(ns, ESTIMATE_NAMES, [float(getattr(e, n)) for n in ESTIMATE_NAMES])
    msg.header.frame_id = e.rejection
    return msg


def decode_estimate(msg: JointState) -> SchedulingEstimate:
    """A missing name decodes to NaN (a flag to False): the controller's conservative path."""
    v = named_values(msg)
    values: list[Any] = [str(msg.header.frame_id) if f == "rejection" else (
        v.get(f, 0.0) != 0.0 if f in ESTIMATE_FLAGS else v.get(f, math.nan))
        for f in SchedulingEstimate._fields]
    return SchedulingEstimate(*values)


def encode_truth(ns: int, truth: Truth) -> JointState:
    return joint_state(ns, TRUTH_NAMES, (truth.t_s, truth.map_true_mmhg,
                                         truth.output_disturbance_mmhg, truth.K_mmhg_h_per_ml,
                                         truth.T_s, truth.tau_s))


def decode_truth(msg: JointState) -> Truth:
    v = named_values(msg)
    return Truth(*(v.get(n, math.nan) for n in TRUTH_NAMES))


def encode_infusion(ns: int, command: InfusionCommand) -> JointState:
    """The pump command; ``header.frame_id`` carries the commander token."""
    msg = joint_state(ns, INFUSION_NAMES, (command.rate_ml_per_h,))
    msg.header.frame_id = command.token
    return msg


def decode_infusion(msg: JointState) -> InfusionCommand:
    return InfusionCommand(named_values(msg).get(INFUSION_NAMES[0], math.nan),
                           str(msg.header.frame_id))


def encode_command_timeout(ns: int, step_index: int) -> JointState:
    return joint_state(ns, COMMAND_TIMEOUT_NAMES, (float(step_index),))


def decode_command_timeout(msg: JointState) -> int:
    return step_index(named_values(msg).get(COMMAND_TIMEOUT_NAMES[0], 0.0), "step_index")


# --------------------------------------------------------------------------------------------
# DiagnosticArray topics.
# --------------------------------------------------------------------------------------------
MODE_LEVEL = {ControllerMode.AUTO.value: LEVEL_OK, ControllerMode.MANUAL.value: LEVEL_OK,
              ControllerMode.FALLBACK.value: LEVEL_WARN, ControllerMode.STOPPED.value: LEVEL_ERROR}
PRIORITY_LEVEL = {AlarmPriority.HIGH.value: LEVEL_ERROR, AlarmPriority.MEDIUM.value: LEVEL_WARN}
PUMP_STATUS_NAME = "pump"


def encode_controller_status(ns: int, s: ControllerStatus) -> DiagnosticArray:
    return diagnostic(ns, names.CONTROLLER_NODE, MODE_LEVEL.get(s.mode, LEVEL_WARN), s.mode,
                      payload_values(s))


def decode_controller_status(msg: DiagnosticArray) -> ControllerStatus:
    return decode_payload(ControllerStatus, diagnostic_values(msg))


def encode_mode(ns: int, e: ModeEvent) -> DiagnosticArray:
    return diagnostic(ns, names.CONTROLLER_NODE, MODE_LEVEL.get(e.mode, LEVEL_WARN), e.mode,
                      payload_values(e))


def decode_mode(msg: DiagnosticArray) -> ModeEvent:
    return decode_payload(ModeEvent, diagnostic_values(msg))


def encode_operator(r: OperatorRequest) -> KeyValue:
    return KeyValue(key=r.key, value=r.value)


def decode_operator(msg: KeyValue) -> OperatorRequest:
    """Keys are case-insensitive and stripped (a console may type ``Manual``)."""
    return OperatorRequest(msg.key.strip().lower(), msg.value.strip())


def encode_pump_status(ns: int, p: PumpStatus) -> DiagnosticArray:
    return diagnostic(ns, PUMP_STATUS_NAME, LEVEL_OK if not p.alarms else LEVEL_WARN, p.state,
                      payload_values(p))


def decode_pump_status(msg: DiagnosticArray) -> PumpStatus:
    return decode_payload(PumpStatus, diagnostic_values(msg))


def encode_alarm(ns: int, a: AlarmEvent) -> DiagnosticArray:
    """One alarm on ``alarms``: status name = kind, level from the priority (high = ERROR); the
    text travels as the status message."""
    return diagnostic(ns, a.kind, PRIORITY_LEVEL.get(a.priority, LEVEL_OK), a.message,
                      payload_values(a, omit=("message",)))


def decode_alarm(msg: DiagnosticArray) -> AlarmEvent:
    message = msg.status[0].message if msg.status else ""
    return decode_payload(AlarmEvent, {**diagnostic_values(msg), "message": message})


def encode_patient_info(level: int, i: PatientInfo) -> DiagnosticArray:
    return diagnostic(0, names.PATIENT_NODE, level, i.state, payload_values(i))


def decode_patient_info(msg: DiagnosticArray) -> PatientInfo:
    return decode_payload(PatientInfo, diagnostic_values(msg), missing={"seed": -1})


def encode_controller_info(level: int, i: ControllerInfo) -> DiagnosticArray:
    return diagnostic(0, names.CONTROLLER_NODE, level, i.state, payload_values(i))


def decode_controller_info(msg: DiagnosticArray) -> ControllerInfo:
    return decode_payload(ControllerInfo, diagnostic_values(msg))


def encode_estimator_info(level: int, i: EstimatorInfo) -> DiagnosticArray:
    return diagnostic(0, names.ESTIMATOR_NODE, level, i.state, payload_values(i))


def decode_estimator_info(msg: DiagnosticArray) -> EstimatorInfo:
    return decode_payload(EstimatorInfo, diagnostic_values(msg))


def encode_runner_info(ns: int, level: int, i: RunnerInfo) -> DiagnosticArray:
    """While waiting (``n_steps_done`` < 0) only ``state`` and ``scenario_name`` travel."""
    omit = ("reason", "n_steps_done") if i.n_steps_done < 0 else ()
    return diagnostic(ns, names.RUNNER_NODE, level, i.state, payload_values(i, omit=omit))


def run_finished(msg: DiagnosticArray) -> str | None:
    """The runner's final state (complete, incomplete, failed) if ``runner/info`` says it ended."""
    return final_state_of(decode_runner_info(msg))


def final_state_of(info: RunnerInfo) -> str | None:
    """``info.state`` if it is a final state (complete, incomplete, failed), else None."""
    return info.state if info.state in FINAL_STATES else None


def decode_runner_info(msg: DiagnosticArray) -> RunnerInfo:
    return decode_payload(RunnerInfo, diagnostic_values(msg))


#: The decoder of every topic (what a generic reader, the runner, a recorder uses).
DECODERS: dict[str, Callable[[Any], Any]] = {
    names.CLOCK_TOPIC: decode_clock,
    names.STEP_TOPIC: decode_step,
    names.MAP_TOPIC: decode_map,
    names.SCHEDULING_TOPIC: decode_scheduling,
    names.ESTIMATE_TOPIC: decode_estimate,
    names.TRUTH_TOPIC: decode_truth,
    names.INFUSION_TOPIC: decode_infusion,
    names.CONTROLLER_STATUS_TOPIC: decode_controller_status,
    names.CONTROLLER_MODE_TOPIC: decode_mode,
    names.OPERATOR_TOPIC: decode_operator,
    names.PUMP_STATUS_TOPIC: decode_pump_status,
    names.ALARMS_TOPIC: decode_alarm,
    names.COMMAND_TIMEOUT_TOPIC: decode_command_timeout,
    names.PATIENT_INFO_TOPIC: decode_patient_info,
    names.CONTROLLER_INFO_TOPIC: decode_controller_info,
    names.RUNNER_INFO_TOPIC: decode_runner_info,
    names.ESTIMATOR_INFO_TOPIC: decode_estimator_info,
}


# --------------------------------------------------------------------------------------------
# The door: what a bed node accepts from the wire (docs/safety.md, "Malformed messages").
# --------------------------------------------------------------------------------------------
#: Bounds far above what a bed sends (18 names, 1 status, 10 values): more is junk.
MAX_VECTOR = 64
MAX_STATUSES = 8
MAX_VALUES = 64
#: The names a JointState topic must carry.
REQUIRED_NAMES: dict[str, Sequence[str]] = {
    names.STEP_TOPIC: STEP_NAMES, names.SCHEDULING_TOPIC: SCHEDULING_NAMES,
    names.ESTIMATE_TOPIC: ESTIMATE_NAMES, names.TRUTH_TOPIC: TRUTH_NAMES,
    names.INFUSION_TOPIC: INFUSION_NAMES, names.COMMAND_TIMEOUT_TOPIC: COMMAND_TIMEOUT_NAMES}
_MODES = frozenset(m.value for m in ControllerMode)
_STATEFUL = (names.PATIENT_INFO_TOPIC, names.CONTROLLER_INFO_TOPIC, names.ESTIMATOR_INFO_TOPIC,
             names.RUNNER_INFO_TOPIC)


def shown(text: str, limit: int = 60) -> str:
    """``repr`` of ``text`` cut to ``limit`` characters (error messages stay one short line)."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + f"... ({len(text)} chars)"


def receive(topic: str, msg: Any, *, max_rate_ml_per_h: float = math.inf) -> Any:
    """``msg`` of ``topic`` decoded as a bed node takes it in: the door of every subscription.

    A message no node of a bed sends raises :class:`~map_interfaces.errors.MalformedMessageError`
    (one line naming the field): a stamp that is not a time (``sec`` < 0, ``nanosec`` >= 1e9), a
    JointState whose ``name`` and ``position`` differ in length, hold more than
    :data:`MAX_VECTOR` or miss a name of the topic, a DiagnosticArray with no status or more
    than :data:`MAX_STATUSES` / :data:`MAX_VALUES`, a text that does not read as its field, a
    step index that is not a whole number, an unknown controller mode, an info without a state,
    a pump report whose rates are not in [0, ``max_rate_ml_per_h``], an operator request that is
    not ``manual`` with a finite rate, ``auto`` or ``stop``. NaN and infinite *values* pass where
    a bed can send them (a NaN MAP sample is the monitor's; the supervisor judges it).
    """
    stamp = msg.header.stamp if hasattr(msg, "header") else getattr(msg, "clock", None)
    if stamp is not None and not (stamp.sec >= 0 and stamp.nanosec < 1_000_000_000):
        raise MalformedMessageError(f"header.stamp: must be a time >= 0, got sec={stamp.sec} "
                                    f"nanosec={stamp.nanosec}")
    if isinstance(msg, JointState):
        _check_vector(msg, REQUIRED_NAMES.get(topic, ()))
    elif isinstance(msg, DiagnosticArray):
        _check_statuses(msg)
    value = DECODERS[topic](msg)
    if hasattr(msg, "header"):
        delivery_ns(msg)  # a re-sent sample's step must read
    if topic == names.CONTROLLER_STATUS_TOPIC and value.mode not in _MODES:
        raise MalformedMessageError(f"ControllerStatus.mode: must be one of "
                                    f"{', '.join(sorted(_MODES))}, got {shown(value.mode)}")
    if topic == names.OPERATOR_TOPIC:
        _check_operator(value)
    if topic in _STATEFUL and not value.state:
        raise MalformedMessageError(f"{type(value).__name__}.state: missing")
    if topic == names.PUMP_STATUS_TOPIC:
        for key in ("rate_ml_per_h", "delivered_ml_per_h"):
            rate = getattr(value, key)
            if not 0.0 <= rate <= max_rate_ml_per_h:
                raise MalformedMessageError(f"PumpStatus.{key}: must be in [0, "
                                            f"{max_rate_ml_per_h:g}] ml/h, got {rate!r}")
    return value


def _check_operator(request: OperatorRequest) -> None:
    if request.key not in OPERATOR_KEYS:
        raise MalformedMessageError(f"KeyValue.key: must be one of {', '.join(OPERATOR_KEYS)}, "
                                    f"got {shown(request.key)}")
    if request.key == "manual":
        try:
            rate = float(request.value)
        except ValueError:
            rate = math.nan
        if not math.isfinite(rate):
            raise MalformedMessageError(f"KeyValue.value: a manual rate must be a finite number "
                                        f"[ml/h], got {shown(request.value)}")


def _check_vector(msg: JointState, required: Sequence[str]) -> None:
    if len(msg.name) != len(msg.position):
        raise MalformedMessageError(f"JointState: {len(msg.name)} names but "
                                    f"{len(msg.position)} positions")
    if len(msg.name) > MAX_VECTOR:
        raise MalformedMessageError(f"JointState: {len(msg.name)} names, at most {MAX_VECTOR}")
    missing = [k for k in required if k not in msg.name]
    if missing:
        raise MalformedMessageError(f"JointState.name: missing {', '.join(missing)}")


def _check_statuses(msg: DiagnosticArray) -> None:
    if not 1 <= len(msg.status) <= MAX_STATUSES:
        raise MalformedMessageError(f"DiagnosticArray.status: must hold 1 to {MAX_STATUSES} "
                                    f"statuses, got {len(msg.status)}")
    if len(msg.status[0].values) > MAX_VALUES:
        raise MalformedMessageError(f"DiagnosticArray.status[0].values: {len(msg.status[0].values)}"
                                    f" values, at most {MAX_VALUES}")


def counts_text(counts: Mapping[str, int]) -> str | None:
    """``topic=count`` joined by ``|`` (None when empty): the ``malformed`` field of a status."""
    return "|".join(f"{t}={c}" for t, c in sorted(counts.items())) or None


def counts_of(text: str | None) -> dict[str, int]:
    """Inverse of :func:`counts_text` (an entry that does not read is left out)."""
    out: dict[str, int] = {}
    for part in (text or "").split("|"):
        topic, _, count = part.rpartition("=")
        if topic and count.isdigit():
            out[topic] = int(count)
    return out
