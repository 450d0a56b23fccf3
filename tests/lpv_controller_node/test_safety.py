"""Safety supervisor: rejected samples are never integrated; fallback, alarms, bumpless return."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lpv_controller_node.control import PIController, PIGains
from lpv_controller_node.law import ControlInput, ControllerConfig, LawRunner
from lpv_controller_node.safety import SafetyConfig, SupervisedController
from map_interfaces.errors import ControllerConfigError
from map_interfaces.values import AlarmKind, ControllerMode


def sup(**cfg: float) -> SupervisedController:
    return SupervisedController(LawRunner(PIController(PIGains(2.0, 100.0)), ControllerConfig()),
                                SafetyConfig(**cfg))  # type: ignore[arg-type]


def feed(c: SupervisedController, t: float, map_mmhg: float, ref: float = 80.0):  # type: ignore[no-untyped-def]
    return c.step(ControlInput(t, map_mmhg, ref))


def kinds(c: SupervisedController) -> list[AlarmKind]:
    return [a.kind for a in c.alarms]


def test_no_actuation_before_a_valid_measurement() -> None:
    c = sup()
    out = feed(c, 0.0, math.nan)
    assert out.rate_ml_per_h == 0.0 and c.mode is ControllerMode.STOPPED
    out = feed(c, 1.0, 75.0)
    assert c.mode is ControllerMode.AUTO and out.rate_ml_per_h == pytest.approx(10.0)


@pytest.mark.parametrize(("bad", "kind"), [(math.nan, AlarmKind.NON_FINITE_MEASUREMENT),
                                          (math.inf, AlarmKind.NON_FINITE_MEASUREMENT),
                                          (500.0, AlarmKind.IMPLAUSIBLE_MEASUREMENT),
                                          (5.0, AlarmKind.IMPLAUSIBLE_MEASUREMENT),
                                          (95.0, AlarmKind.SPIKE)])
def test_rejected_samples_are_not_integrated(bad: float, kind: AlarmKind) -> None:
    c = sup()
    feed(c, 0.0, 75.0)
    law = c.law.law
    assert isinstance(law, PIController)
    state = (law.x_e_mmhg_s, law.u_ml_per_h)
    out = feed(c, 1.0, bad)
    assert (law.x_e_mmhg_s, law.u_ml_per_h) == state
    assert out.rate_ml_per_h == state[1] and not out.measurement_valid
    assert kinds(c)[-1] is kind


def test_stamps_out_of_order_duplicated_and_future() -> None:
    c = sup()
    feed(c, 5.0, 75.0)
    assert not c.step(ControlInput(5.0, 75.0, 80.0), now_s=6.0).measurement_valid
    assert not c.step(ControlInput(4.0, 75.0, 80.0), now_s=6.0).measurement_valid
    assert not c.step(ControlInput(9.0, 75.0, 80.0), now_s=6.0).measurement_valid
    assert kinds(c) == [AlarmKind.STAMP_DUPLICATED, AlarmKind.STAMP_OUT_OF_ORDER,
                        AlarmKind.STAMP_IN_FUTURE]
    assert c.mode is ControllerMode.AUTO


def test_stale_data_moves_to_fallback_then_safe_rate_then_recovers_bumplessly() -> None:
    c = sup(stale_after_s=5.0, hold_time_s=20.0, hold_cap_ml_per_h=8.0, safe_rate_ml_per_h=3.0,
            recovery_samples=4)
    rate = 0.0
    for k in range(10):
        rate = feed(c, float(k), 75.0).rate_ml_per_h
    assert rate > 8.0
    # Sensor drop-out: NaN from t = 10 s on.
    modes = []
    for k in range(10, 40):
        out = feed(c, float(k), math.nan)
        modes.append((k, out.mode, out.rate_ml_per_h))
    first_fb = next(k for k, m, _ in modes if m is ControllerMode.FALLBACK)
    assert first_fb == 15  # last valid at 9 s, stale after 5 s
    assert all(r == rate for k, _, r in modes if k < first_fb)  # held
    assert all(r == 8.0 for k, m, r in modes if first_fb <= k < first_fb + 20)  # capped hold
    assert modes[-1][2] == 3.0  # safe rate after the hold time
    assert AlarmKind.STALE_MEASUREMENT in kinds(c) and AlarmKind.FALLBACK_SAFE_RATE in kinds(c)
    # Data returns: AUTO after 4 valid samples, first AUTO command continues the delivered rate.
    outs = [feed(c, float(k), 78.0) for k in range(40, 45)]
    assert [o.mode for o in outs[:3]] == [ControllerMode.FALLBACK] * 3
    assert outs[3].mode is ControllerMode.AUTO
    assert outs[3].rate_ml_per_h == pytest.approx(3.0, abs=1e-9)  # bumpless
    assert c.transitions[-1][1] is ControllerMode.AUTO


def test_frozen_signal_goes_to_fallback_while_infusing() -> None:
    c = sup(frozen_samples=5)
    feed(c, 0.0, 75.0)
    for k in range(1, 10):
        feed(c, float(k), 75.5)
    assert c.mode is ControllerMode.FALLBACK
    assert AlarmKind.FROZEN_SIGNAL in kinds(c)


def test_a_persistent_jump_is_a_new_level_not_a_spike() -> None:
    c = sup(spike_confirm_samples=3)
    feed(c, 0.0, 75.0)
    outs = [feed(c, float(k), 125.0) for k in range(1, 6)]
    assert [o.measurement_valid for o in outs] == [False, False, False, True, True]


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ControllerConfigError, match="safety.stale_after_s"):
        SafetyConfig(stale_after_s=-1.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True)), max_size=40))
def test_random_samples_never_crash_and_stay_within_limits(samples: list[tuple[float, float]]) -> None:
    c = sup()
    for k, (dt, v) in enumerate(samples):
        stamp = k + (dt if math.isfinite(dt) else 0.0) % 3
        out = c.step(ControlInput(stamp, v, 80.0), now_s=float(k))
        assert 0.0 <= out.rate_ml_per_h <= 120.0


def test_manual_to_auto_is_bumpless_and_stop_stops() -> None:
    c = sup()
    for k in range(5):
        feed(c, float(k), 75.0)
    c.request_manual(5.0, 33.0)
    outs = [feed(c, float(k), 76.0) for k in range(5, 10)]
    assert all(o.rate_ml_per_h == 33.0 and o.mode is ControllerMode.MANUAL for o in outs)
    c.request_auto(10.0)
    first = feed(c, 10.0, 76.0)
    assert first.mode is ControllerMode.AUTO
    assert first.rate_ml_per_h == pytest.approx(33.0, abs=1e-9)  # bumpless
    c.request_stop(11.0)
    assert feed(c, 11.0, 76.0).rate_ml_per_h == 0.0
    assert [m for _, m, _ in c.transitions][-3:] == [ControllerMode.MANUAL, ControllerMode.AUTO,
                                                      ControllerMode.STOPPED]
    with pytest.raises(ControllerConfigError, match="rate_ml_per_h"):
        c.request_manual(12.0, math.nan)
