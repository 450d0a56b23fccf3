"""Theorem 1 / Theorem 2 LMIs of the sampled, input-delayed ``lpv-2dof`` feedback loop.

The closed loop that actually runs (1 s zero-order-hold pump, Euler integrator in the
controller, plant-inverse scheduled gains; see docs/synthesis.md, "lpv-2dof") is, with ``s = [xb, x_e]``
(``xb = x + d_o`` the measured MAP deviation [mmHg], ``x_e`` [mmHg s])::

    s'(t) = A(theta1) s(t) + A_d(t) s(t - tau(t) - sigma'(t)) + B1 w(t) + Bc p(t)   (form (1))
    A = [[-theta1, 0], [-1, 0]],   A_d = rho(t) e1 Kn,   B1 = [[0, 1], [1, 0]],  Bc = e2

``theta1 = 1/T``; ``Kn = [kn_x, kn_e]`` the normalized gain [1/s, 1/s^2]; ``rho = theta2(t) /
theta2(t_k)`` the drift of theta2 = K/T over the loop delay; ``tau`` the transport delay (smooth,
|tau'| <= nu < 1 with the controller's slew limit); ``sigma' in [0, h)`` the ZOH sawtooth seen
through the delay; ``w = [r, w_d]``, ``w_d = d_o' + theta1 d_o`` (the output disturbance at the
plant input) plus the exogenous reference-path signals; ``p = xb(t) - xb(t - sigma(t))`` the
Euler error of the sampled integrator.

Three small-gain channels, each ||Delta|| <= 1 (docs/synthesis.md, "What is certified"):

* delay (paper (5)-(7)): ``s(t - tau) = s(t - tau_n) + mu X^-1 u1``, ``u1 = Delta1 y1``,
  ``y1 = sqrt(F) X s'``, F = F(nu) of (8) (F = 1 for nu <= 1);
* ZOH sawtooth: ``s(t - tau) - s(t - tau - sigma') = h_q ubar3``, ``||X3 ubar3|| <= ||X3 s'||``
  with ``h_q = h / sqrt(1 - nu)`` and a free scaling S3 = X3^T X3;
* Euler integrator: ``p = (h / kappa) u2``, ``u2 = Delta2 y2``, ``y2 = kappa e1^T s'``.

Theorem 1 (form (9)) extended with the channels, zeta = [s, s', s(t - tau_n), X^-1 u1, ubar3,
w, u2 | z, y2]; Theorem 2 form by the congruence diag(U, U, U, U, U, I, I, I, I) with V1 = V,
V2 = lam2 V, V3 = lam3 V, U = V^-1 constant, Y = Kn U: the gain only enters as
``A_d U = rho e1 Y``, so every block is affine in (theta1, theta1', rho). The block functions
use ``@``, ``.T``, ``+`` and scalar products only: one function builds the cvxpy constraint and
the numpy re-check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.lmi import assemble_numpy, fill_lower

N = 2      # state [xb, x_e]
NW = 2     # w = [r, w_d]
NZ = 3     # z = [phi_e x_e, phi_x (r - xb), psi v_n]
SIZES = (N, N, N, N, N, NW, 1, NZ, 1)   # s, s', s_tau_n, X^-1 u1, ubar3, w, u2, z, y2


@dataclass(frozen=True)
class LoopData:
    """Scaled data of the sampled loop at one vertex (time unit ``ts`` seconds).

    ``A`` (2x2), ``rho`` (scalar), ``B1`` (2x2), ``Bc`` (2x1: h e2, or h/kappa e2 when
    ``inv_kappa`` is None), ``C1`` (3x2), ``D11`` (3x2), ``D12`` (3x1), ``c2`` (1x2),
    ``tau_n``, ``mu``, ``h_q`` in scaled time; ``F`` of (8); ``kappa`` the integrator-channel
    scaling (kappa^2 is that channel's small-gain multiplier), a float or a cvxpy Parameter
    with ``inv_kappa`` = 1/kappa and ``lam2_inv_kappa``, ``lam3_inv_kappa`` = lambda/kappa
    (separate Parameters keep the problem DPP).
    """

    A: np.ndarray
    rho: float
    B1: np.ndarray
    Bc: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    c2: np.ndarray
    tau_n: float
    mu: float
    h_q: float
    F: float
    kappa: Any
    inv_kappa: Any = None
    lam2_inv_kappa: Any = None
    lam3_inv_kappa: Any = None


def _z(r: int, c: int) -> np.ndarray:
    return np.zeros((r, c))


def e1_row(Y: Any) -> Any:
    """e1 Y for a 1 x n row Y (numpy or cvxpy): first row Y, other rows 0."""
    if isinstance(Y, np.ndarray):
        out = np.zeros((N, Y.shape[1]))
        out[0] = Y.reshape(-1)
        return out
    import cvxpy as cp

    return cp.vstack([Y, np.zeros((N - 1, Y.shape[1]))])


def _layout(rows: dict[tuple[int, int], Any]) -> list[list[Any]]:
    """Upper block triangle from the nonzero blocks (others zero, diagonal must be given)."""
    k = len(SIZES)
    out: list[list[Any]] = [[None] * k for _ in range(k)]
    for i in range(k):
        for j in range(i, k):
            out[i][j] = rows.get((i, j), _z(SIZES[i], SIZES[j]))
    return out


def lmi_t2_blocks(m: LoopData, P: Any, Pdot: Any, S: Any, S3: Any, Q: Any, R: Any, U: Any,
                  Y: Any, gamma2: Any, lam2: Any, lam3: Any) -> list[list[Any]]:
    """Theorem 2 (congruence) form, 9 x 9 blocks of sizes :data:`SIZES`.

    ``P`` = P~, ``S`` = S~ (delay channel), ``S3`` = S~3 (sawtooth channel), ``Q`` = Q~,
    ``R`` = R~, all n x n; ``Y`` = Kn U.
    """
    A, B1, C1, D12 = m.A, m.B1, m.C1, m.D12
    if m.inv_kappa is None:
        Bc, l2Bc, l3Bc = m.Bc, lam2 * m.Bc, lam3 * m.Bc
    else:
        Bc, l2Bc, l3Bc = m.Bc * m.inv_kappa, m.Bc * m.lam2_inv_kappa, m.Bc * m.lam3_inv_kappa
    AdU = m.rho * e1_row(Y)                    # A_d U = rho e1 Kn U = rho e1 Y
    UAt = U.T @ A.T
    return _layout({
        (0, 0): Pdot - R + Q + A @ U + UAt,              # (19)(1,1), B2 Y moved into A_d
        (0, 1): P - U + lam2 * UAt,                      # (19)(1,2)
        (0, 2): R + AdU + lam3 * UAt,                    # (19)(1,3)
        (0, 3): m.mu * AdU,                              # (19)(1,4)
        (0, 4): -m.h_q * AdU,                            # sawtooth channel
        (0, 5): B1,                                      # (19)(1,5)
        (0, 6): Bc,                                      # integrator channel
        (0, 7): U.T @ C1.T + Y.T @ D12.T,                # (19)(1,6): z = (C1 + D12 Kn) s
        (1, 1): m.tau_n**2 * R + m.F * S + S3 - lam2 * (U + U.T),   # (19)(2,2) + S~3
        (1, 2): lam2 * AdU - lam3 * U.T,                 # (19)(2,3)
        (1, 3): (lam2 * m.mu) * AdU,                     # (19)(2,4)
        (1, 4): (-lam2 * m.h_q) * AdU,
        (1, 5): lam2 * B1,                               # (19)(2,5)
        (1, 6): l2Bc,
        (1, 8): m.kappa * (U.T @ m.c2.T),                # y2 = kappa c2 s' (Schur)
        (2, 2): -R - Q + lam3 * (AdU + AdU.T),           # (19)(3,3)
        (2, 3): (lam3 * m.mu) * AdU,                     # (19)(3,4)
        (2, 4): (-lam3 * m.h_q) * AdU,
        (2, 5): lam3 * B1,                               # (19)(3,5)
        (2, 6): l3Bc,
        (3, 3): -S,                                      # (19)(4,4)
        (4, 4): -S3,
        (5, 5): -gamma2 * np.eye(NW),                    # (19)(5,5)
        (5, 7): m.D11.T,                                 # (19)(5,6)
        (6, 6): -np.eye(1),
        (7, 7): -np.eye(NZ),                             # (19)(6,6)
        (8, 8): -np.eye(1),
    })


def lmi_t1_blocks(m: LoopData, Kn: np.ndarray, P: Any, Pdot: Any, S: Any, S3: Any, Q: Any,
                  R: Any, V1: Any, V2: Any, V3: Any, gamma2: Any) -> list[list[Any]]:
    """Theorem 1, form (9), of the same closed loop with free slacks V1, V2, V3 (analysis).

    Transcribed from (9) with A_tau := A_d = rho e1 Kn, C1 := C1 + D12 Kn, plus the sawtooth
    channel (input -h_q A_d, multiplier S3) and the integrator channel; the independent
    reference of :func:`lmi_t2_blocks` (the congruence identity is tested).
    """
    A, B1 = m.A, m.B1
    Bc = m.Bc * m.inv_kappa if m.inv_kappa is not None else m.Bc
    Ad = m.rho * np.vstack([np.asarray(Kn).reshape(1, N), np.zeros((N - 1, N))])
    Cz = m.C1 + m.D12 @ np.asarray(Kn).reshape(1, N)
    return _layout({
        (0, 0): Pdot - R + Q + V1.T @ A + A.T @ V1,      # (9)(1,1)
        (0, 1): P - V1.T + A.T @ V2,                     # (9)(1,2)
        (0, 2): R + V1.T @ Ad + A.T @ V3,                # (9)(1,3)
        (0, 3): m.mu * (V1.T @ Ad),                      # (9)(1,4)
        (0, 4): -m.h_q * (V1.T @ Ad),
        (0, 5): V1.T @ B1,                               # (9)(1,5)
        (0, 6): V1.T @ Bc,
        (0, 7): Cz.T,                                    # (9)(1,6)
        (1, 1): m.tau_n**2 * R + m.F * S + S3 - V2.T - V2,   # (9)(2,2)
        (1, 2): V2.T @ Ad - V3,                          # (9)(2,3)
        (1, 3): m.mu * (V2.T @ Ad),                      # (9)(2,4)
        (1, 4): -m.h_q * (V2.T @ Ad),
        (1, 5): V2.T @ B1,                               # (9)(2,5)
        (1, 6): V2.T @ Bc,
        (1, 8): m.kappa * m.c2.T,
        (2, 2): -R - Q + V3.T @ Ad + Ad.T @ V3,          # (9)(3,3)
        (2, 3): m.mu * (V3.T @ Ad),                      # (9)(3,4)
        (2, 4): -m.h_q * (V3.T @ Ad),
        (2, 5): V3.T @ B1,                               # (9)(3,5)
        (2, 6): V3.T @ Bc,
        (3, 3): -S,
        (4, 4): -S3,
        (5, 5): -gamma2 * np.eye(NW),
        (5, 7): m.D11.T,
        (6, 6): -np.eye(1),
        (7, 7): -np.eye(NZ),
        (8, 8): -np.eye(1),
    })


def congruence(U: np.ndarray) -> np.ndarray:
    """diag(U, U, U, U, U, I, I, I, I): maps the (9) form to the Theorem 2 form."""
    T = np.eye(sum(SIZES))
    o = 0
    for i, k in enumerate(SIZES):
        if i < 5:
            T[o:o + k, o:o + k] = U
        o += k
    return T


__all__ = ["N", "NW", "NZ", "SIZES", "LoopData", "assemble_numpy", "congruence", "e1_row",
           "fill_lower", "lmi_t1_blocks", "lmi_t2_blocks"]
