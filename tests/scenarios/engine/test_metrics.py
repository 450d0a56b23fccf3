"""Metrics against closed forms on a synthetic first-order response."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenarios.engine.metrics import compute_metrics


def test_first_order_step_metrics() -> None:
    h, T = 0.01, 100.0
    t = np.arange(0, 1000, h)
    r = np.where(t < 100, 70.0, 80.0)
    y = np.where(t < 100, 70.0, 80.0 - 10.0 * np.exp(-(t - 100) / T))
    u = np.full_like(t, 36.0)
    m = compute_metrics(t, y, r, u, period_s=h, target_band_mmhg=5.0)
    (step,) = m.steps
    assert step.rise_time_s == pytest.approx(T * math.log(9), abs=2 * h)  # 10 % -> 90 %
    assert step.settling_time_s == pytest.approx(T * math.log(10 / 2), abs=2 * h)  # 2 mmHg band
    assert step.overshoot_pct == 0.0
    assert m.iae_mmhg_s == pytest.approx(10 * T * (1 - math.exp(-9)), rel=1e-3)
    assert m.total_drug_ml == pytest.approx(36.0 * 1000 / 3600, rel=1e-6)
    assert m.time_in_band_fraction == pytest.approx(1 - T * math.log(2) / 1000, abs=1e-3)
    assert m.time_below_hypotension_s == 0.0


def test_overshoot_and_unsettled() -> None:
    t = np.arange(0.0, 200.0)
    r = np.where(t < 10, 70.0, 80.0)
    y = np.where(t < 10, 70.0, 80.0 + 3.0 * np.sin(t))  # never settles within 2 mmHg
    y[t >= 10] = np.maximum(y[t >= 10], 70.0)
    m = compute_metrics(t, y, r, np.zeros_like(t), period_s=1.0)
    assert math.isnan(m.steps[0].settling_time_s)
    assert m.steps[0].overshoot_pct == pytest.approx(30.0, abs=0.5)


def _three_steps(y_levels: list[tuple[float, float]], u_of: list[float]) -> dict[str, np.ndarray]:
    """Reference 70 -> 80 -> 90 -> 85 mmHg (steps at 100, 400, 700 s, 1 s samples, to 1000 s);
    in segment i MAP moves exponentially (time constant 30 s) from its level at the step to
    ``y_levels[i][1]``, after first peaking at ``y_levels[i][0]`` (NaN: no peak) and the infusion
    is ``u_of[i]`` ml/h."""
    t = np.arange(0.0, 1000.0)
    r = np.select([t < 100, t < 400, t < 700], [70.0, 80.0, 90.0], 85.0)
    y = np.full_like(t, 70.0)
    u = np.zeros_like(t)
    starts = [100, 400, 700, 1000]
    for i, (peak, final) in enumerate(y_levels):
        a, b = starts[i], starts[i + 1]
        seg = t[a:b] - a
        y0 = y[a - 1]
        if math.isnan(peak):
            y[a:b] = final + (y0 - final) * np.exp(-seg / 30.0)
        else:  # up to the peak in 60 s, then back to the final level
            up = y0 + (peak - y0) * np.clip(seg / 60.0, 0.0, 1.0)
            y[a:b] = np.where(seg <= 60, up, final + (peak - final) * np.exp(-(seg - 60) / 30.0))
        u[a:b] = u_of[i]
    return {"t": t, "r": r, "y": y, "u": u}


def test_a_clean_overshoot_is_measured_from_where_map_starts() -> None:
    s = _three_steps([(83.0, 80.0), (92.0, 90.0), (math.nan, 85.0)], [30.0, 60.0, 0.0])
    m = compute_metrics(s["t"], s["y"], s["r"], s["u"], period_s=1.0)
    up1, up2, down = m.steps
    assert up1.overshoot_pct == pytest.approx(30.0, abs=1e-9)       # 3 mmHg over a 10 mmHg step
    assert up2.start_map_mmhg == pytest.approx(80.0, abs=2e-3)   # 3 e^{-8} left of the first peak
    assert up2.overshoot_pct == pytest.approx(20.0, abs=0.01)       # 2 over 10
    assert down.overshoot_pct == 0.0 and down.reached
    assert m.max_overshoot_pct == pytest.approx(30.0, abs=1e-9) and m.unreachable_steps == 0


def test_a_saturated_non_responder_has_no_overshoot_and_is_unreachable() -> None:
    # the pump at 120 ml/h from the second step on: MAP creeps to 87 mmHg and never reaches 90;
    # at the 90 -> 85 step it is still below 85 + 2: it falls to 84.5 under a pump at 0
    s = _three_steps([(math.nan, 80.0), (math.nan, 87.0), (math.nan, 84.5)], [20.0, 120.0, 0.0])
    m = compute_metrics(s["t"], s["y"], s["r"], s["u"], period_s=1.0, max_rate_ml_per_h=120.0)
    _, up2, down = m.steps
    assert not up2.reached and up2.unreachable and up2.overshoot_pct == 0.0
    # down-step from 87 to 85: MAP had to go down, crossed 85 and went 0.5 below it: 0.5 / 5
    assert down.reached and down.overshoot_pct == pytest.approx(10.0, abs=0.01)
    assert m.unreachable_steps == 1
    # the old metric called the 87 -> 85 case an overshoot of the 90 -> 85 step from 90 on:
    assert m.max_overshoot_pct == pytest.approx(10.0, abs=0.01)
    # not reached but the pump below its limit: sluggish, not unreachable
    slow = compute_metrics(s["t"], s["y"], s["r"], np.minimum(s["u"], 100.0), period_s=1.0,
                           max_rate_ml_per_h=120.0)
    assert not slow.steps[1].reached and not slow.steps[1].unreachable


def test_a_down_step_that_starts_below_the_new_reference_overshoots_upward() -> None:
    # MAP stalled at 84 below 90; at the 90 -> 85 step it must rise through 85 and goes to 86
    s = _three_steps([(math.nan, 80.0), (math.nan, 84.0), (86.0, 85.0)], [20.0, 120.0, 120.0])
    m = compute_metrics(s["t"], s["y"], s["r"], s["u"], period_s=1.0, max_rate_ml_per_h=120.0)
    _, up2, down = m.steps
    assert up2.unreachable
    assert down.start_map_mmhg == pytest.approx(84.0, abs=1e-3)
    # 1 mmHg above 85, relative to the larger of the step (5) and the way to go (1)
    assert down.overshoot_pct == pytest.approx(20.0, abs=0.01)
    # staying below 85 (0.8 mmHg short, pump at its maximum): no overshoot (the old metric,
    # measured from 90 downward, gave (85 - 84.2) / 5 = 16 %), and unreachable
    below = _three_steps([(math.nan, 80.0), (math.nan, 84.0), (math.nan, 84.2)], [20.0, 120.0, 120.0])
    m2 = compute_metrics(below["t"], below["y"], below["r"], below["u"], period_s=1.0)
    assert m2.steps[2].overshoot_pct == 0.0
    assert not m2.steps[2].reached and m2.steps[2].unreachable and m2.unreachable_steps == 2
    assert m2.max_overshoot_pct == 0.0


def _estimate_series(n: int = 2000) -> dict[str, np.ndarray]:
    """Truth K 0.5, T 200 s, tau 30 s; estimates off by known amounts; infusion from 100 s."""
    t = np.arange(float(n))
    one = np.ones(n)
    K_hat = np.where(t < 400, 0.8, 0.5 * 1.02)  # 60 % off, then 2 % off from 400 s
    tau_hat = np.where(t < 1500, 30.0 + 4.0, 30.0 + 12.0)  # 4 s, then 12 s off: never converges
    return {"t_s": t, "delivered_ml_per_h": np.where(t < 100, 0.2, 20.0),
            "K_mmhg_h_per_ml": 0.5 * one, "T_s": 200.0 * one, "tau_s": 30.0 * one,
            "K_est_mmhg_h_per_ml": K_hat, "T_est_s": 210.0 * one, "tau_est_s": tau_hat,
            "K_sd_mmhg_h_per_ml": 0.02 * one, "T_sd_s": 2.0 * one, "tau_sd_s": 5.0 * one}


def test_estimation_metrics_against_known_errors() -> None:
    from scenarios.engine.metrics import estimation_metrics

    m = estimation_metrics(_estimate_series())
    assert m.infusion_start_s == 100.0  # the first delivered rate >= 1 ml/h
    # window: t >= 700 s (10 min after the start): K 2 %, T 5 %, tau 4 s then 12 s
    assert m.K_err_median_pct == pytest.approx(2.0) and m.K_err_p90_pct == pytest.approx(2.0)
    assert m.T_err_median_pct == pytest.approx(5.0)
    assert m.tau_err_median_s == pytest.approx(4.0) and m.tau_err_p90_s == pytest.approx(12.0)
    assert m.K_converge_s == 300.0 and m.T_converge_s == 0.0 and math.isnan(m.tau_converge_s)
    # +-2 sd: K 0.04 covers 0.01; T 4 s misses 10 s; tau 10 s covers 4 s, misses 12 s
    assert m.K_coverage_fraction == 1.0 and m.T_coverage_fraction == 0.0
    assert m.tau_coverage_fraction == pytest.approx(800 / 1300)


def test_delay_jump_metrics() -> None:
    from scenarios.engine.metrics import delay_jump_metrics

    t = np.arange(3000.0)
    tau = np.where(t < 1000, 20.0, 40.0)
    est = np.where(t < 1000, 21.0, np.where(t < 1400, 25.0, 39.0))  # re-locks 400 s after
    m = delay_jump_metrics(t, tau, est, 1000.0)
    assert (m.tau_before_s, m.tau_after_s) == (20.0, 40.0)
    assert m.err_before_median_s == 1.0 and m.err_first_window_median_s == 15.0
    assert m.err_later_median_s == 1.0 and m.reconverge_s == 400.0
