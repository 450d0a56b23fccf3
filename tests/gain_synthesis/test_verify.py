"""Closed-loop checks against independent references."""

from __future__ import annotations

import math

import numpy as np

from gain_synthesis.verify import (
    newton_root,
    rightmost_root,
    roots_chebyshev,
    sampled_matrix,
)


def test_chebyshev_root_scalar_delay_equation() -> None:
    """x' = -a x(t - tau): stable iff a tau < pi/2; at a tau = pi/2 roots are +-j a."""
    a = 1.0
    tau = math.pi / 2
    ev = roots_chebyshev(np.array([[0.0]]), np.array([[-a]]), tau, N=30)
    lead = ev[np.argmax(ev.real)]
    assert abs(lead.real) < 1e-6 and abs(abs(lead.imag) - a) < 1e-6
    assert rightmost_root(np.array([[0.0]]), np.array([[-a]]), 1.2).stable
    assert not rightmost_root(np.array([[0.0]]), np.array([[-a]]), 2.0).stable


def test_newton_agrees_with_lambert_w() -> None:
    """x' = -x(t - 1): rightmost root s = W0(-1) (Lambert W), about -0.3181 + 1.3372j."""
    s = newton_root(-0.3 + 1.3j, np.array([[0.0]]), np.array([[-1.0]]), 1.0)
    assert abs(s - complex(-0.31813150520476, 1.33723570143069)) < 1e-8


def _simulate_fine(gain: np.ndarray, K: float, T: float, tau: float, h: float, lam: float,
                   om: float, steps: int, sub: int = 2000) -> np.ndarray:
    """Independent simulation: plant integrated with small Euler substeps and a rate history."""
    dt = h / sub
    x, u, xe = 1.0, 0.0, 0.0  # initial deviation 1 mmHg
    rates: list[float] = []  # pump rate held on [k h, (k+1) h)
    out = []
    for k in range(steps):
        out.append(x)
        ua = float(gain @ np.array([x, u, xe]))
        a = math.exp(-lam * h)
        v = a * u + (om / lam) * (1 - a) * ua
        rates.append(v)
        for j in range(sub):
            t = k * h + j * dt + 0.5 * dt - tau
            idx = math.floor(t / h)
            ud = rates[idx] if idx >= 0 else 0.0
            x += dt * (-x / T + K / T * ud)
        xe += h * (0.0 - out[-1])
        u = v
    return np.asarray(out)


def test_sampled_matrix_matches_fine_simulation() -> None:
    gain = np.array([-4.0, 0.0, 0.03])
    K, T, tau, h = 0.5, 150.0, 12.3, 1.0
    Phi = sampled_matrix(gain, K, T, tau, h, 50.0, 50.0)
    s = np.zeros(Phi.shape[0])
    s[0] = 1.0
    xs = []
    for _ in range(60):
        xs.append(s[0])
        s = Phi @ s
    ref = _simulate_fine(gain, K, T, tau, h, 50.0, 50.0, 60)
    np.testing.assert_allclose(xs, ref, atol=2e-4)
