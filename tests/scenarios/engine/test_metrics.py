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
