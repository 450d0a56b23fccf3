"""LMI blocks of Theorem 1 (9) and Theorem 2 (19), shared by cvxpy and numpy.

The block functions use only ``@``, ``.T``, ``+`` and scalar products, so the same code builds the
cvxpy constraint and the numpy re-check (the numpy check therefore tests the solver's answer, not a
second transcription; the transcription itself is tested against Theorem 1 with the closed loop
substituted, see tests).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gain_synthesis.model import N_STATE, N_W, N_Z, DesignMatrices

n, nw, nz = N_STATE, N_W, N_Z


def _z(r: int, c: int) -> np.ndarray:
    return np.zeros((r, c))


def lmi19_blocks(
    m: DesignMatrices,
    P: Any, Pdot: Any, S: Any, Q: Any, R: Any, U: Any, Y: Any, gamma2: Any,
    lam2: Any, lam3: Any, tau_n: float, mu: float, F: float,
) -> list[list[Any]]:
    """Upper block triangle of LMI (19) ('LMIClosedloop'); lower blocks are transposes.

    Symbols are the paper's: P~ = P, S~ = S, Q~ = Q, R~ = R (n x n, typo fixed), U, Y; lam2 [time],
    lam3 [-]; tau_n, mu [time]; F = F(nu_tau) of (8). ``gamma2`` is gamma^2.
    """
    A, Ad, B1, B2, C1, C1d, D11, D12 = (m.A, m.A_tau, m.B1, m.B2, m.C1, m.C1_tau, m.D11, m.D12)
    AU_BY_T = U.T @ A.T + Y.T @ B2.T  # (A U + B2 Y)^T
    AdU = Ad @ U
    # (19), block (1,1): Xi_11
    X11 = Pdot - R + Q + A @ U + U.T @ A.T + B2 @ Y + Y.T @ B2.T
    X12 = P - U + lam2 * AU_BY_T  # (19) (1,2)
    X13 = R + AdU + lam3 * AU_BY_T  # (19) (1,3)
    X14 = mu * AdU  # (19) (1,4)
    X15 = B1  # (19) (1,5)
    X16 = U.T @ C1.T + Y.T @ D12.T  # (19) (1,6)
    X22 = tau_n**2 * R + F * S - lam2 * (U + U.T)  # (19) (2,2)
    X23 = lam2 * AdU - lam3 * U.T  # (19) (2,3)
    X24 = (lam2 * mu) * AdU  # (19) (2,4)
    X25 = lam2 * B1  # (19) (2,5)
    X33 = -R - Q + lam3 * (AdU + AdU.T)  # (19) (3,3)
    X34 = (lam3 * mu) * AdU  # (19) (3,4)
    X35 = lam3 * B1  # (19) (3,5)
    X36 = U.T @ C1d.T  # (19) (3,6)
    X46 = mu * (U.T @ C1d.T)  # (19) (4,6)
    return [
        [X11, X12, X13, X14, X15, X16],
        [None, X22, X23, X24, X25, _z(n, nz)],
        [None, None, X33, X34, X35, X36],
        [None, None, None, -S, _z(n, nw), X46],
        [None, None, None, None, -gamma2 * np.eye(nw), D11.T],
        [None, None, None, None, None, -np.eye(nz)],
    ]


def lmi9_blocks(
    m: DesignMatrices, K: np.ndarray,
    P: Any, Pdot: Any, S: Any, Q: Any, R: Any, V1: Any, V2: Any, V3: Any, gamma2: Any,
    tau_n: float, mu: float, F: float,
) -> list[list[Any]]:
    """Upper block triangle of LMI (9) ('LMI_unforced') with the closed loop substituted.

    A_cl = A + B2 K and C1_cl = C1 + D12 K (closed loop below eq. (18)).
    """
    A = m.A + m.B2 @ K
    C1 = m.C1 + m.D12 @ K
    Ad, B1, C1d, D11 = m.A_tau, m.B1, m.C1_tau, m.D11
    X11 = Pdot - R + Q + V1.T @ A + A.T @ V1  # (9) (1,1)
    X12 = P - V1.T + A.T @ V2  # (9) (1,2)
    X13 = R + V1.T @ Ad + A.T @ V3  # (9) (1,3)
    X14 = mu * (V1.T @ Ad)  # (9) (1,4)
    X15 = V1.T @ B1  # (9) (1,5)
    X16 = C1.T  # (9) (1,6)
    X22 = tau_n**2 * R + F * S - V2.T - V2  # (9) (2,2)
    X23 = V2.T @ Ad - V3  # (9) (2,3)
    X24 = mu * (V2.T @ Ad)  # (9) (2,4)
    X25 = V2.T @ B1  # (9) (2,5)
    X33 = -R - Q + V3.T @ Ad + Ad.T @ V3  # (9) (3,3)
    X34 = mu * (V3.T @ Ad)  # (9) (3,4)
    X35 = V3.T @ B1  # (9) (3,5)
    return [
        [X11, X12, X13, X14, X15, X16],
        [None, X22, X23, X24, X25, _z(n, nz)],
        [None, None, X33, X34, X35, C1d.T],
        [None, None, None, -S, _z(n, nw), mu * C1d.T],
        [None, None, None, None, -gamma2 * np.eye(nw), D11.T],
        [None, None, None, None, None, -np.eye(nz)],
    ]


def fill_lower(blocks: list[list[Any]]) -> list[list[Any]]:
    """Complete a block upper triangle with transposes (the paper's stars)."""
    k = len(blocks)
    out = [list(row) for row in blocks]
    for i in range(k):
        for j in range(i):
            out[i][j] = out[j][i].T
    return out


def assemble_numpy(blocks: list[list[Any]]) -> np.ndarray:
    """Symmetric numpy matrix from an upper block triangle."""
    M = np.block([[np.asarray(b, dtype=float) for b in row] for row in fill_lower(blocks)])
    return 0.5 * (M + M.T)
