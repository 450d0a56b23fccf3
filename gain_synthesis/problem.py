"""The one cvxpy problem base of Theorem 2 (LMI (19)): Parameters, fixed-gamma mode, timed solve.

dkpy's ``ControllerSynthesis`` pattern: :class:`Theorem2Problem` is abstract, and each form of the
LMI family is a subclass that only declares its decision variables, builds its constraints and
says how to read the variable values back:

* :class:`gain_synthesis.gridded.GriddedProblem`: (19) at the nodes of a design grid;
* :class:`gain_synthesis.polytopic.PolytopicProblem`: (19) at the vertices of the theta polytope;
* :class:`gain_synthesis.band_design.BandProblem`: the ``lpv-2dof`` sampled-loop form of (19) at
  the vertices of one delay band (it adds the integrator-channel scaling Parameters).

The base owns what every form shares:

* lambda2 (scaled time) and lambda3 of (19) are cvxpy Parameters, so the problem is DPP and
  compiles once; :meth:`Theorem2Problem.solve` only updates their values;
* further search variables of a form (the band form's kappa) are set by
  :meth:`Theorem2Problem._set_search_variables` from the ``extra`` coordinates of a solve;
* the two modes: minimize gamma^2 (a Variable, every LMI strict by the configured margin), or, with
  ``fixed_gamma``, maximize the margin t at a given gamma^2 (a Parameter): LMI (19) <= -t I and
  P~, S~, Q~, R~ >= t I, t <= 1 (the fallback of a bisection on gamma);
* the timed solve: the solver status becomes a :class:`SolveOutcome`, a solver error is caught and
  becomes an outcome too, and the answer is one :class:`SolveResult`. A status is never trusted
  alone: :mod:`gain_synthesis.certify` re-checks every answer with numpy, and
  :class:`gain_synthesis.certified.CertifiedSolver` is the one loop of solve, re-check and
  fallback every form uses.
"""

from __future__ import annotations

import abc
import enum
import math
import time
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import cvxpy as cp

from gain_synthesis.model import Scaling


class ProblemSetup(Protocol):
    """What the base reads from a form's setup: the scaling, the strict margin, the solver."""

    @property
    def scaling(self) -> Scaling: ...

    @property
    def margin(self) -> float: ...

    @property
    def solver(self) -> str: ...


class SolveOutcome(enum.Enum):
    """What the solver said (never trusted alone; see :mod:`gain_synthesis.certify`)."""

    OPTIMAL = "optimal"
    INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    SOLVER_ERROR = "solver_error"
    OTHER = "other"


def solve_outcome(status: str | None) -> SolveOutcome:
    """The :class:`SolveOutcome` of a cvxpy status string."""
    if status == cp.OPTIMAL:
        return SolveOutcome.OPTIMAL
    if status == cp.OPTIMAL_INACCURATE:
        return SolveOutcome.INACCURATE
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        return SolveOutcome.INFEASIBLE
    return SolveOutcome.OTHER


Values = TypeVar("Values")
Setup = TypeVar("Setup", bound=ProblemSetup)


@dataclass(frozen=True)
class SolveResult(Generic[Values]):
    """One solve of a :class:`Theorem2Problem` at (lambda2 [s], lambda3).

    ``values`` are the decision variables in scaled coordinates (their type depends on the form),
    ``None`` when the solver returned no point; ``margin`` is the optimal t of the fixed-gamma
    problem (NaN for the min-gamma problem).
    """

    outcome: SolveOutcome
    status: str
    values: Values | None
    solve_time_s: float
    lambda2_s: float
    lambda3: float
    margin: float = math.nan


class Theorem2Problem(abc.ABC, Generic[Values, Setup]):
    """LMI (19) as a cvxpy problem, built and compiled once, re-solved for new (lambda2, lambda3).

    Parameters
    ----------
    setup:
        The LMI family: scaling, delay data, margin and solver (a :class:`ProblemSetup`, e.g.
        :class:`gain_synthesis.gridded.Theorem2Setup`).
    fixed_gamma:
        If True, the max-margin feasibility problem at a fixed gamma^2 (a Parameter) instead of
        the min-gamma problem.

    A subclass sets its own attributes, then calls ``super().__init__``, which calls
    :meth:`_declare_variables`, creates the Parameters and gamma^2, and calls :meth:`_constraints`.
    """

    def __init__(self, setup: Setup, fixed_gamma: bool = False) -> None:
        self.setup = setup
        self.fixed_gamma = fixed_gamma
        self.lam2 = cp.Parameter(name="lambda2_scaled", value=1.0)
        self.lam3 = cp.Parameter(name="lambda3", value=0.0)
        self._declare_variables()
        self.g: cp.Parameter | cp.Variable
        self.t: cp.Variable | None = None
        margin: Any
        if fixed_gamma:
            self.g = cp.Parameter(nonneg=True, name="gamma2_scaled", value=1.0)
            self.t = cp.Variable(name="margin")
            margin = self.t
        else:
            self.g = cp.Variable(nonneg=True, name="gamma2_scaled")
            margin = setup.margin
        cons = self._constraints(setup.scaling.gamma2_scale * self.g, margin)
        if self.t is not None:
            cons.append(self.t <= 1.0)
            self.problem = cp.Problem(cp.Maximize(self.t), cons)
        else:
            self.problem = cp.Problem(cp.Minimize(self.g), cons)

    @abc.abstractmethod
    def _declare_variables(self) -> None:
        """Create the decision variables P~, S~, U, Y, Q~, R~ of this form."""

    @abc.abstractmethod
    def _constraints(self, gamma2: Any, margin: Any) -> list[cp.Constraint]:
        """LMI (19) and the positivity constraints, each strict by ``margin`` (float or t).

        ``gamma2`` is the gamma^2 expression of (19), block (5,5); ``self.lam2`` and
        ``self.lam3`` are the lambda Parameters.
        """

    @abc.abstractmethod
    def _values(self, gamma2: float) -> Values | None:
        """The solver's variable values (``None`` if any is missing); ``gamma2`` is physical."""

    @property
    @abc.abstractmethod
    def n_lmis(self) -> int:
        """Number of LMI (19) instances in the problem."""

    def is_dpp(self) -> bool:
        return bool(self.problem.is_dcp(dpp=True))  # type: ignore[call-arg]

    def _set_search_variables(self, lambda2_scaled: float, lambda3: float,
                              extra: tuple[float, ...]) -> None:
        """Set the Parameters of the search variables beyond (lambda2, lambda3), if the form has
        any (``extra``, in the order of its search axes); the base form has none."""
        if extra:
            raise ValueError(f"extra: {type(self).__name__} has no search variables beyond "
                             f"lambda2 and lambda3, got {extra!r}")

    def solve(self, lambda2_s: float, lambda3: float, gamma2: float | None = None,
              extra: tuple[float, ...] = (), **solver_opts: object) -> SolveResult[Values]:
        """Solve at (lambda2 [s], lambda3, *extra); the fixed-gamma problem needs ``gamma2``."""
        scaling = self.setup.scaling
        lam2_scaled = lambda2_s / scaling.time_scale_s
        self.lam2.value = lam2_scaled
        self.lam3.value = lambda3
        self._set_search_variables(lam2_scaled, lambda3, tuple(extra))
        if self.fixed_gamma:
            if gamma2 is None:
                raise ValueError("gamma2: required for the fixed-gamma problem")
            self.g.value = gamma2 / scaling.gamma2_scale
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=self.setup.solver, **solver_opts)
            status, outcome = str(self.problem.status), solve_outcome(self.problem.status)
        except cp.error.SolverError as exc:
            status, outcome = f"solver_error: {exc}"[:200], SolveOutcome.SOLVER_ERROR
        dt = time.perf_counter() - t0
        values = None
        if outcome not in (SolveOutcome.INFEASIBLE, SolveOutcome.SOLVER_ERROR) \
                and self.g.value is not None:
            values = self._values(float(self.g.value) * scaling.gamma2_scale)
        margin = math.nan
        if self.t is not None and self.t.value is not None:
            margin = float(self.t.value)
        return SolveResult(outcome, status, values, dt, lambda2_s, lambda3, margin)
