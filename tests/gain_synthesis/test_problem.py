"""The one Theorem 2 problem base: both forms share Parameters, modes, the solve and its result."""

from __future__ import annotations

import math
import warnings

import cvxpy as cp
import numpy as np
import pytest

from gain_synthesis.config import load_config
from gain_synthesis.gridded import GriddedProblem, Variant
from gain_synthesis.model import physical_gamma_lower_bound
from gain_synthesis.polytopic import PolytopicProblem, theta_region
from gain_synthesis.problem import SolveOutcome, SolveResult, Theorem2Problem, solve_outcome

warnings.filterwarnings("ignore", message="Solution may be inaccurate")

LAMBDAS = (97.98, 0.5625)  # certified for both forms under the default config


def _problem(form: str, fixed_gamma: bool = False) -> Theorem2Problem:  # type: ignore[type-arg]
    cfg = load_config().with_overrides(**{"grid_points.K": 1, "grid_points.T": 1})
    setup = cfg.setup(Variant.RIGOROUS)
    if form == "gridded":
        return GriddedProblem(setup, fixed_gamma=fixed_gamma)
    return PolytopicProblem(setup, theta_region(cfg.box, setup.rate_bounds),
                            fixed_gamma=fixed_gamma)


@pytest.mark.parametrize("form", ["gridded", "polytopic"])
def test_both_forms_are_dpp_in_both_modes(form: str) -> None:
    for fixed_gamma in (False, True):
        pr = _problem(form, fixed_gamma)
        assert isinstance(pr, Theorem2Problem) and pr.is_dpp()
        names = {p.name() for p in pr.problem.parameters()}
        assert {"lambda2_scaled", "lambda3"} <= names
        assert ("gamma2_scaled" in names) is fixed_gamma


@pytest.mark.slow
@pytest.mark.parametrize("form", ["gridded", "polytopic"])
def test_fixed_gamma_margin_is_positive_above_and_not_below_the_physical_bound(form: str) -> None:
    """Max-margin mode: a positive margin at twice the min-gamma answer; none below the DC
    lower bound sqrt(2) psi / K_min, which no certificate can beat (independent of the LMI)."""
    r = _problem(form).solve(*LAMBDAS)
    assert isinstance(r, SolveResult) and r.values is not None and math.isnan(r.margin)
    assert (r.lambda2_s, r.lambda3) == LAMBDAS
    mm = _problem(form, fixed_gamma=True)
    above = mm.solve(*LAMBDAS, gamma2=4.0 * r.values.gamma2)
    assert above.margin > 0 and above.values is not None
    assert above.values.gamma2 == pytest.approx(4.0 * r.values.gamma2)
    bound = physical_gamma_lower_bound(1.0, 0.2)
    below = mm.solve(*LAMBDAS, gamma2=(0.5 * bound) ** 2)
    assert not below.margin > 0


def test_fixed_gamma_needs_gamma2() -> None:
    with pytest.raises(ValueError, match="gamma2"):
        _problem("polytopic", fixed_gamma=True).solve(*LAMBDAS)


def test_solver_error_is_an_outcome_not_an_exception(monkeypatch: pytest.MonkeyPatch) -> None:
    pr = _problem("polytopic")

    def fail(*_args: object, **_kw: object) -> None:
        raise cp.error.SolverError("boom")

    monkeypatch.setattr(pr.problem, "solve", fail)
    r = pr.solve(*LAMBDAS)
    assert r.outcome is SolveOutcome.SOLVER_ERROR and r.status == "solver_error: boom"
    assert r.values is None and r.solve_time_s >= 0


def test_status_mapping() -> None:
    assert solve_outcome(cp.OPTIMAL) is SolveOutcome.OPTIMAL
    assert solve_outcome(cp.OPTIMAL_INACCURATE) is SolveOutcome.INACCURATE
    for s in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        assert solve_outcome(s) is SolveOutcome.INFEASIBLE
    assert solve_outcome(None) is SolveOutcome.OTHER
    assert np.isfinite(physical_gamma_lower_bound(1.0, 0.2))
