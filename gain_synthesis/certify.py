"""The one numpy re-check of solver answers: never trust a solver status alone (DESIGN.md section 4).

A solver answer is accepted only if LMI (19), evaluated with numpy at every point it must hold
(design points x rate vertices, or theta vertices x theta-rate vertices) with the returned
variables, has its largest eigenvalue below ``-tol``, and P~, S~, Q~, R~ are positive definite.
The certified gamma is the smallest gamma for which the returned variables pass.

Each form supplies only its matrices (:func:`gain_synthesis.gridded.certify_on_grid`,
:func:`gain_synthesis.polytopic.certify_on_vertices`); :func:`certify` does the rest.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


class CertOutcome(enum.Enum):
    CERTIFIED = "certified"
    NOT_POSITIVE = "not_positive_definite"
    LMI_VIOLATED = "lmi_violated"


@dataclass(frozen=True)
class Certificate:
    """Result of a numpy re-check.

    ``gamma`` is the smallest gamma at which every LMI has max eigenvalue <= -tol (math.inf if
    none); ``max_lmi_eig`` is the largest LMI eigenvalue at ``gamma2_checked``; ``min_pos_eig``
    the smallest eigenvalue of P~, S~, Q~, R~ over the points. ``n_points`` (design points) or
    ``where`` (e.g. ``"vertices"``) say where the LMIs were checked.
    """

    outcome: CertOutcome
    gamma: float
    gamma2_checked: float
    max_lmi_eig: float
    min_pos_eig: float
    n_lmis: int
    n_points: int | None = None
    where: str | None = None

    @property
    def ok(self) -> bool:
        return self.outcome is CertOutcome.CERTIFIED


def max_eig(mats: Sequence[np.ndarray]) -> float:
    """Largest eigenvalue over the symmetric parts of ``mats``."""
    return max(float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]) for M in mats)


def min_eig(mats: Sequence[np.ndarray]) -> float:
    """Smallest eigenvalue over the symmetric parts of ``mats``."""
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


def certify(lmis_at: Callable[[float], list[np.ndarray]], positive: Sequence[np.ndarray],
            gamma2_start: float, *, n_points: int | None = None, where: str | None = None,
            tol: float = 1e-10, bisect_iters: int = 40) -> Certificate:
    """Re-check solver variables with numpy and find the smallest passing gamma.

    Parameters
    ----------
    lmis_at:
        gamma^2 -> the LMI (19) matrices at every checked point, with the solver's variables.
    positive:
        The matrices that must be positive definite (P~, S~, Q~, R~ where they are checked).
    gamma2_start:
        Where the search for a passing gamma^2 starts (the solver's gamma^2).
    """
    # LMI (19) is affine in gamma^2: M(g2) = M0 + g2 E; build M0 and E once, bisect on stacks
    M0 = np.stack(lmis_at(0.0))
    E = np.stack(lmis_at(1.0)) - M0
    pmin = min_eig(positive)

    def worst(g2: float) -> float:
        return float(np.max(np.linalg.eigvalsh(M0 + g2 * E)[:, -1]))

    def result(outcome: CertOutcome, gamma: float, g2: float, lmi_eig: float) -> Certificate:
        return Certificate(outcome, gamma, g2, lmi_eig, pmin, len(M0), n_points, where)

    g_hi = max(gamma2_start, 1e-6)
    e_hi = worst(g_hi)
    if pmin <= tol:
        return result(CertOutcome.NOT_POSITIVE, math.inf, g_hi, e_hi)
    hi = smallest_passing_gamma2(worst, g_hi, tol, bisect_iters)
    if hi is None:
        return result(CertOutcome.LMI_VIOLATED, math.inf, g_hi, e_hi)
    return result(CertOutcome.CERTIFIED, math.sqrt(hi), hi, worst(hi))


def not_certified(n_points: int | None = None, gamma2_checked: float = math.nan) -> Certificate:
    """The certificate of a solve that returned no variables to check."""
    return Certificate(CertOutcome.LMI_VIOLATED, math.inf, gamma2_checked, math.nan, math.nan, 0,
                       n_points)
