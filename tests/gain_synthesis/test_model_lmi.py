"""Design model, scaling and the LMI transcription against independent references."""

from __future__ import annotations

import numpy as np
import pytest

from gain_synthesis.lmi import assemble_numpy, lmi9_blocks, lmi19_blocks
from gain_synthesis.model import (
    ModelConstants,
    Scaling,
    delay_rate_factor,
    design_matrices,
    gain_from_physical,
    gain_to_physical,
    scale_matrices,
)


def test_delay_rate_factor_eq8() -> None:
    assert delay_rate_factor(0.5) == 1.0
    assert delay_rate_factor(1.5) == pytest.approx(2.0 / 1.5 * 1.0)
    assert delay_rate_factor(3.0) == pytest.approx(13.0 / 8.0)
    assert delay_rate_factor(None) == 1.75


def _tf(m, K, s, tau):  # noqa: ANN001, ANN202
    A0 = m.A + m.B2 @ K
    C = m.C1 + m.D12 @ K
    return C @ np.linalg.solve(s * np.eye(3) - A0 - m.A_tau * np.exp(-s * tau), m.B1)


def test_scaling_preserves_closed_loop_gain() -> None:
    """Time scaling rescales frequency, state scaling is a similarity: |G| is unchanged."""
    c = ModelConstants()
    sc = Scaling(time_scale_s=350.0, state_scale=(0.01, 1.0, 1.0), input_scale=2.0)
    Kp = np.array([[-3.0, 0.0, 0.04]])
    m = design_matrices(0.5, 250.0, c)
    ms = scale_matrices(m, sc)
    Ks = gain_from_physical(Kp, sc, c)
    np.testing.assert_allclose(gain_to_physical(Ks, sc, c), Kp)
    for w in (1e-3, 1e-2, 0.1):
        G = _tf(m, Kp, 1j * w, 35.0)
        Gs = _tf(ms, Ks, 1j * w * sc.time_scale_s, 35.0 / sc.time_scale_s)
        np.testing.assert_allclose(np.abs(G), np.abs(Gs), rtol=1e-9)


def test_lmi19_is_congruence_of_lmi9() -> None:
    """(19) = diag(U^T,U^T,U^T,U^T,I,I) (9) diag(U,..) with V=U^-1, V2=l2 V, V3=l3 V (proof of Thm 2)."""
    rng = np.random.default_rng(1)
    m = design_matrices(0.4, 180.0, ModelConstants())
    U = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    K = rng.normal(size=(1, 3))
    Y = K @ U
    Pt, Pdt, St, Qt, Rt = (_spd(rng) for _ in range(5))
    V = np.linalg.inv(U)
    l2, l3, tn, mu, F, g2 = 7.0, 0.1, 35.0, 35.0, 1.0, 50.0
    # Theorem 1 variables are the untransformed ones: X = V^T X~ V
    P, Pd, S, Q, R = (V.T @ X @ V for X in (Pt, Pdt, St, Qt, Rt))
    M9 = assemble_numpy(lmi9_blocks(m, K, P, Pd, S, Q, R, V, l2 * V, l3 * V, g2, tn, mu, F))
    T = np.zeros((16, 16))
    for i in range(4):
        T[3 * i:3 * i + 3, 3 * i:3 * i + 3] = U
    T[12:, 12:] = np.eye(4)
    M19 = assemble_numpy(lmi19_blocks(m, Pt, Pdt, St, Qt, Rt, U, Y, g2, l2, l3, tn, mu, F))
    np.testing.assert_allclose(T.T @ M9 @ T, M19, atol=1e-9 * np.abs(M19).max())


def _spd(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(3, 3))
    return a @ a.T + np.eye(3)
