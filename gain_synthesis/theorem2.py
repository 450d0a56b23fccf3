"""Gridded Theorem 2 synthesis (LMI (19)) with cvxpy, compiled once and re-solved over lambdas.

Variants (DESIGN.md section 4):

* ``paper``: P~, S~, U, Y parameter dependent (Remark 1), as printed;
* ``rigorous``: U and S~ constant (the congruence step and the X^-1 u_1 substitution need them
  constant), P~ and Y parameter dependent.

All LMIs are written in scaled time and state (:mod:`gain_synthesis.model`); lambda2 (a time) and
lambda3 are cvxpy Parameters, so the problem is DPP and compiles once.

Sampled implementation: the LMI alone drives the gain on the filter state u to large negative
values (a filter pole near -Omega |k_u|, harmless in continuous time), which makes the 1 s sampled
loop of the controller unstable (the ZOH filter pole is about k_u). Forcing k_u = 0 through a block
diagonal U makes (19) infeasible, so :mod:`gain_synthesis.synthesize` maps the design gain to its
quasi-static equivalent with k_u = 0 and certifies *that* gain with ``fixed_gains`` (analysis).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from gain_synthesis.lmi import fill_lower, lmi19_blocks
from gain_synthesis.model import (
    N_STATE,
    DesignMatrices,
    ModelConstants,
    Scaling,
    delay_rate_factor,
    design_matrices,
    scale_matrices,
    scaled_rates,
)
from gain_synthesis.paramdep import (
    DesignGrid,
    coef_keys,
    eval_deriv,
    eval_param,
    rate_vertices,
)

n = N_STATE


class Variant(enum.Enum):
    PAPER = "paper"
    RIGOROUS = "rigorous"


class SolveOutcome(enum.Enum):
    """What the solver said (never trusted alone; see :mod:`gain_synthesis.certify`)."""

    OPTIMAL = "optimal"
    INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    SOLVER_ERROR = "solver_error"
    OTHER = "other"


@dataclass(frozen=True)
class Theorem2Setup:
    """Everything that defines the LMI family (all in physical units, time in seconds)."""

    grid: DesignGrid
    constants: ModelConstants
    scaling: Scaling
    variant: Variant
    tau_n_s: float = 35.0
    mu_s: float = 35.0
    nu_tau: float | None = 0.5
    rate_bounds: tuple[float, float, float] = (2e-4, 0.06, 0.5)
    tau_dependence: bool = False
    margin: float = 1e-7
    solver: str = "CLARABEL"

    @property
    def deps(self) -> tuple[int, ...]:
        return (0, 1, 2) if self.tau_dependence else (0, 1)

    def var_deps(self) -> dict[str, tuple[int, ...]]:
        d = self.deps
        if self.variant is Variant.PAPER:
            return {"P": d, "S": d, "U": d, "Y": d}
        return {"P": d, "S": (), "U": (), "Y": d}

    def scaled_matrices(self, rho: tuple[float, ...]) -> DesignMatrices:
        return scale_matrices(design_matrices(rho[0], rho[1], self.constants), self.scaling)

    @property
    def tau_n(self) -> float:
        return self.tau_n_s / self.scaling.time_scale_s

    @property
    def mu(self) -> float:
        return self.mu_s / self.scaling.time_scale_s

    @property
    def F(self) -> float:
        return delay_rate_factor(self.nu_tau)

    def points(self) -> list[tuple[tuple[int, ...], tuple[float, ...], tuple[float, ...]]]:
        """(index, rho, s) of every design point."""
        return [(idx, rho, self.grid.normalize(rho)) for idx, rho in self.grid.nodes()]

    def vertices(self) -> list[tuple[float, ...]]:
        """Normalized-rate vertices for dP~/dt (2^(#parameters P depends on))."""
        rates = scaled_rates(self.rate_bounds, self.scaling)
        return rate_vertices(self.var_deps()["P"], rates, self.grid.half_range)


@dataclass(frozen=True)
class VariableValues:
    """Solver values of the decision variables (scaled coordinates), coefficient dicts."""

    P: dict[str, np.ndarray]
    S: dict[str, np.ndarray]
    U: dict[str, np.ndarray]
    Y: dict[str, np.ndarray]
    Q: np.ndarray
    R: np.ndarray
    gamma2: float


@dataclass(frozen=True)
class SolveResult:
    outcome: SolveOutcome
    status: str
    values: VariableValues | None  # None only when the solver returned no point
    solve_time_s: float
    lam2_s: float
    lam3: float
    extra: dict[str, float] = field(default_factory=dict)


def _status_outcome(status: str | None) -> SolveOutcome:
    if status == cp.OPTIMAL:
        return SolveOutcome.OPTIMAL
    if status == cp.OPTIMAL_INACCURATE:
        return SolveOutcome.INACCURATE
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        return SolveOutcome.INFEASIBLE
    return SolveOutcome.OTHER


def _sym_or_full(shape: tuple[int, int], symmetric: bool, name: str) -> cp.Variable:
    return cp.Variable(shape, symmetric=symmetric, name=name)


class Theorem2Problem:
    """LMI (19) on a design grid; built and compiled once, re-solved for new (lambda2, lambda3).

    Parameters
    ----------
    setup:
        The LMI family.
    fixed_gains:
        rho -> scaled gain K_s at every design point: analysis of given gains (Theorem 1 with the
        closed loop substituted, slack structure V2 = lambda2 V, V3 = lambda3 V of the proof of
        Theorem 2): Y := K_s U, linear in U.
    fixed_gamma:
        If True, build the max-margin feasibility problem at a fixed gamma^2 (a Parameter): the
        fallback path of a bisection on gamma (maximize t with LMI(19) <= -t I, P~, S~, Q~, R~ >= t I).
    """

    def __init__(self, setup: Theorem2Setup, fixed_gamma: bool = False,
                 fixed_gains: dict[tuple[float, ...], np.ndarray] | None = None) -> None:
        self.setup = setup
        self.fixed_gains = fixed_gains
        self.fixed_gamma = fixed_gamma
        self.lam2 = cp.Parameter(name="lambda2_scaled", value=1.0)
        self.lam3 = cp.Parameter(name="lambda3", value=0.0)
        deps = setup.var_deps()
        self.vars: dict[str, dict[str, cp.Variable]] = {}
        shapes = {"P": ((n, n), True), "S": ((n, n), True), "U": ((n, n), False),
                  "Y": ((1, n), False)}
        for name, (shape, sym) in shapes.items():
            self.vars[name] = {k: _sym_or_full(shape, sym, f"{name}_{k}") for k in coef_keys(deps[name])}
        self.Q = cp.Variable((n, n), symmetric=True, name="Q")
        self.R = cp.Variable((n, n), symmetric=True, name="R")
        gs = setup.scaling.gamma2_scale
        if fixed_gamma:
            self.g: cp.Parameter | cp.Variable = cp.Parameter(nonneg=True, name="gamma2_scaled",
                                                             value=1.0)
            self.t = cp.Variable(name="margin")
            margin: cp.Expression = self.t
        else:
            self.g = cp.Variable(nonneg=True, name="gamma2_scaled")
            margin = cp.Constant(setup.margin)
        cons: list[cp.Constraint] = []
        s_added = False
        for _idx, rho, s in setup.points():
            m = setup.scaled_matrices(rho)
            P = eval_param(self.vars["P"], deps["P"], s)
            S = eval_param(self.vars["S"], deps["S"], s)
            U = eval_param(self.vars["U"], deps["U"], s)
            Y = eval_param(self.vars["Y"], deps["Y"], s)
            if fixed_gains is not None:
                Y = np.asarray(fixed_gains[tuple(rho)]).reshape(1, n) @ U
            for sd in setup.vertices():
                Pdot = eval_deriv(self.vars["P"], deps["P"], s, sd)
                blocks = lmi19_blocks(m, P, Pdot, S, self.Q, self.R, U, Y, gs * self.g,
                                      self.lam2, self.lam3, setup.tau_n, setup.mu, setup.F)
                M = cp.bmat(fill_lower(blocks))
                k = M.shape[0]
                cons.append(0.5 * (M + M.T) << -margin * np.eye(k))
            cons.append(P >> margin * np.eye(n))
            if deps["S"] or not s_added:
                cons.append(S >> margin * np.eye(n))
                s_added = True
        cons += [self.Q >> margin * np.eye(n), self.R >> margin * np.eye(n)]
        if fixed_gamma:
            cons.append(self.t <= 1.0)
            self.problem = cp.Problem(cp.Maximize(self.t), cons)
        else:
            self.problem = cp.Problem(cp.Minimize(self.g), cons)
        self.n_lmis = len(setup.points()) * len(setup.vertices())
        self.compiled = False

    def is_dpp(self) -> bool:
        return bool(self.problem.is_dcp(dpp=True))  # type: ignore[call-arg]

    def solve(self, lam2_s: float, lam3: float, gamma2: float | None = None,
              **solver_opts: object) -> SolveResult:
        """Solve at (lambda2 [s], lambda3); for the fixed-gamma problem pass ``gamma2``."""
        self.lam2.value = lam2_s / self.setup.scaling.time_scale_s
        self.lam3.value = lam3
        if self.fixed_gamma:
            if gamma2 is None:
                raise ValueError("gamma2: required for the fixed-gamma problem")
            self.g.value = gamma2 / self.setup.scaling.gamma2_scale
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=self.setup.solver, **solver_opts)
            status = str(self.problem.status)
            outcome = _status_outcome(self.problem.status)
        except cp.error.SolverError as exc:
            status, outcome = f"solver_error: {exc}"[:200], SolveOutcome.SOLVER_ERROR
        dt = time.perf_counter() - t0
        self.compiled = True
        values = None
        if outcome in (SolveOutcome.OPTIMAL, SolveOutcome.INACCURATE, SolveOutcome.OTHER):
            values = self._values()
        extra = {}
        if self.fixed_gamma and self.t.value is not None:
            extra["margin"] = float(self.t.value)
        return SolveResult(outcome, status, values, dt, lam2_s, lam3, extra)

    def _values(self) -> VariableValues | None:
        def grab(d: dict[str, cp.Variable]) -> dict[str, np.ndarray] | None:
            out = {}
            for k, v in d.items():
                if v.value is None and self.fixed_gains is not None and d is self.vars["Y"]:
                    out[k] = np.zeros(v.shape)  # Y unused: Y := K U
                    continue
                if v.value is None:
                    return None
                out[k] = np.array(v.value, dtype=float)
            return out

        P, S, U, Y = (grab(self.vars[k]) for k in ("P", "S", "U", "Y"))
        if P is None or S is None or U is None or Y is None or self.Q.value is None \
                or self.R.value is None or self.g.value is None:
            return None
        return VariableValues(P, S, U, Y, np.array(self.Q.value), np.array(self.R.value),
                              float(self.g.value) * self.setup.scaling.gamma2_scale)

