"""The one certified solve: min-gamma, numpy re-check, and each fallback policy as documented.

The problem is the real sampled-loop band LMI (small and fast); the certify function is the real
numpy re-check, except that the min-gamma answer is rejected, so that every fallback path runs
whatever the solver's accuracy on this machine.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import pytest

from gain_synthesis.band_design import (
    BandProblem,
    BandSetup,
    BandSpec,
    BandValues,
    Weights,
    band_solver,
    certify_band,
)
from gain_synthesis.certified import (
    BAND_FALLBACK,
    NO_FALLBACK,
    CertifiedSolver,
    FallbackPolicy,
    SearchPoint,
)
from gain_synthesis.certify import Certificate, CertOutcome

warnings.filterwarnings("ignore", message="Solution may be inaccurate")

BAND = BandSpec("t", (0.0, 10.0), (0.0, 12.0), (0.97, 1.04), (1 / 400, 1 / 100), 3.6e-6,
                nu_tau=0.12, weights=Weights())
POINT = (35.088212858554385, 0.0, 1.0)  # (lambda2 [s], lambda3, kappa): certified at min gamma


def _solver(policy: FallbackPolicy, reject_min_gamma: bool = True
            ) -> tuple[CertifiedSolver[BandValues], list[float]]:
    """A band solver whose certify function records the gamma^2 of each answer it checks and
    rejects the first one (the min-gamma answer)."""
    setup = BandSetup(BAND)
    checked: list[float] = []

    def certify(v: BandValues, point: SearchPoint) -> Certificate:
        checked.append(v.gamma2)
        c = certify_band(BAND, v, point)
        if reject_min_gamma and len(checked) == 1:
            return replace(c, outcome=CertOutcome.LMI_VIOLATED, gamma=math.inf)
        return c

    return CertifiedSolver(lambda fixed: BandProblem(setup, None, fixed), certify, policy), checked


def test_min_gamma_answer_that_passes_is_the_result() -> None:
    solver, checked = _solver(BAND_FALLBACK, reject_min_gamma=False)
    r = solver.solve(POINT)
    assert r.ok and r.path == "min-gamma" and solver.n_solves == 1 and len(checked) == 1
    # the certified gamma is the smallest passing one for those variables: at most the solver's
    assert r.gamma <= math.sqrt(checked[0]) * (1 + 1e-9)
    assert certify_band(BAND, r.values, POINT).gamma == r.gamma  # type: ignore[arg-type]


@pytest.mark.slow
def test_factor_policy_takes_the_first_factor_that_certifies() -> None:
    """Factors are tried smallest first; 0.5 x the solver's gamma is below the optimum (the
    max-margin problem has no positive margin there), 1.05 x certifies."""
    solver, checked = _solver(FallbackPolicy("t", gamma_factors=(0.5, 1.05, 2.0)))
    r = solver.solve(POINT)
    g_solver = math.sqrt(checked[0])
    assert r.ok and r.path == "max-margin at 1.05 x solver gamma"
    assert solver.n_solves == 3  # min gamma, 0.5 (no margin, not checked), 1.05
    assert len(checked) == 2
    assert checked[1] == pytest.approx(1.05**2 * checked[0], rel=1e-12)
    assert r.gamma <= 1.05 * g_solver * (1 + 1e-9)
    assert r.gamma >= 0.999 * g_solver  # not below the min-gamma optimum


@pytest.mark.slow
def test_bisection_and_bracket_policies() -> None:
    solver, checked = _solver(FallbackPolicy("b", bisection=(1.0, 1e4, 10)))
    r = solver.solve(POINT)
    g_solver = math.sqrt(checked[0])
    assert r.ok and r.path == "fixed-gamma-bisection" and solver.n_solves == 11
    # 10 halvings of log gamma on [1, 1e4]: within 1e4^(1/1024) of the feasibility edge
    assert 0.999 * g_solver <= r.gamma <= g_solver * 1e4 ** (1 / 1024) * 1.001
    solver, checked = _solver(FallbackPolicy("br", bracket=(0.95, 4.0, 7)))
    r = solver.solve(POINT)
    assert r.ok and r.path == "fixed-gamma-bisection" and solver.n_solves == 8
    assert r.gamma <= math.sqrt(checked[0]) * (4.0 / 0.95) ** (1 / 128) * 1.001


@pytest.mark.slow
def test_no_fallback_returns_the_failing_check() -> None:
    solver, _ = _solver(NO_FALLBACK)
    r = solver.solve(POINT)
    assert not r.ok and math.isinf(r.gamma) and r.values is None and r.path == "min-gamma"
    assert r.certificate is not None and not r.certificate.ok and solver.n_solves == 1


@pytest.mark.slow
def test_a_solver_failure_gets_no_relative_fallback() -> None:
    """Without a min-gamma answer there is no solver gamma to scale: the factor policy stops."""
    solver = band_solver(BAND)
    r = solver.solve((3.0, 0.0, 0.1))  # infeasible at kappa = 0.1 for this small lambda2
    assert r.values is None and math.isinf(r.gamma) and r.certificate is None
    assert r.path == "min-gamma" and solver.n_solves == 1


def test_compiled_problems_are_built_once() -> None:
    solver = band_solver(BAND)
    p0 = solver.problem(False)
    solver.solve(POINT)
    solver.solve((POINT[0], 0.25, 1.0))
    assert solver.problem(False) is p0 and solver.n_solves >= 2
