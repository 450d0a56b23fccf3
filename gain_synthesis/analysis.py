"""Theorem 1 analysis: certify gamma for given gains (closed loop substituted into LMI (9)).

For fixed gains K(rho) at the grid nodes the closed loop A_cl = A + B2 K, C1_cl = C1 + D12 K of
(18) is substituted into (9); the LMI is then linear in P, S, Q, R, V1, V2, V3 and gamma^2, with no
lambda search. Decision variables follow Remark 1 (quadratic parameter dependence); with
``constant_S`` (default, needed for the x(t - tau) = x(t - tau_n) + mu X^-1 u_1 step) S is constant.
Every answer is re-checked with numpy; the certified gamma is the smallest gamma that passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from gain_synthesis.certify import (
    CertOutcome,
    max_eig,
    min_eig,
    smallest_passing_gamma2,
    timed_solve,
)
from gain_synthesis.lmi import assemble_numpy, fill_lower, lmi9_blocks
from gain_synthesis.model import N_STATE, ModelConstants, Scaling, gain_from_physical
from gain_synthesis.paramdep import coef_keys, eval_deriv, eval_param
from gain_synthesis.theorem2 import Theorem2Setup

n = N_STATE


@dataclass(frozen=True)
class AnalysisResult:
    """Theorem 1 certificate of a set of gains (gamma refers to the x_e unit of the setup)."""

    outcome: CertOutcome
    gamma: float
    solver_status: str
    solver_gamma: float
    max_lmi_eig: float
    min_pos_eig: float
    n_lmis: int
    solve_time_s: float


def analyze_gains(setup: Theorem2Setup, gains_phys: dict[tuple[float, ...], np.ndarray],
                  constant_S: bool = True, tol: float = 1e-10) -> AnalysisResult:
    """Certify gamma of gains given at every design point ``rho`` of ``setup.grid`` via (9).

    Parameters
    ----------
    setup:
        Design grid, model constants, scaling, delay data and rate bounds (the variant is unused).
    gains_phys:
        rho -> physical gain row [ml/h per mmHg, -, ml/h per mmHg s].
    """
    sc: Scaling = setup.scaling
    c: ModelConstants = setup.constants
    deps = setup.deps
    dS: tuple[int, ...] = () if constant_S else deps
    var = {}
    for name, sym, d in (("P", True, deps), ("S", True, dS), ("V1", False, deps),
                         ("V2", False, deps), ("V3", False, deps)):
        var[name] = (d, {k: cp.Variable((n, n), symmetric=sym, name=f"{name}_{k}")
                         for k in coef_keys(d)})
    Q = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((n, n), symmetric=True)
    g = cp.Variable(nonneg=True)
    eps = setup.margin
    cons: list[cp.Constraint] = [Q >> eps * np.eye(n), R >> eps * np.eye(n)]
    pts = setup.points()
    verts = setup.vertices()

    def at(name: str, s: tuple[float, ...], numeric: dict[str, dict[str, np.ndarray]] | None
           ) -> object:
        d, vv = var[name]
        coefs = numeric[name] if numeric is not None else vv
        return eval_param(coefs, d, s)

    def build(numeric: dict[str, dict[str, np.ndarray]] | None, gamma2: object,
              Qv: object, Rv: object) -> tuple[list[Any], list[Any]]:
        lm: list[Any] = []
        ps: list[Any] = []
        for _idx, rho, s in pts:
            m = setup.scaled_matrices(rho)
            Ks = gain_from_physical(gains_phys[tuple(rho)], sc, c)
            P, S = at("P", s, numeric), at("S", s, numeric)
            V1, V2, V3 = (at(k, s, numeric) for k in ("V1", "V2", "V3"))
            ps += [P, S]
            dP, vP = var["P"]
            coefsP = numeric["P"] if numeric is not None else vP
            for sd in verts:
                Pdot = eval_deriv(coefsP, dP, s, sd)
                lm.append(lmi9_blocks(m, Ks, P, Pdot, S, Qv, Rv, V1, V2, V3, gamma2,
                                      setup.tau_n, setup.mu, setup.F))
        return lm, ps

    lm, ps = build(None, sc.gamma2_scale * g, Q, R)
    for b in lm:
        M = cp.bmat(fill_lower(b))
        cons.append(0.5 * (M + M.T) << -eps * np.eye(M.shape[0]))
    for Pm in ps:
        cons.append(Pm >> eps * np.eye(n))  # type: ignore[operator]
    prob = cp.Problem(cp.Minimize(g), cons)
    status, dt = timed_solve(prob, setup.solver)
    if g.value is None or Q.value is None or R.value is None:
        return AnalysisResult(CertOutcome.LMI_VIOLATED, math.inf, status, math.nan, math.nan,
                              math.nan, len(lm), dt)
    numeric = {name: {k: np.array(v.value) for k, v in vv.items()} for name, (d, vv) in var.items()}
    Qn, Rn = np.array(Q.value), np.array(R.value)
    g_solver = float(g.value) * sc.gamma2_scale

    def worst(g2: float) -> tuple[float, float]:
        lmn, psn = build(numeric, g2, Qn, Rn)
        mats = [assemble_numpy(b) for b in lmn]  # type: ignore[arg-type]
        return max_eig(mats), min_eig([np.asarray(p) for p in psn] + [Qn, Rn])

    e_hi, pmin = worst(max(g_solver, 1e-6))
    if pmin <= tol:
        return AnalysisResult(CertOutcome.NOT_POSITIVE, math.inf, status, math.sqrt(g_solver),
                              e_hi, pmin, len(lm), dt)
    hi = smallest_passing_gamma2(lambda g2: worst(g2)[0], max(g_solver, 1e-6), tol)
    if hi is None:
        return AnalysisResult(CertOutcome.LMI_VIOLATED, math.inf, status, math.sqrt(g_solver),
                              e_hi, pmin, len(lm), dt)
    e, _ = worst(hi)
    return AnalysisResult(CertOutcome.CERTIFIED, math.sqrt(hi), status, math.sqrt(g_solver), e,
                          pmin, len(lm), dt)
