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
