"""Numpy re-check of solver answers: never trust a solver status alone (DESIGN.md section 4).

A point is accepted only if, at every design point and rate vertex, the largest eigenvalue of
LMI (19) evaluated with the returned variables is negative and P~, S~, Q~, R~ are positive
definite. The certified gamma is the smallest gamma for which the returned variables pass.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from gain_synthesis.lmi import assemble_numpy, lmi19_blocks
from gain_synthesis.paramdep import eval_deriv, eval_param
from gain_synthesis.theorem2 import Theorem2Setup, VariableValues


class CertOutcome(enum.Enum):
    CERTIFIED = "certified"
    NOT_POSITIVE = "not_positive_definite"
    LMI_VIOLATED = "lmi_violated"


@dataclass(frozen=True)
class Certificate:
    """Result of a numpy re-check.

    ``gamma`` is the smallest gamma at which every LMI has max eigenvalue <= -tol (math.inf if
    none); ``max_lmi_eig`` is the largest LMI eigenvalue at ``gamma2_checked``; ``min_pos_eig``
    the smallest eigenvalue of P~, S~, Q~, R~ over the points.
    """

    outcome: CertOutcome
    gamma: float
    gamma2_checked: float
    max_lmi_eig: float
    min_pos_eig: float
    n_points: int
    n_lmis: int

    @property
    def ok(self) -> bool:
        return self.outcome is CertOutcome.CERTIFIED


def lmi_matrices(
    setup: Theorem2Setup, v: VariableValues, gamma2: float, lam2_s: float, lam3: float,
    points: Iterable[tuple[float, ...]] | None = None,
    gain_override: dict[tuple[float, ...], np.ndarray] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Evaluate LMI (19) and the positivity matrices at physical points ``rho`` (default: grid).

    ``gain_override`` maps rho -> scaled gain K_s; then Y := K_s U(rho) (checks an interpolated
    gain with the same certificate functions P~, S~, U).
    """
    deps = setup.var_deps()
    rhos = list(points) if points is not None else [rho for _i, rho, _s in setup.points()]
    lmis, pos = [], [v.Q, v.R]
    for rho in rhos:
        s = setup.grid.normalize(tuple(rho))
        m = setup.scaled_matrices(tuple(rho))
        P = eval_param(v.P, deps["P"], s)
        S = eval_param(v.S, deps["S"], s)
        U = eval_param(v.U, deps["U"], s)
        Y = eval_param(v.Y, deps["Y"], s)
        if gain_override is not None:
            Y = np.asarray(gain_override[tuple(rho)]).reshape(1, -1) @ U
        pos += [P, S]
        for sd in setup.vertices():
            Pdot = eval_deriv(v.P, deps["P"], s, sd)
            blocks = lmi19_blocks(m, P, Pdot, S, v.Q, v.R, U, Y, gamma2, lam2_s / setup.scaling.time_scale_s,
                                  lam3, setup.tau_n, setup.mu, setup.F)
            lmis.append(assemble_numpy(blocks))
    return lmis, pos


def max_eig(mats: list[np.ndarray]) -> float:
    return max(float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]) for M in mats)


def min_eig(mats: list[np.ndarray]) -> float:
    return min(float(np.linalg.eigvalsh(0.5 * (M + M.T))[0]) for M in mats)


def smallest_passing_gamma2(max_eig_at: Callable[[float], float], g2_start: float, tol: float,
                            bisect_iters: int = 40) -> float | None:
    """Smallest gamma^2 at which the largest LMI eigenvalue is below ``-tol``.

    The LMIs are affine in gamma^2 with a negative-semidefinite slope, so passing is monotone:
    grow ``g2_start`` tenfold (up to 8 times) until it passes, then bisect down from there.
    Returns None if no tried gamma^2 passes.
    """
    hi = g2_start
    for _ in range(9):
        if max_eig_at(hi) < -tol:
            break
        hi *= 10.0
    else:
        return None
    lo = 0.0
    for _ in range(bisect_iters):
        mid = 0.5 * (lo + hi)
        if max_eig_at(mid) < -tol:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-6 * hi:
            break
    return hi


def certify(
    setup: Theorem2Setup, v: VariableValues, lam2_s: float, lam3: float,
    points: Iterable[tuple[float, ...]] | None = None,
    gain_override: dict[tuple[float, ...], np.ndarray] | None = None,
    tol: float = 1e-10, bisect_iters: int = 40,
) -> Certificate:
    """Re-check the returned variables with numpy and find the smallest passing gamma."""
    pts = list(points) if points is not None else None
    # LMI (19) is affine in gamma^2: M(g2) = M0 + g2 E; build M0 and E once, bisect on stacks
    lm0, ps = lmi_matrices(setup, v, 0.0, lam2_s, lam3, pts, gain_override)
    lm1, _ = lmi_matrices(setup, v, 1.0, lam2_s, lam3, pts, gain_override)
    M0 = np.stack(lm0)
    E = np.stack(lm1) - M0
    pmin = min_eig(ps)
    nl = len(lm0)

    def worst(g2: float) -> tuple[float, float, int]:
        return float(np.max(np.linalg.eigvalsh(M0 + g2 * E)[:, -1])), pmin, nl

    g_hi = max(v.gamma2, 1e-6)
    e_hi, pmin, nl = worst(g_hi)
    npts = len(pts) if pts is not None else len(setup.points())
    if pmin <= tol:
        return Certificate(CertOutcome.NOT_POSITIVE, math.inf, g_hi, e_hi, pmin, npts, nl)
    hi = smallest_passing_gamma2(lambda g2: worst(g2)[0], g_hi, tol, bisect_iters)
    if hi is None:
        return Certificate(CertOutcome.LMI_VIOLATED, math.inf, g_hi, e_hi, pmin, npts, nl)
    e, _, _ = worst(hi)
    return Certificate(CertOutcome.CERTIFIED, math.sqrt(hi), hi, e, pmin, npts, nl)
