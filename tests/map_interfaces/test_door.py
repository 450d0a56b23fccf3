"""The door every subscription goes through (map_interfaces.wire.receive, issue 19): everything
a bed sends passes and decodes as before; what no bed sends raises one typed, one-line error
naming the field; random junk never raises anything else. No processes."""

from __future__ import annotations

import math
from typing import Any

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from map_interfaces import messages as m
from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.errors import MalformedMessageError
from map_interfaces.values import SchedulingEstimate, SchedulingParameters

NS = 7 * 10**9
MAX_RATE = 120.0


def _cdr(msg: Any) -> Any:
    return deserialize_message(serialize_message(msg), type(msg))


def shipped() -> dict[str, Any]:
    """One message per topic as the bed's encoders write it (NaN where a bed sends NaN)."""
    estimate = SchedulingEstimate(7.0, 0.5, 150.0, 20.0, 0.1, 5.0, 2.0, 0.0, 0.0, 0.1, False,
                                  False, True, False, "non_finite", 0.2, 0.0, True)
    return {
        n.CLOCK_TOPIC: w.encode_clock(NS),
        n.STEP_TOPIC: w.encode_step(NS, m.StepCommand(80.0, -3.0, 7)),
        n.MAP_TOPIC: w.encode_map(m.MapSample(NS - 10**9, NS, math.nan)),  # re-sent, NaN (fault)
        n.SCHEDULING_TOPIC: w.encode_scheduling(NS, SchedulingParameters(0.5, 150.0, 20.0)),
        n.ESTIMATE_TOPIC: w.encode_estimate(NS, estimate),
        n.TRUTH_TOPIC: w.encode_truth(NS, m.Truth(7.0, 80.0, -3.0, 0.5, 150.0, 20.0)),
        n.INFUSION_TOPIC: w.encode_infusion(NS, m.InfusionCommand(math.nan, "tok")),
        n.CONTROLLER_STATUS_TOPIC: w.encode_controller_status(NS, m.ControllerStatus(
            "fallback", 20.0, math.nan, math.nan, False, True, False, "spike", "pi", "/clock=2")),
        n.CONTROLLER_MODE_TOPIC: w.encode_mode(NS, m.ModeEvent("auto", "r", 7.0, "stopped", "pi")),
        n.OPERATOR_TOPIC: w.encode_operator(m.OperatorRequest("manual", "12.5")),
        n.PUMP_STATUS_TOPIC: w.encode_pump_status(NS, m.PumpStatus(
            "watchdog", math.nan, 20.0, 4.0, "pump_watchdog", "pump_occlusion", 1, 2)),
        n.ALARMS_TOPIC: w.encode_alarm(NS, m.AlarmEvent("spike", "low", 7.0, "pump", "text")),
        n.COMMAND_TIMEOUT_TOPIC: w.encode_command_timeout(NS, 7),
        n.PATIENT_INFO_TOPIC: w.encode_patient_info(1, m.PatientInfo(
            "ready", "s", 3, 1.0, 0, "tok", "{}")),
        n.CONTROLLER_INFO_TOPIC: w.encode_controller_info(1, m.ControllerInfo(
            "waiting for peers", "pi", "s", 1.0, 0, "", "{}")),
        n.RUNNER_INFO_TOPIC: w.encode_runner_info(NS, 2, m.RunnerInfo("failed", "s", "why", 7)),
        n.ESTIMATOR_INFO_TOPIC: w.encode_estimator_info(1, m.EstimatorInfo("ready", "s", 1.0, 0,
                                                                            "{}")),
    }


def _same(a: Any, b: Any) -> bool:
    return repr(a) == repr(b)  # NaN equal to NaN, field by field


def test_every_message_a_bed_sends_passes_the_door() -> None:
    messages = shipped()
    assert set(messages) == set(w.TOPICS)
    for topic, msg in messages.items():
        msg = _cdr(msg)
        assert _same(w.receive(topic, msg, max_rate_ml_per_h=MAX_RATE), w.DECODERS[topic](msg)), \
            topic


def _stamped(msg: Any, sec: int, nanosec: int) -> Any:
    t = Time()
    t.sec, t.nanosec = sec, nanosec
    msg.header.stamp = t
    return msg


def _vector(topic: str, names: list[str], values: list[float]) -> JointState:
    msg = w.joint_state(NS, names, [0.0] * len(names))
    msg.position = values
    return msg


def _status(values: dict[str, str], statuses: int = 1) -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.status = [DiagnosticStatus(name="x", values=[KeyValue(key=k, value=v)
                                                     for k, v in values.items()])] * statuses
    return arr


def _pump(**changes: str) -> DiagnosticArray:
    values = w.diagnostic_values(shipped()[n.PUMP_STATUS_TOPIC])
    return _status({**values, **changes})


@pytest.mark.parametrize(("topic", "build", "match"), [
    (n.STEP_TOPIC, lambda: _stamped(shipped()[n.STEP_TOPIC], -1, 0),
     r"^header\.stamp: must be a time >= 0, got sec=-1 nanosec=0$"),
    (n.MAP_TOPIC, lambda: _stamped(shipped()[n.MAP_TOPIC], 1, 10**9), r"nanosec=1000000000$"),
    (n.CLOCK_TOPIC, lambda: Clock(clock=Time(sec=-5)), r"^header\.stamp: .* sec=-5"),
    (n.SCHEDULING_TOPIC, lambda: _vector(n.SCHEDULING_TOPIC, list(m.SCHEDULING_NAMES), [1.0]),
     r"^JointState: 3 names but 1 positions$"),
    (n.TRUTH_TOPIC, lambda: _vector(n.TRUTH_TOPIC, ["t_s"], [1.0]),
     r"^JointState\.name: missing map_true_mmhg, output_disturbance_mmhg, K_mmhg_h_per_ml"),
    (n.INFUSION_TOPIC, lambda: _vector(n.INFUSION_TOPIC, [f"n{i}" for i in range(65)],
                                       [0.0] * 65), r"^JointState: 65 names, at most 64$"),
    (n.STEP_TOPIC, lambda: _vector(n.STEP_TOPIC, list(m.STEP_NAMES), [80.0, 0.0, math.nan]),
     r"^step_index: must be a whole number >= 0, got nan$"),
    (n.COMMAND_TIMEOUT_TOPIC, lambda: _vector(n.COMMAND_TIMEOUT_TOPIC, ["step_index"], [1.5]),
     r"^step_index: must be a whole number >= 0, got 1\.5$"),
    (n.MAP_TOPIC, lambda: _frame(shipped()[n.MAP_TOPIC], "resent_at_ns:zz"),
     r"^header\.frame_id: must be resent_at_ns:<stamp ns>, got 'resent_at_ns:zz'$"),
    (n.PUMP_STATUS_TOPIC, lambda: DiagnosticArray(),
     r"^DiagnosticArray\.status: must hold 1 to 8 statuses, got 0$"),
    (n.ALARMS_TOPIC, lambda: _status({}, statuses=9), r"got 9$"),
    (n.CONTROLLER_MODE_TOPIC, lambda: _status({str(i): "1" for i in range(65)}),
     r"^DiagnosticArray\.status\[0\]\.values: 65 values, at most 64$"),
    (n.PUMP_STATUS_TOPIC, lambda: _pump(delivered_ml_per_h="1e308"),
     r"^PumpStatus\.delivered_ml_per_h: must be in \[0, 120\] ml/h, got 1e\+308$"),
    (n.PUMP_STATUS_TOPIC, lambda: _pump(rate_ml_per_h="nan"), r"^PumpStatus\.rate_ml_per_h: "),
    (n.PUMP_STATUS_TOPIC, lambda: _pump(stale_commands="x" * 5000),
     r"^PumpStatus\.stale_commands: must be an integer, got 'x{60}'\.\.\. \(5000 chars\)$"),
    (n.CONTROLLER_STATUS_TOPIC, lambda: _status({"mode": "dancing"}),
     r"^ControllerStatus\.mode: must be one of auto, fallback, manual, stopped, got 'dancing'$"),
    (n.PATIENT_INFO_TOPIC, lambda: _status({"seed": "3"}), r"^PatientInfo\.state: missing$"),
    (n.RUNNER_INFO_TOPIC, lambda: _status({"state": "failed", "n_steps_done": "x"}),
     r"^RunnerInfo\.n_steps_done: must be an integer, got 'x'$"),
    (n.OPERATOR_TOPIC, lambda: KeyValue(key="dance", value=""),
     r"^KeyValue\.key: must be one of manual, auto, stop, got 'dance'$"),
    (n.OPERATOR_TOPIC, lambda: KeyValue(key="manual", value="inf"),
     r"^KeyValue\.value: a manual rate must be a finite number \[ml/h\], got 'inf'$"),
])
def test_the_door_refuses_what_no_bed_sends(topic: str, build: Any, match: str) -> None:
    with pytest.raises(MalformedMessageError, match=match) as info:
        w.receive(topic, _cdr(build()), max_rate_ml_per_h=MAX_RATE)
    assert "\n" not in str(info.value) and len(str(info.value)) < 200


def _frame(msg: Any, frame_id: str) -> Any:
    msg.header.frame_id = frame_id
    return msg


any_float = st.floats(allow_nan=True, allow_infinity=True)
junk = st.text(max_size=30).filter(lambda s: "\x00" not in s)
stamps = st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1))
JOINT_TOPICS = [t for t, (typ, _) in w.TOPICS.items() if typ is JointState]
DIAG_TOPICS = [t for t, (typ, _) in w.TOPICS.items() if typ is DiagnosticArray]


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(JOINT_TOPICS), stamps, junk,
       st.lists(st.one_of(junk, st.sampled_from([*m.STEP_NAMES, *m.ESTIMATE_NAMES,
                                                 *m.TRUTH_NAMES])), max_size=20),
       st.lists(any_float, max_size=20))
def test_junk_joint_states_pass_or_raise_one_typed_error(topic: str, stamp: tuple[int, int],
                                                         frame: str, names: list[str],
                                                         values: list[float]) -> None:
    msg = JointState(name=names, position=values)
    msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    msg.header.frame_id = frame
    try:
        w.receive(topic, _cdr(msg), max_rate_ml_per_h=MAX_RATE)
    except MalformedMessageError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(DIAG_TOPICS), stamps,
       st.lists(st.tuples(st.integers(0, 255), junk, st.dictionaries(
           st.one_of(junk, st.sampled_from(["state", "mode", "rate_ml_per_h", "delivered_ml_per_h",
                                            "seed", "n_steps_done", "t_s", "priority"])),
           st.one_of(junk, st.floats().map(repr)), max_size=8)), max_size=3))
def test_junk_diagnostics_pass_or_raise_one_typed_error(
        topic: str, stamp: tuple[int, int],
        statuses: list[tuple[int, str, dict[str, str]]]) -> None:
    msg = DiagnosticArray(status=[DiagnosticStatus(
        level=bytes([lvl]), name=name, message=name,
        values=[KeyValue(key=k, value=v) for k, v in values.items()])
        for lvl, name, values in statuses])
    msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    try:
        w.receive(topic, _cdr(msg), max_rate_ml_per_h=MAX_RATE)
    except MalformedMessageError as exc:
        assert "\n" not in str(exc)


@given(any_float, st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1), junk)
def test_junk_pressures_pass_or_raise_one_typed_error(pa: float, sec: int, nanosec: int,
                                                      frame: str) -> None:
    msg = FluidPressure(fluid_pressure=pa)
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame
    try:
        got = w.receive(n.MAP_TOPIC, msg)
    except MalformedMessageError:
        return
    assert got.stamp_ns >= 0 and (math.isnan(got.map_mmhg) or math.isnan(pa)
                                  or got.map_mmhg == pa / 133.322387415)


@given(st.dictionaries(st.text(alphabet="/abcdefghij_", min_size=1, max_size=20),
                       st.integers(1, 10**9), max_size=6))
def test_malformed_counts_travel_as_text(counts: dict[str, int]) -> None:
    text = w.counts_text(counts)
    assert (text is None) == (not counts)
    assert w.counts_of(text) == counts
