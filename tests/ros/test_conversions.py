"""Property tests (hypothesis) for the message conversions of scenarios.ros_common: random and
malformed inputs never raise unexpectedly, and what round-trips is exact. No processes."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import FluidPressure, JointState

from scenarios import ros_common as rc
from scenarios.pump import Pump, PumpPolicy
from scenarios.units import MMHG_TO_PA

any_float = st.floats(allow_nan=True, allow_infinity=True)
text = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
               max_size=40)
ns_values = st.integers(min_value=0, max_value=rc.MAX_STAMP_NS - 1)


@given(any_float)
def test_mmhg_to_pa_never_raises_and_decodes_exactly_below_122_mmhg(x: float) -> None:
    pa = rc.mmhg_to_pa_exact(x)
    back = rc.pa_to_mmhg(pa)
    if math.isnan(x):
        assert math.isnan(back)
    elif math.isfinite(x) and x != 0 and math.isfinite(x * MMHG_TO_PA) and \
            abs(x) / 2.0 ** math.floor(math.log2(abs(x))) < 2.0**8 / MMHG_TO_PA - 1e-12:
        assert back == x  # exact where a decoding double exists (see mmhg_to_pa_exact)
    elif math.isfinite(pa) and x != 0:
        assert abs(back - x) <= 2 * math.ulp(x)


@given(st.floats(min_value=64.0, max_value=122.8))
def test_physiological_map_is_sent_exactly(x: float) -> None:
    assert rc.pa_to_mmhg(rc.mmhg_to_pa_exact(x)) == x


@settings(max_examples=60, deadline=None)
@given(ns_values, any_float, text)
def test_fluid_pressure_round_trips_through_cdr(ns: int, x: float, frame: str) -> None:
    msg = deserialize_message(serialize_message(rc.fluid_pressure(ns, x, frame)), FluidPressure)
    assert rc.stamp_ns(msg.header.stamp) == ns
    got = rc.pa_to_mmhg(msg.fluid_pressure)
    assert (math.isnan(got) and math.isnan(x)) or got == rc.pa_to_mmhg(rc.mmhg_to_pa_exact(x))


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
    assert rc.diagnostic_level(DiagnosticArray()) == 3


@given(text, ns_values)
def test_delivery_key_of_any_frame_id(frame: str, ns: int) -> None:
    msg = rc.fluid_pressure(ns, 80.0, frame)
    key = rc.delivery_ns(msg)
    if not frame.startswith(rc.RESENT_PREFIX):
        assert key == ns
    assert isinstance(key, int)


@given(st.integers(0, 10**7), st.sampled_from([1.0, 0.5, 0.1, 2.0, 0.25, 3.0]))
def test_step_stamps_round_trip(k: int, h: float) -> None:
    h_ns = rc.period_ns(h)
    t = k * h
    ns = rc.s_to_stamp(t, h, h_ns)
    assert ns == k * h_ns
    assert rc.stamp_to_s(ns, h, h_ns) == t


@given(st.one_of(st.integers(max_value=-1), st.integers(min_value=rc.MAX_STAMP_NS)))
def test_out_of_range_stamps_are_refused_not_wrapped(ns: int) -> None:
    with pytest.raises(ValueError, match="outside"):
        rc.time_msg(ns)


@given(any_float)
def test_s_to_stamp_never_raises(t: float) -> None:
    assert isinstance(rc.s_to_stamp(t, 1.0, 10**9), int)


@pytest.mark.parametrize(("priority", "level"), [("high", 2), ("medium", 1), ("low", 0)])
def test_alarm_levels(priority: str, level: int) -> None:
    msg = rc.alarm_msg(0, "pump", "pump_watchdog", priority, "m", 1.0)
    assert rc.diagnostic_level(msg) == level
    assert rc.diagnostic_values(msg)["priority"] == priority


@given(st.lists(st.one_of(st.none(), any_float), min_size=1, max_size=40))
def test_pump_rate_is_always_within_limits(commands: list[float | None]) -> None:
    pump = Pump(PumpPolicy(max_rate_ml_per_h=100.0, watchdog_s=3.0))
    for k, c in enumerate(commands):
        step = pump.step(float(k), c)
        assert 0.0 <= step.rate_ml_per_h <= 100.0
