"""Constant-parameter mode of the patient against closed-form responses of (22)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from map_patient_node.patient import ConstantParameters, Patient, PatientConfig

TOL_MMHG = 1e-9  # achieved: ~1e-13 mmHg (the integration is exact up to rounding)


def closed_form_x(t_s: float, steps: list[tuple[float, float]], K: float, T: float,
                  tau: float) -> float:
    """Superposed step responses x(t) = sum K du_j (1 - exp(-(t - t_j - tau) / T))."""
    x = 0.0
    prev = 0.0
    for t_j, u_j in steps:
        du = u_j - prev
        prev = u_j
        if t_s >= t_j + tau:
            x += K * du * (1.0 - math.exp(-(t_s - t_j - tau) / T))
    return x


def run_profile(steps: list[tuple[float, float]], t_end: float, cp: ConstantParameters,
                sample_dt: float, **cfg: float) -> tuple[Patient, float]:
    """Drive a constant-parameter patient with ``steps`` sampled every ``sample_dt`` [s].

    Returns the patient and the largest |x - closed form| seen at the samples and step times.
    """
    p = Patient(PatientConfig(constant_parameters=cp, **cfg))  # type: ignore[arg-type]
    grid = sorted({*np.arange(0.0, t_end, sample_dt).tolist(), *(t for t, _ in steps), t_end})
    rates = dict(steps)
    rate = 0.0
    err = 0.0
    for t_a, t_b in zip(grid[:-1], grid[1:], strict=True):
        rate = rates.get(t_a, rate)
        p.advance(rate, t_b - t_a)
        assert p.t_s == pytest.approx(t_b, abs=1e-9)
        ref = closed_form_x(p.t_s, steps, cp.K_mmhg_h_per_ml, cp.T_s, cp.tau_s)
        err = max(err, abs(p.x_mmhg - ref))
    return p, err


def test_single_step_matches_closed_form() -> None:
    """One 60 ml/h step at t = 0: x = K u (1 - exp(-(t - tau)/T)) for t >= tau, 0 before."""
    cp = ConstantParameters(K_mmhg_h_per_ml=0.5, T_s=150.0, tau_s=30.0)
    p, err = run_profile([(0.0, 60.0)], 1200.0, cp, 1.0)
    assert err < TOL_MMHG
    assert p.x_mmhg == pytest.approx(30.0 * (1 - math.exp(-(1200 - 30) / 150)), abs=1e-9)


def test_no_response_before_delay() -> None:
    """x stays exactly 0 until tau has elapsed after the first infusion."""
    p = Patient(PatientConfig(constant_parameters=ConstantParameters(0.5, 150.0, 30.0)))
    for _ in range(29):
        p.advance(60.0, 1.0)
        assert p.x_mmhg == 0.0
    p.advance(60.0, 1.0)
    assert p.x_mmhg == 0.0
    p.advance(60.0, 1.0)
    assert p.x_mmhg > 0.0


@pytest.mark.parametrize("sample_dt", [1.0, 0.37, 2.5])
@pytest.mark.parametrize("tau_s", [0.0, 12.3, 45.0])
def test_multi_step_fractional_times(sample_dt: float, tau_s: float) -> None:
    """Multi-step profile, step times not multiples of the sample, substep or delay."""
    steps = [(0.0, 40.0), (17.3, 100.0), (61.05, 0.0), (130.7, 75.5), (131.2, 20.0),
             (260.0, 120.0), (400.123, 5.0)]
    cp = ConstantParameters(K_mmhg_h_per_ml=0.8, T_s=120.0, tau_s=tau_s)
    _, err = run_profile(steps, 700.0, cp, sample_dt, max_substep_s=0.3)
    assert err < TOL_MMHG


def test_many_random_steps_and_pruned_history() -> None:
    """1 s closed-loop-like random rates for 2 h; history stays short and exact."""
    rng = np.random.default_rng(3)
    cp = ConstantParameters(K_mmhg_h_per_ml=0.4, T_s=200.0, tau_s=33.3)
    p = Patient(PatientConfig(constant_parameters=cp))
    rates = rng.uniform(0.0, 120.0, 7200)
    steps = [(float(k), float(r)) for k, r in enumerate(rates)]
    # reference by the exact one-step recursion on the delayed piecewise-constant input
    x_ref = 0.0
    err = 0.0
    for k, r in enumerate(rates):
        p.advance(float(r), 1.0)
        assert len(p._history) < 50
        # input over [k, k+1) is u(t - 33.3): rates[k-34] on [k, k+0.3), rates[k-33] after
        u1 = rates[k - 34] if k >= 34 else 0.0
        u2 = rates[k - 33] if k >= 33 else 0.0
        e1, e2 = math.exp(-0.3 / 200.0), math.exp(-0.7 / 200.0)
        x_ref = 0.4 * u1 + (x_ref - 0.4 * u1) * e1
        x_ref = 0.4 * u2 + (x_ref - 0.4 * u2) * e2
        err = max(err, abs(p.x_mmhg - x_ref))
    assert err < 1e-9
    assert abs(p.x_mmhg - closed_form_x(p.t_s, steps, 0.4, 200.0, 33.3)) < 1e-8


def test_constant_mode_scheduling_and_volume() -> None:
    """Constant mode publishes the frozen K, T, tau and still counts the infused volume."""
    cp = ConstantParameters(K_mmhg_h_per_ml=0.3, T_s=250.0, tau_s=20.0)
    p = Patient(PatientConfig(constant_parameters=cp))
    p.advance(36.0, 100.0)
    rho = p.scheduling()
    assert (rho.K_mmhg_h_per_ml, rho.T_s, rho.tau_s) == (0.3, 250.0, 20.0)
    assert p.infused_volume_ml == pytest.approx(1.0)
    m = p.measure()
    assert m.map_true_mmhg == pytest.approx(70.0 + p.x_mmhg)
    assert m.map_mmhg == m.map_true_mmhg
