"""The wire (map_interfaces.wire): every topic's encode/decode pair round-trips through CDR, and
the low-level conversions are exact or never raise on random and malformed input. No processes."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import FluidPressure, JointState

from map_interfaces import messages as m
from map_interfaces import wire as rc
from map_interfaces.errors import MalformedMessageError
from map_interfaces.stamps import MAX_STAMP_NS, period_ns, s_to_stamp, stamp_to_s
from map_interfaces.units import MMHG_TO_PA, pa_to_mmhg
from map_interfaces.values import ESTIMATE_REJECTIONS, SchedulingEstimate, SchedulingParameters

any_float = st.floats(allow_nan=True, allow_infinity=True)
text = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
               max_size=40)
ns_values = st.integers(min_value=0, max_value=MAX_STAMP_NS - 1)


@given(any_float)
def test_mmhg_to_pa_never_raises_and_decodes_exactly_below_122_mmhg(x: float) -> None:
    pa = rc.mmhg_to_pa_exact(x)
    back = pa_to_mmhg(pa)
    if math.isnan(x):
        assert math.isnan(back)
    elif math.isfinite(x) and x != 0 and math.isfinite(x * MMHG_TO_PA) and \
            abs(x) / 2.0 ** math.floor(math.log2(abs(x))) < 2.0**8 / MMHG_TO_PA - 1e-12:
        assert back == x  # exact where a decoding double exists (see mmhg_to_pa_exact)
    elif math.isfinite(pa) and x != 0:
        assert abs(back - x) <= 2 * math.ulp(x)


@given(st.floats(min_value=64.0, max_value=122.8))
def test_physiological_map_is_sent_exactly(x: float) -> None:
    assert pa_to_mmhg(rc.mmhg_to_pa_exact(x)) == x


@settings(max_examples=60, deadline=None)
@given(ns_values, any_float, text)
def test_map_round_trips_through_cdr(ns: int, x: float, frame: str) -> None:
    sample = m.MapSample(ns, ns if not frame else min(ns + len(frame), MAX_STAMP_NS - 1), x)
    msg = deserialize_message(serialize_message(rc.encode_map(sample)), FluidPressure)
    got = rc.decode_map(msg)
    assert (got.stamp_ns, got.delivery_ns) == (sample.stamp_ns, sample.delivery_ns)
    assert (math.isnan(got.map_mmhg) and math.isnan(x)) or \
        got.map_mmhg == pa_to_mmhg(rc.mmhg_to_pa_exact(x))


@settings(max_examples=60, deadline=None)
@given(ns_values, st.lists(st.tuples(text, any_float), max_size=8))
def test_joint_state_named_values_round_trip(ns: int, pairs: list[tuple[str, float]]) -> None:
    names = [n for n, _ in pairs]
    msg = deserialize_message(serialize_message(
        rc.joint_state(ns, names, [v for _, v in pairs])), JointState)
    values = rc.named_values(msg)
    expected = dict(pairs)
    assert set(values) == set(expected)
    for k, v in values.items():
        assert (math.isnan(v) and math.isnan(expected[k])) or v == expected[k]


@given(st.lists(text, max_size=4), st.lists(any_float, max_size=6))
def test_named_values_of_mismatched_lengths_does_not_raise(names: list[str],
                                                          values: list[float]) -> None:
    msg = JointState()
    msg.name, msg.position = names, values
    assert len(rc.named_values(msg)) <= min(len(names), len(values))


@settings(max_examples=60, deadline=None)
@given(ns_values, text, st.integers(0, 3), text,
       st.dictionaries(text, st.one_of(any_float, st.booleans(), text, st.integers()),
                       max_size=6))
def test_diagnostic_round_trip(ns: int, name: str, level: int, message: str,
                               values: dict) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    msg = deserialize_message(serialize_message(rc.diagnostic(ns, name, level, message, values)),
                              DiagnosticArray)
    assert rc.diagnostic_level(msg) == level
    got = rc.diagnostic_values(msg)
    for k, v in values.items():
        if isinstance(v, float) and math.isfinite(v):
            assert float(got[k]) == v  # repr round-trips a double exactly
        elif isinstance(v, float) and math.isnan(v):
            assert math.isnan(float(got[k]))


def test_empty_diagnostic_array_is_handled() -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    assert rc.diagnostic_values(DiagnosticArray()) == {}
    assert rc.diagnostic_level(DiagnosticArray()) == rc.LEVEL_STALE


@given(text, ns_values)
def test_delivery_key_of_any_frame_id(frame: str, ns: int) -> None:
    msg = rc.encode_map(m.MapSample(ns, ns, 80.0))
    msg.header.frame_id = frame
    key = rc.delivery_ns(msg)
    if not frame.startswith(m.RESENT_PREFIX):
        assert key == ns
    assert isinstance(key, int)


@given(st.integers(0, 10**7), st.sampled_from([1.0, 0.5, 0.1, 2.0, 0.25, 3.0]))
def test_step_stamps_round_trip(k: int, h: float) -> None:
    h_ns = period_ns(h)
    t = k * h
    ns = s_to_stamp(t, h, h_ns)
    assert ns == k * h_ns
    assert stamp_to_s(ns, h, h_ns) == t


@given(st.one_of(st.integers(max_value=-1), st.integers(min_value=MAX_STAMP_NS)))
def test_out_of_range_stamps_are_refused_not_wrapped(ns: int) -> None:
    with pytest.raises(ValueError, match="outside"):
        rc.time_msg(ns)


@given(any_float)
def test_s_to_stamp_never_raises(t: float) -> None:
    assert isinstance(s_to_stamp(t, 1.0, 10**9), int)


@pytest.mark.parametrize(("priority", "level"), [("high", 2), ("medium", 1), ("low", 0)])
def test_alarm_levels(priority: str, level: int) -> None:
    msg = rc.encode_alarm(0, m.AlarmEvent("pump_watchdog", priority, 1.0, "pump", "m"))
    assert rc.diagnostic_level(msg) == level
    assert rc.diagnostic_values(msg)["priority"] == priority


# --- one encode/decode pair per topic: decode(CDR(encode(x))) == x ---------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
word = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=24)
counts = st.integers(0, 2**31 - 1)


def _cdr(msg: object) -> object:
    return deserialize_message(serialize_message(msg), type(msg))


@settings(max_examples=40, deadline=None)
@given(ns_values, finite, finite, counts)
def test_step_codec(ns: int, r: float, d: float, k: int) -> None:
    v = m.StepCommand(r, d, k)
    assert rc.decode_step(_cdr(rc.encode_step(ns, v))) == v


@settings(max_examples=40, deadline=None)
@given(ns_values, finite, finite, finite)
def test_scheduling_codec(ns: int, K: float, T: float, tau: float) -> None:
    v = SchedulingParameters(K, T, tau)
    msg = _cdr(rc.encode_scheduling(ns, v))
    assert rc.decode_scheduling(msg) == v and rc.header_ns(msg) == ns


@settings(max_examples=40, deadline=None)
@given(ns_values, st.lists(finite, min_size=6, max_size=6))
def test_truth_codec(ns: int, values: list[float]) -> None:
    v = m.Truth(*values)
    assert rc.decode_truth(_cdr(rc.encode_truth(ns, v))) == v


@settings(max_examples=40, deadline=None)
@given(ns_values, finite, word)
def test_infusion_codec(ns: int, rate: float, token: str) -> None:
    v = m.InfusionCommand(rate, token)
    assert rc.decode_infusion(_cdr(rc.encode_infusion(ns, v))) == v


@settings(max_examples=40, deadline=None)
@given(ns_values, counts)
def test_command_timeout_codec(ns: int, k: int) -> None:
    assert rc.decode_command_timeout(_cdr(rc.encode_command_timeout(ns, k))) == k


@settings(max_examples=40, deadline=None)
@given(ns_values)
def test_clock_codec(ns: int) -> None:
    assert rc.decode_clock(_cdr(rc.encode_clock(ns))) == ns


@settings(max_examples=40, deadline=None)
@given(ns_values, st.sampled_from(["auto", "fallback", "manual", "stopped"]), finite, finite,
       finite, st.booleans(), st.booleans(), st.booleans(), word, word)
def test_controller_status_codec(ns: int, mode: str, rate: float, u_a: float, x_e: float,
                                 sat: bool, clamped: bool, valid: bool, alarms: str,
                                 kind: str) -> None:
    v = m.ControllerStatus(mode, rate, u_a, x_e, sat, clamped, valid, alarms, kind)
    assert rc.decode_controller_status(_cdr(rc.encode_controller_status(ns, v))) == v


@settings(max_examples=40, deadline=None)
@given(ns_values, word, word, finite, word, word)
def test_mode_codec(ns: int, mode: str, reason: str, t: float, previous: str, kind: str) -> None:
    v = m.ModeEvent(mode, reason, t, previous, kind)
    assert rc.decode_mode(_cdr(rc.encode_mode(ns, v))) == v


@given(st.sampled_from(m.OPERATOR_KEYS), word.map(str.strip))
def test_operator_codec(key: str, value: str) -> None:
    v = m.OperatorRequest(key, value)
    assert rc.decode_operator(_cdr(rc.encode_operator(v))) == v


@settings(max_examples=40, deadline=None)
@given(ns_values, word, finite, finite, finite, word, word, counts, counts)
def test_pump_status_codec(ns: int, state: str, commanded: float, rate: float, delivered: float,
                           alarms: str, faults: str, stale: int, intruders: int) -> None:
    v = m.PumpStatus(state, commanded, rate, delivered, alarms, faults, stale, intruders)
    assert rc.decode_pump_status(_cdr(rc.encode_pump_status(ns, v))) == v


@settings(max_examples=40, deadline=None)
@given(ns_values, word, st.sampled_from(["low", "medium", "high"]), finite, word, word)
def test_alarm_codec(ns: int, kind: str, priority: str, t: float, source: str,
                     message: str) -> None:
    v = m.AlarmEvent(kind, priority, t, source, message)
    assert rc.decode_alarm(_cdr(rc.encode_alarm(ns, v))) == v


@settings(max_examples=30, deadline=None)
@given(word, word, counts, finite, counts, word, word)
def test_info_codecs(state: str, name: str, seed: int, period: float, done: int, token: str,
                     doc: str) -> None:
    p = m.PatientInfo(state, name, seed, period, done, token, doc)
    assert rc.decode_patient_info(_cdr(rc.encode_patient_info(0, p))) == p
    c = m.ControllerInfo(state, name, name, period, done, token, doc)
    assert rc.decode_controller_info(_cdr(rc.encode_controller_info(1, c))) == c
    for r in (m.RunnerInfo(state, name), m.RunnerInfo(state, name, doc, done)):
        assert rc.decode_runner_info(_cdr(rc.encode_runner_info(0, 2, r))) == r


@settings(max_examples=40, deadline=None)
@given(ns_values, st.lists(finite, min_size=12, max_size=12), st.lists(st.booleans(), min_size=5,
       max_size=5), st.sampled_from(ESTIMATE_REJECTIONS))
def test_estimate_codec(ns: int, values: list[float], flags: list[bool], rejection: str) -> None:
    v = SchedulingEstimate(*values[:10], *flags[:4], rejection, *values[10:], flags[4])
    msg = _cdr(rc.encode_estimate(ns, v))
    got = rc.decode_estimate(msg)
    assert got == v and rc.header_ns(msg) == ns
    assert [type(x) for x in got] == [type(x) for x in v]  # flags stay bool
    assert got.scheduling == SchedulingParameters(v.K_mmhg_h_per_ml, v.T_s, v.tau_s,
                                                  v.K_sd_mmhg_h_per_ml, v.T_sd_s, v.tau_sd_s)


def test_estimate_with_missing_names_decodes_to_nan() -> None:
    got = rc.decode_estimate(rc.joint_state(0, ["K_mmhg_h_per_ml"], [0.4]))
    assert got.K_mmhg_h_per_ml == 0.4 and math.isnan(got.tau_s) and not got.accepted


@settings(max_examples=30, deadline=None)
@given(word, word, finite, counts, word)
def test_estimator_info_codec(state: str, name: str, period: float, done: int, doc: str) -> None:
    v = m.EstimatorInfo(state, name, period, done, doc)
    assert rc.decode_estimator_info(_cdr(rc.encode_estimator_info(1, v))) == v


def test_every_topic_has_a_type_and_qos() -> None:
    from map_interfaces import names

    topics = {v for k, v in vars(names).items() if k.endswith("_TOPIC")}
    assert topics == set(rc.TOPICS) == set(rc.DECODERS)


# --- the generic payload codec (payload_values / decode_payload) ----------------------------
class Colour(Enum):
    RED = "red"
    GREEN = "green"


class Level(Enum):
    LOW = 1
    HIGH = 2


@dataclass(frozen=True)
class Sample:
    """Every type a DiagnosticArray payload may use."""

    rate_ml_per_h: float
    count: int
    flag: bool
    note: str
    colour: Colour
    level: Level
    spare_s: float | None
    tint: Colour | None
    label: str = "default"


def _same(a: object, b: object) -> bool:
    """Field-wise equality with NaN equal to NaN (and the field types kept)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if type(x) is not type(y):
            return False
        if not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def _through_cdr(values: dict[str, object]) -> dict[str, str]:
    from diagnostic_msgs.msg import DiagnosticArray

    return rc.diagnostic_values(deserialize_message(serialize_message(
        rc.diagnostic(0, "sample", 0, "", values)), DiagnosticArray))


@settings(max_examples=200, deadline=None)
@given(st.builds(Sample, any_float, st.integers(-2**63, 2**63 - 1), st.booleans(), text,
                 st.sampled_from(Colour), st.sampled_from(Level), st.none() | any_float,
                 st.none() | st.sampled_from(Colour), text))
def test_generic_payload_round_trips_through_cdr(v: Sample) -> None:
    values = rc.payload_values(v)
    assert list(values) == [f.name for f in dataclasses.fields(Sample)
                            if getattr(v, f.name) is not None]  # field order; None left out
    got = rc.decode_payload(Sample, _through_cdr(values))
    assert _same(got, v), (got, v)


def test_generic_payload_text_of_each_type() -> None:
    v = Sample(math.nan, -3, True, "", Colour.GREEN, Level.HIGH, math.inf, None)
    msg = rc.diagnostic(0, "sample", 0, "", rc.payload_values(v))
    assert [(kv.key, kv.value) for kv in msg.status[0].values] == [
        ("rate_ml_per_h", "nan"), ("count", "-3"), ("flag", "true"), ("note", ""),
        ("colour", "green"), ("level", "2"), ("spare_s", "inf"), ("label", "default")]


def test_generic_payload_missing_keys_take_the_absent_values() -> None:
    got = rc.decode_payload(Sample, {"colour": "red", "level": "1"})
    assert _same(got, Sample(math.nan, 0, False, "", Colour.RED, Level.LOW, None, None))
    assert rc.decode_payload(Sample, {"colour": "red", "level": "1"},
                             missing={"count": -1}).count == -1


@pytest.mark.parametrize(("values", "match"), [
    ({"colour": "blue", "level": "1"}, r"^Sample.colour: must be one of red, green, got 'blue'$"),
    ({"level": "1"}, r"^Sample.colour: missing, must be one of red, green$"),
    ({"colour": "red", "level": "1", "rate_ml_per_h": "fast"},
     r"^Sample.rate_ml_per_h: must be a number, got 'fast'$"),
    ({"colour": "red", "level": "1", "count": "2.5"}, r"^Sample.count: must be an integer"),
    ({"colour": "red", "level": "3"}, r"^Sample.level: must be one of 1, 2, got '3'$"),
])
def test_generic_payload_malformed_text_raises_one_typed_error(values: dict[str, str],
                                                               match: str) -> None:
    with pytest.raises(MalformedMessageError, match=match) as info:
        rc.decode_payload(Sample, values)
    assert isinstance(info.value, ValueError)  # what float() / int() raised before


def _status(values: dict[str, str], message: str = "") -> object:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    arr = DiagnosticArray()
    arr.status = [DiagnosticStatus(name="x", message=message, values=[
        KeyValue(key=k, value=v) for k, v in values.items()])]
    return arr


def test_shipped_payloads_missing_keys_decode_as_before() -> None:
    """The values the key-by-key decoders gave for an absent key (NaN, '', False, 0; seed -1;
    the runner's n_steps_done -1), and the alarm's text from the status message."""
    empty = _status({}, "text")
    assert _same(rc.decode_controller_status(empty),
                 m.ControllerStatus("", math.nan, math.nan, math.nan, False, False, False, "", ""))
    assert _same(rc.decode_pump_status(empty),
                 m.PumpStatus("", math.nan, math.nan, math.nan, "", "", 0, 0))
    assert _same(rc.decode_mode(empty), m.ModeEvent("", "", math.nan, "", ""))
    assert _same(rc.decode_alarm(empty), m.AlarmEvent("", "", math.nan, "", "text"))
    assert _same(rc.decode_patient_info(empty), m.PatientInfo("", "", -1, math.nan, 0, "", ""))
    assert _same(rc.decode_controller_info(empty),
                 m.ControllerInfo("", "", "", math.nan, 0, "", ""))
    assert _same(rc.decode_estimator_info(empty), m.EstimatorInfo("", "", math.nan, 0, ""))
    assert rc.decode_runner_info(empty) == m.RunnerInfo("", "", "", -1)
    from diagnostic_msgs.msg import DiagnosticArray

    assert _same(rc.decode_alarm(DiagnosticArray()), m.AlarmEvent("", "", math.nan, "", ""))


@pytest.mark.parametrize(("decode", "values", "match"), [
    (rc.decode_pump_status, {"rate_ml_per_h": "12,5"},
     r"^PumpStatus.rate_ml_per_h: must be a number, got '12,5'$"),
    (rc.decode_pump_status, {"stale_commands": "many"},
     r"^PumpStatus.stale_commands: must be an integer, got 'many'$"),
    (rc.decode_controller_status, {"x_e_mmhg_s": ""}, r"^ControllerStatus.x_e_mmhg_s: "),
    (rc.decode_patient_info, {"seed": "1.5"}, r"^PatientInfo.seed: must be an integer"),
    (rc.decode_runner_info, {"n_steps_done": "x"}, r"^RunnerInfo.n_steps_done: "),
])
def test_shipped_payloads_non_numeric_value_raises_one_typed_error(decode: Any, values: dict,
                                                                   match: str) -> None:
    with pytest.raises(MalformedMessageError, match=match):
        decode(_status(values))


def test_shipped_payloads_carry_enums_as_text() -> None:
    """Mode, state and priority travel as text fields: an unknown one decodes unchanged, as it
    did (the runner's row refuses an unknown mode, scenarios.ros.lockstep)."""
    assert rc.decode_controller_status(_status({"mode": "dancing"})).mode == "dancing"
    assert rc.decode_alarm(_status({"priority": "urgent"})).priority == "urgent"
    assert rc.decode_controller_status(_status({"saturated": "maybe"})).saturated is False


def test_shipped_payload_layouts() -> None:
    """The exact keys, texts and order on the wire (recordings and other implementations read
    them), written out by hand."""
    def kv(msg: Any) -> list[tuple[str, str]]:
        return [(x.key, x.value) for x in msg.status[0].values]

    nan = math.nan
    assert kv(rc.encode_controller_status(0, m.ControllerStatus(
        "auto", 1.5, -0.25, nan, True, False, True, "spike|recovered", "pi"))) == [
        ("mode", "auto"), ("rate_ml_per_h", "1.5"), ("u_a_ml_per_h", "-0.25"),
        ("x_e_mmhg_s", "nan"), ("saturated", "true"), ("scheduling_clamped", "false"),
        ("measurement_valid", "true"), ("alarms", "spike|recovered"), ("controller", "pi")]
    assert kv(rc.encode_mode(0, m.ModeEvent("fallback", "stale", 12.0, "auto", "lpv"))) == [
        ("mode", "fallback"), ("reason", "stale"), ("t_s", "12.0"), ("previous", "auto"),
        ("controller", "lpv")]
    assert kv(rc.encode_pump_status(0, m.PumpStatus(
        "hold", nan, 0.1, math.inf, "", "pump_occlusion", 3, 0))) == [
        ("state", "hold"), ("commanded_ml_per_h", "nan"), ("rate_ml_per_h", "0.1"),
        ("delivered_ml_per_h", "inf"), ("alarms", ""), ("faults", "pump_occlusion"),
        ("stale_commands", "3"), ("intruder_messages", "0")]
    alarm = rc.encode_alarm(0, m.AlarmEvent("spike", "low", 1e-300, "pump", "a spike"))
    assert kv(alarm) == [("kind", "spike"), ("priority", "low"), ("t_s", "1e-300"),
                         ("source", "pump")]
    assert (alarm.status[0].name, alarm.status[0].message) == ("spike", "a spike")
    assert kv(rc.encode_patient_info(0, m.PatientInfo("ready", "s", 7, 1, 0, "tok", "{}"))) == [
        ("state", "ready"), ("scenario_name", "s"), ("seed", "7"), ("control_period_s", "1"),
        ("n_steps_done", "0"), ("commander_token", "tok"), ("scenario_json", "{}")]
    assert kv(rc.encode_controller_info(0, m.ControllerInfo(
        "ready", "pi", "s", 1.0, 5, "tok", "{}"))) == [
        ("state", "ready"), ("controller", "pi"), ("scenario_name", "s"),
        ("control_period_s", "1.0"), ("n_steps_done", "5"), ("commander_token", "tok"),
        ("scenario_json", "{}")]
    assert kv(rc.encode_estimator_info(0, m.EstimatorInfo("ready", "s", 0.5, 2, "{}"))) == [
        ("state", "ready"), ("scenario_name", "s"), ("control_period_s", "0.5"),
        ("n_steps_done", "2"), ("scenario_json", "{}")]
    assert kv(rc.encode_runner_info(0, 1, m.RunnerInfo("waiting", "s"))) == [
        ("state", "waiting"), ("scenario_name", "s")]
    assert kv(rc.encode_runner_info(0, 0, m.RunnerInfo("complete", "s", "complete", 60))) == [
        ("state", "complete"), ("scenario_name", "s"), ("reason", "complete"),
        ("n_steps_done", "60")]
