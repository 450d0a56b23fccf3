"""The one certified solve of Theorem 2: min-gamma, numpy re-check, fallback by a named policy.

Every form of LMI (19) (gridded, polytopic, the ``lpv-2dof`` band) is solved the same way:

1. the min-gamma problem at the search point (lambda2 [s], lambda3, and the form's further search
   variables, e.g. the band's kappa);
2. its answer re-checked with numpy by the form's certify function (never trust a status,
   :mod:`gain_synthesis.certify`); a pass is the result (path ``"min-gamma"``);
3. otherwise the :class:`FallbackPolicy` of the form: max-margin problems at fixed gammas,
   each answer with a positive margin re-checked the same way.

A form supplies only its problem (a :class:`gain_synthesis.problem.Theorem2Problem` built in
either mode) and its certify function; :class:`CertifiedSolver` owns the loop, the compiled
problems (each built once, on first use) and the solve count.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from gain_synthesis.certify import Certificate
from gain_synthesis.problem import SolveOutcome, SolveResult, Theorem2Problem


class HasGamma2(Protocol):
    """The decision variables of a form carry the gamma^2 they were solved at."""

    @property
    def gamma2(self) -> float: ...


Values = TypeVar("Values", bound=HasGamma2)
#: A search point: (lambda2 [s], lambda3, *the form's further search variables).
SearchPoint = tuple[float, ...]


@dataclass(frozen=True)
class FallbackPolicy:
    """What to try when the min-gamma answer fails the numpy re-check, in this order.

    ``gamma_factors``: one max-margin problem at gamma = f x the solver's (uncertified) min gamma
    per factor f, smallest first; ``bracket`` = (low, high, steps): a bisection on log gamma in
    [low, high] x the solver's gamma; ``bisection`` = (gamma_lo, gamma_hi, steps): a bisection on
    log gamma in [gamma_lo, gamma_hi], which needs no solver gamma. The first two need the
    min-gamma answer (a finite positive gamma); a bisection keeps its lowest certified gamma.

    Why a fallback works, and why the factors differ. At the min-gamma optimum the LMIs are
    tight: they hold only to the solver's tolerance, and on these badly scaled data (entries
    O(1/T) beside O(Lambda), strict margins ~1e-7, DESIGN.md section 4) an "optimal" or
    "optimal_inaccurate" answer often fails the numpy re-check although a slightly larger gamma
    is feasible. The max-margin problem at a fixed gamma above it returns an interior point (every
    LMI <= -t I, t maximal), which survives the re-check; the certified gamma is the smallest at
    which those variables pass, at most the fixed gamma. A factor is therefore the most gamma a
    form gives up to get a certificate at that search point, smallest first:

    * :data:`POLYTOPIC_FALLBACK` (1.02, 1.1, 1.5): the scaled vertex LMIs of the whole-box form
      are well conditioned and the solver's gamma is within a few per cent of a certifiable one:
      in the shipped whole-box search 3 of 39 points needed the fallback and all certified at
      1.02, as did the shipped-gain certificate (path "max-margin at 1.02 x solver gamma" in
      ``whole_box_gain_grid.json``). 1.1 and 1.5 have not been needed; they cap the loss.
    * :data:`BAND_FALLBACK` (1.05, 1.3, 2.0): the sampled-loop band LMIs (three small-gain
      channels, the kappa scaling, gammas from 6 to 2000 across the bands) were given coarser
      steps than the polytopic form. Measured on the shipped ``lpv-2dof`` searches (608 points
      over 8 bands): 372 certify at min gamma, 134 at 1.05, none at 1.3 or 2.0, 102 not at all
      (the search moves on from those); every one of the 134 would also certify at 1.02, with a
      1.5-2.9 % lower gamma. So 1.05 is conservative, not needed: it is kept because changing it
      changes the shipped design (a candidate for one factor list with the polytopic form).
    * :data:`GRIDDED_DESIGN_FALLBACK` (bisection on [1, 1e5], 14 steps): on the gridded design
      points the solver's gamma is not trustworthy even as an order of magnitude (Clarabel
      numerical errors, SCS answers violating the LMI, a gamma below the physical lower bound
      sqrt(2) psi / K_min; DESIGN.md section 4), so no multiple of it is a safe start. [1, 1e5]
      holds that lower bound (about 7) and every certified design far inside; 14 halvings of
      log gamma resolve gamma to a factor 1e5^(2^-14) = 1.0007. (Both variants' shipped
      designs in ``default_gain_grid.json`` certified at min gamma.)
    * :data:`GRIDDED_SHIPPED_FALLBACK` (bracket [0.95, 4] x solver gamma, 7 steps, then the
      design bisection): with the gains fixed (Y := K U) the solver's gamma is a usable guess,
      so a bracket around it first (resolution (4 / 0.95)^(2^-7) = 1.011, half the solves of the
      full bisection), the full bisection only if the bracket does not certify or there is no
      solver gamma: in ``default_gain_grid.json`` the rigorous variant's shipped-gain
      certificate is that full bisection (Clarabel failed on its min-gamma problem).

    These are the values each design shipped with; they are kept so that the shipped grids and
    the ``lpv-2dof`` design do not change.
    """

    name: str
    gamma_factors: tuple[float, ...] = ()
    bracket: tuple[float, float, int] | None = None
    bisection: tuple[float, float, int] | None = None

    @property
    def has_fallback(self) -> bool:
        return bool(self.gamma_factors) or self.bracket is not None or self.bisection is not None


NO_FALLBACK = FallbackPolicy("none")
POLYTOPIC_FALLBACK = FallbackPolicy("polytopic", gamma_factors=(1.02, 1.1, 1.5))
BAND_FALLBACK = FallbackPolicy("band", gamma_factors=(1.05, 1.3, 2.0))
GRIDDED_DESIGN_FALLBACK = FallbackPolicy("gridded-design", bisection=(1.0, 1e5, 14))
GRIDDED_SHIPPED_FALLBACK = FallbackPolicy("gridded-shipped", bracket=(0.95, 4.0, 7),
                                          bisection=(1.0, 1e5, 14))
BISECTION_PATH = "fixed-gamma-bisection"


@dataclass(frozen=True)
class CertifiedSolve(Generic[Values]):
    """One certified solve at a search point (``gamma`` = inf if nothing certified).

    ``values``: the certified decision variables (None if not certified); ``certificate``: the
    passing re-check, else the last failing one (None if the solver returned nothing to check);
    ``path``: ``"min-gamma"``, ``"max-margin at f x solver gamma"``, ``"fixed-gamma-bisection"``
    or ``"failed"`` (a fallback ran and nothing certified); ``solver_status``, ``outcome``: of
    the min-gamma solve; ``elapsed_s``: wall time of the whole certified solve.
    """

    point: SearchPoint
    gamma: float
    values: Values | None
    certificate: Certificate | None
    path: str
    solver_status: str
    outcome: SolveOutcome
    elapsed_s: float

    @property
    def lambda2_s(self) -> float:
        return self.point[0]

    @property
    def lambda3(self) -> float:
        return self.point[1]

    @property
    def ok(self) -> bool:
        return self.values is not None and self.certificate is not None and self.certificate.ok


class CertifiedSolver(Generic[Values]):
    """Certified solves of one form of LMI (19) at any search point (module docstring).

    Parameters
    ----------
    build:
        ``build(fixed_gamma)`` -> the form's problem, min-gamma (False) or max-margin (True).
    certify:
        ``certify(values, point)`` -> the numpy :class:`~gain_synthesis.certify.Certificate` of
        the solver's variables at the search point.
    policy:
        The form's :class:`FallbackPolicy` (a solve may pass another one).
    """

    def __init__(self, build: Callable[[bool], Theorem2Problem[Values, Any]],
                 certify: Callable[[Values, SearchPoint], Certificate],
                 policy: FallbackPolicy) -> None:
        self._build, self._certify, self.policy = build, certify, policy
        self._problems: dict[bool, Theorem2Problem[Values, Any]] = {}
        self.n_solves = 0

    def problem(self, fixed_gamma: bool = False) -> Theorem2Problem[Values, Any]:
        """The compiled min-gamma (False) or max-margin (True) problem, built on first use."""
        if fixed_gamma not in self._problems:
            self._problems[fixed_gamma] = self._build(fixed_gamma)
        return self._problems[fixed_gamma]

    def _solve(self, point: SearchPoint, gamma2: float | None = None) -> SolveResult[Values]:
        self.n_solves += 1
        return self.problem(gamma2 is not None).solve(point[0], point[1], gamma2,
                                                      extra=tuple(point[2:]))

    def _max_margin(self, point: SearchPoint, gamma2: float
                    ) -> tuple[Values | None, Certificate | None]:
        """Max-margin solve at gamma^2; its variables and their re-check if the margin is > 0."""
        r = self._solve(point, gamma2)
        if r.values is None or not r.margin > 0:
            return None, None
        return r.values, self._certify(r.values, point)

    def bisect(self, point: SearchPoint, gamma_lo: float, gamma_hi: float, steps: int
               ) -> tuple[Values | None, Certificate | None]:
        """Bisection on log gamma of the max-margin problem in [gamma_lo, gamma_hi]: the variables
        and certificate of the lowest certified gamma (None, last failing check if none)."""
        lo, hi = math.log(gamma_lo), math.log(gamma_hi)
        best: tuple[Values | None, Certificate | None] = (None, None)
        last: Certificate | None = None
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            g = math.exp(mid)
            values, c = self._max_margin(point, g * g)
            if c is not None and c.ok:
                hi = mid
                if best[1] is None or c.gamma < best[1].gamma:
                    best = (values, c)
            else:
                lo = mid
                last = c if c is not None else last
        return best if best[1] is not None else (None, last)

    def solve(self, point: SearchPoint, policy: FallbackPolicy | None = None
              ) -> CertifiedSolve[Values]:
        """Certified solve at ``point`` (lambda2 [s], lambda3, *extra) under ``policy`` (default:
        the solver's)."""
        pol = policy or self.policy
        t0 = time.perf_counter()
        point = tuple(float(v) for v in point)
        r = self._solve(point)

        def done(values: Values | None, cert: Certificate | None, path: str
                 ) -> CertifiedSolve[Values]:
            ok = values is not None and cert is not None and cert.ok
            return CertifiedSolve(point, cert.gamma if ok and cert is not None else math.inf,
                                  values if ok else None, cert, path, r.status, r.outcome,
                                  time.perf_counter() - t0)

        last: Certificate | None = None
        if r.values is not None:
            last = self._certify(r.values, point)
            if last.ok:
                return done(r.values, last, "min-gamma")
        if not pol.has_fallback or (r.values is None and pol.bisection is None):
            return done(None, last, "min-gamma")
        g2 = math.nan if r.values is None else r.values.gamma2
        if math.isfinite(g2) and g2 > 0:
            for f in pol.gamma_factors:
                values, c = self._max_margin(point, g2 * f * f)
                last = c if c is not None else last
                if c is not None and c.ok:
                    return done(values, c, f"max-margin at {f} x solver gamma")
            if pol.bracket is not None:
                lo_f, hi_f, steps = pol.bracket
                g0 = math.sqrt(g2)
                values, c = self.bisect(point, lo_f * g0, hi_f * g0, steps)
                last = c if c is not None else last
                if c is not None and c.ok:
                    return done(values, c, BISECTION_PATH)
        if pol.bisection is not None:
            values, c = self.bisect(point, *pol.bisection)
            last = c if c is not None else last
            if c is not None and c.ok:
                return done(values, c, BISECTION_PATH)
        return done(None, last, "failed")
