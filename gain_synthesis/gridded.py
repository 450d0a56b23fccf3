"""Theorem 2 on a design grid: the LMI family (setup), its cvxpy problem and its numpy re-check.

Variants (DESIGN.md section 4):

* ``paper``: P~, S~, U, Y parameter dependent (Remark 1), as printed;
* ``rigorous``: U and S~ constant (the congruence step and the X^-1 u_1 substitution need them
  constant), P~ and Y parameter dependent.

All LMIs are written in scaled time and state (:mod:`gain_synthesis.model`); lambda2 (a time) and
lambda3 are cvxpy Parameters of the base :class:`gain_synthesis.problem.Theorem2Problem`, so the
problem is DPP and compiles once. LMI (19) is imposed at every design point and rate vertex
(dP~/dt at the 2^k vertices of the rate box, k = number of parameters P~ depends on).

Sampled implementation: the LMI alone drives the gain on the filter state u to large negative
values (a filter pole near -Omega |k_u|, harmless in continuous time), which makes the 1 s sampled
loop of the controller unstable (the ZOH filter pole is about k_u). Forcing k_u = 0 through a block
diagonal U makes (19) infeasible, so :mod:`gain_synthesis.gridded_design` maps the design gain to
its quasi-static equivalent with k_u = 0 and certifies *that* gain with ``fixed_gains``.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from gain_synthesis.certified import GRIDDED_DESIGN_FALLBACK, CertifiedSolver, FallbackPolicy
from gain_synthesis.certify import Certificate, certify
from gain_synthesis.lmi import assemble_numpy, fill_lower, lmi19_blocks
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
from gain_synthesis.problem import Theorem2Problem

n = N_STATE
Rho = tuple[float, ...]


class Variant(enum.Enum):
    PAPER = "paper"
    RIGOROUS = "rigorous"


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


def _lmi19_at_points(setup: Theorem2Setup, coefs: dict[str, dict[str, Any]], Q: Any, R: Any,
                     gamma2: Any, lam2: Any, lam3: Any, rhos: Iterable[Rho],
                     gains: dict[Rho, np.ndarray] | None
                     ) -> Iterator[tuple[Any, Any, list[list[list[Any]]]]]:
    """Per point rho: (P~(rho), S~(rho), the blocks of LMI (19) at every rate vertex).

    ``coefs`` holds the Remark 1 coefficients of P~, S~, U, Y (cvxpy variables or numpy arrays);
    ``gains`` maps rho -> scaled gain K_s and then Y := K_s U(rho) (Theorem 1 with the closed
    loop substituted, slack structure V2 = lambda2 V, V3 = lambda3 V of the proof of Theorem 2).
    """
    deps = setup.var_deps()
    for rho in rhos:
        s = setup.grid.normalize(tuple(rho))
        m = setup.scaled_matrices(tuple(rho))
        P = eval_param(coefs["P"], deps["P"], s)
        S = eval_param(coefs["S"], deps["S"], s)
        U = eval_param(coefs["U"], deps["U"], s)
        Y = eval_param(coefs["Y"], deps["Y"], s)
        if gains is not None:
            Y = np.asarray(gains[tuple(rho)]).reshape(1, n) @ U
        blocks = [lmi19_blocks(m, P, eval_deriv(coefs["P"], deps["P"], s, sd), S, Q, R, U, Y,
                               gamma2, lam2, lam3, setup.tau_n, setup.mu, setup.F)
                  for sd in setup.vertices()]
        yield P, S, blocks


class GriddedProblem(Theorem2Problem[VariableValues, Theorem2Setup]):
    """LMI (19) at every design point and rate vertex of ``setup``.

    Parameters
    ----------
    setup:
        The LMI family.
    fixed_gamma:
        Max-margin feasibility at a fixed gamma^2 (see :class:`Theorem2Problem`).
    fixed_gains:
        rho -> scaled gain K_s at every design point: analysis of given gains (Theorem 1 with the
        closed loop substituted, slack structure V2 = lambda2 V, V3 = lambda3 V of the proof of
        Theorem 2): Y := K_s U, linear in U.
    """

    def __init__(self, setup: Theorem2Setup, fixed_gamma: bool = False,
                 fixed_gains: dict[Rho, np.ndarray] | None = None) -> None:
        self.fixed_gains = fixed_gains
        super().__init__(setup, fixed_gamma)

    def _declare_variables(self) -> None:
        deps = self.setup.var_deps()
        self.vars: dict[str, dict[str, cp.Variable]] = {}
        shapes = {"P": ((n, n), True), "S": ((n, n), True), "U": ((n, n), False),
                  "Y": ((1, n), False)}
        for name, (shape, sym) in shapes.items():
            self.vars[name] = {k: cp.Variable(shape, symmetric=sym, name=f"{name}_{k}")
                               for k in coef_keys(deps[name])}
        self.Q = cp.Variable((n, n), symmetric=True, name="Q")
        self.R = cp.Variable((n, n), symmetric=True, name="R")

    def _constraints(self, gamma2: Any, margin: Any) -> list[cp.Constraint]:
        setup = self.setup
        rhos = [rho for _i, rho, _s in setup.points()]
        cons: list[cp.Constraint] = []
        s_added = False
        for P, S, blocks in _lmi19_at_points(setup, self.vars, self.Q, self.R, gamma2, self.lam2,
                                             self.lam3, rhos, self.fixed_gains):
            for b in blocks:
                M = cp.bmat(fill_lower(b))
                cons.append(0.5 * (M + M.T) << -margin * np.eye(M.shape[0]))
            cons.append(P >> margin * np.eye(n))
            if setup.var_deps()["S"] or not s_added:
                cons.append(S >> margin * np.eye(n))
                s_added = True
        cons += [self.Q >> margin * np.eye(n), self.R >> margin * np.eye(n)]
        return cons

    @property
    def n_lmis(self) -> int:
        return len(self.setup.points()) * len(self.setup.vertices())

    def _values(self, gamma2: float) -> VariableValues | None:
        out: dict[str, dict[str, np.ndarray]] = {}
        for name, coefs in self.vars.items():
            out[name] = {}
            for k, v in coefs.items():
                if v.value is None and name == "Y" and self.fixed_gains is not None:
                    out[name][k] = np.zeros(v.shape)  # Y unused: Y := K U
                elif v.value is None:
                    return None
                else:
                    out[name][k] = np.array(v.value, dtype=float)
        if self.Q.value is None or self.R.value is None:
            return None
        return VariableValues(out["P"], out["S"], out["U"], out["Y"], np.array(self.Q.value),
                              np.array(self.R.value), gamma2)


def lmi_matrices(setup: Theorem2Setup, v: VariableValues, gamma2: float, lam2_s: float,
                 lam3: float, points: Iterable[Rho],
                 gain_override: dict[Rho, np.ndarray] | None = None) -> list[np.ndarray]:
    """LMI (19) matrices (numpy) at physical points ``rho`` and every rate vertex.

    ``gain_override`` maps rho -> scaled gain K_s; then Y := K_s U(rho) (checks an interpolated
    gain with the same certificate functions P~, S~, U).
    """
    coefs = {"P": v.P, "S": v.S, "U": v.U, "Y": v.Y}
    return [assemble_numpy(b)
            for _P, _S, blocks in _lmi19_at_points(setup, coefs, v.Q, v.R, gamma2,
                                                   lam2_s / setup.scaling.time_scale_s, lam3,
                                                   points, gain_override)
            for b in blocks]


def positive_matrices(setup: Theorem2Setup, v: VariableValues, points: Iterable[Rho]
                      ) -> list[np.ndarray]:
    """Q~, R~ and P~(rho), S~(rho) at physical points ``rho``: all must be positive definite."""
    deps = setup.var_deps()
    out = [v.Q, v.R]
    for rho in points:
        s = setup.grid.normalize(tuple(rho))
        out += [eval_param(v.P, deps["P"], s), eval_param(v.S, deps["S"], s)]
    return out


def certify_on_grid(setup: Theorem2Setup, v: VariableValues, lam2_s: float, lam3: float,
                    points: Iterable[Rho] | None = None,
                    gain_override: dict[Rho, np.ndarray] | None = None,
                    tol: float = 1e-10, bisect_iters: int = 40) -> Certificate:
    """Numpy re-check of LMI (19) at ``points`` (default: the design grid); smallest passing gamma.

    The points must lie in ``setup.grid.box`` (P~, S~, U, Y are evaluated there).
    """
    pts = list(points) if points is not None else [rho for _i, rho, _s in setup.points()]
    return certify(lambda g2: lmi_matrices(setup, v, g2, lam2_s, lam3, pts, gain_override),
                   positive_matrices(setup, v, pts), v.gamma2, n_points=len(pts), tol=tol,
                   bisect_iters=bisect_iters)


def gridded_solver(setup: Theorem2Setup, fixed_gains: dict[Rho, np.ndarray] | None = None,
                   policy: FallbackPolicy = GRIDDED_DESIGN_FALLBACK
                   ) -> CertifiedSolver[VariableValues]:
    """The certified solver of LMI (19) on the design grid of ``setup`` (``fixed_gains``: rho ->
    scaled gain, analysis of given gains, re-checked with those gains)."""
    return CertifiedSolver(
        lambda fixed_gamma: GriddedProblem(setup, fixed_gamma=fixed_gamma, fixed_gains=fixed_gains),
        lambda v, point: certify_on_grid(setup, v, point[0], point[1], gain_override=fixed_gains),
        policy)
