"""End-to-end synthesis: lambda search, final Theorem 2 solve, certificates, verification, file.

Pipeline per variant (DESIGN.md section 4, issue 4):

1. (lambda2, lambda3) search on a coarse design grid (:mod:`gain_synthesis.search`);
2. LMI (19) on the design grid at the best lambdas; numpy re-check; if the solver answer does not
   certify, a fixed-gamma max-margin bisection (fallback path);
3. design gains K = Y U^-1 at the nodes (scaled back to physical units, x_e in mmHg s);
4. implementation gains: the LMI puts a large negative gain on the filter state u (filter pole
   near -Omega |k_u|), which the 1 s sampled controller cannot realize. The shipped gain is the
   quasi-static equivalent with k_u = 0: k' = k Lambda / (Lambda - Omega k_u) on (x, x_e);
5. certificate of the *shipped* gains: LMI (19) with Y := K U (Theorem 1 with the closed loop
   substituted and the slack structure of Theorem 2), numpy re-checked at the design points and
   again on a fine grid with the multilinearly interpolated gains the controller uses;
6. closed-loop verification (:mod:`gain_synthesis.verify`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.certify import Certificate, not_certified
from gain_synthesis.config import SynthesisConfig
from gain_synthesis.gridded import (
    GriddedProblem,
    Theorem2Setup,
    VariableValues,
    Variant,
    certify_on_grid,
)
from gain_synthesis.model import gain_from_physical, gain_to_physical
from gain_synthesis.paramdep import eval_param, make_grid
from gain_synthesis.problem import SolveOutcome
from gain_synthesis.search import SearchResult
from gain_synthesis.verify import closed_loop as cl_matrices
from gain_synthesis.verify import hinf_frozen, rightmost_root, sampled_spectral_radius
from lpv_controller_node.gain_grid import GainGrid

Rho = tuple[float, ...]


@dataclass(frozen=True)
class DesignResult:
    """Theorem 2 result on the design grid at given lambdas."""

    variant: str
    lambda2_s: float
    lambda3: float
    certificate: Certificate
    solver_status: str
    path: str  # "min-gamma" or "fixed-gamma-bisection"
    design_gains: dict[Rho, np.ndarray]
    solve_time_s: float


def solve_design(setup: Theorem2Setup, lam2: float, lam3: float, fallback: bool = True,
                 problem: GriddedProblem | None = None) -> DesignResult:
    """Min-gamma solve of (19); fall back to the fixed-gamma bisection if it does not certify.

    Pass a compiled ``problem`` (same setup) to re-solve without recompiling.
    """
    t0 = time.perf_counter()
    pr = problem if problem is not None else GriddedProblem(setup)
    r = pr.solve(lam2, lam3)
    path = "min-gamma"
    cert = None
    values = r.values
    if values is not None and r.outcome is not SolveOutcome.INFEASIBLE:
        cert = certify_on_grid(setup, values, lam2, lam3)
    if (cert is None or not cert.ok) and fallback:
        path = "fixed-gamma-bisection"
        values, cert = bisect_fixed_gamma(setup, lam2, lam3)
    dt = time.perf_counter() - t0
    gains: dict[Rho, np.ndarray] = {}
    if values is not None and cert is not None and cert.ok:
        deps = setup.var_deps()
        for _i, rho, s in setup.points():
            U = eval_param(values.U, deps["U"], s)
            Y = eval_param(values.Y, deps["Y"], s)
            gains[rho] = gain_to_physical(Y @ np.linalg.inv(U), setup.scaling, setup.constants)
    if cert is None:
        cert = not_certified(len(setup.points()))
    return DesignResult(setup.variant.value, lam2, lam3, cert, r.status[:80], path, gains, dt)


def bisect_fixed_gamma(setup: Theorem2Setup, lam2: float, lam3: float,
                       gamma_lo: float = 1.0, gamma_hi: float = 1e5, iters: int = 14,
                       fixed_gains: dict[Rho, np.ndarray] | None = None
                       ) -> tuple[VariableValues | None, Certificate]:
    """Fallback: bisection on gamma of the max-margin feasibility problem, numpy-certified."""
    pr = GriddedProblem(setup, fixed_gamma=True, fixed_gains=fixed_gains)
    best_vals: VariableValues | None = None
    best_cert: Certificate | None = None
    lo, hi = math.log(gamma_lo), math.log(gamma_hi)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        g = math.exp(mid)
        r = pr.solve(lam2, lam3, gamma2=g * g)
        ok = False
        if r.values is not None and r.margin > 0:
            c = certify_on_grid(setup, r.values, lam2, lam3, gain_override=fixed_gains)
            if c.ok:
                ok = True
                if best_cert is None or c.gamma < best_cert.gamma:
                    best_vals, best_cert = r.values, c
        if ok:
            hi = mid
        else:
            lo = mid
    if best_cert is None:
        best_cert = not_certified(len(setup.points()), gamma_hi**2)
    return best_vals, best_cert


def implementation_gain(K_phys: np.ndarray, Lambda: float, Omega: float) -> np.ndarray:
    """Quasi-static equivalent with k_u = 0: u = Omega (k_x x + k_xe x_e) / (Lambda - Omega k_u)."""
    k = np.asarray(K_phys, dtype=float).reshape(1, 3)
    factor = Lambda / (Lambda - Omega * k[0, 1])
    out = k * factor
    out[0, 1] = 0.0
    return out


def build_gain_grid(cfg: SynthesisConfig, gains: dict[Rho, np.ndarray], setup: Theorem2Setup,
                    certificate: str, design: dict[str, Any], verification: dict[str, Any],
                    provenance: dict[str, Any]) -> GainGrid:
    """Gain grid over (K, T, tau); with tau-independent gains the tau axis is the box edges."""
    axes = setup.grid.axes
    K_ax, T_ax = np.asarray(axes[0]), np.asarray(axes[1])
    tau_box = cfg.box[2]
    tau_ax = np.asarray(axes[2]) if cfg.model.tau_dependence else np.asarray(tau_box)
    G = np.zeros((len(K_ax), len(T_ax), len(tau_ax), 3))
    for i, K in enumerate(K_ax):
        for j, T in enumerate(T_ax):
            for k, tau in enumerate(tau_ax):
                key = (float(K), float(T), float(tau) if cfg.model.tau_dependence
                       else float(axes[2][0]))
                G[i, j, k] = gains[key].reshape(3)
    c = cfg.constants()
    return GainGrid(K_axis_mmhg_h_per_ml=K_ax, T_axis_s=T_ax, tau_axis_s=tau_ax, gains=G,
                    Lambda_per_s=c.Lambda_per_s, Omega_per_s=c.Omega_per_s,
                    certificate=certificate, design=design, verification=verification,
                    provenance=provenance)


def certify_shipped(cfg: SynthesisConfig, setup: Theorem2Setup, gains: dict[Rho, np.ndarray],
                    lam2: float, lam3: float) -> dict[str, Any]:
    """Certificate of given gains at the design points and on a fine grid (interpolated gains)."""
    sc, c = setup.scaling, setup.constants
    scaled = {rho: gain_from_physical(k, sc, c) for rho, k in gains.items()}
    t0 = time.perf_counter()
    pr = GriddedProblem(setup, fixed_gains=scaled)
    r = pr.solve(lam2, lam3)
    out: dict[str, Any] = {"method": "LMI (19) with Y = K U (Theorem 1, closed loop substituted)",
                           "lambda2_s": lam2, "lambda3": lam3, "solver_status": r.status[:80]}
    values = r.values
    cert = None if values is None else certify_on_grid(setup, values, lam2, lam3,
                                                       gain_override=scaled)
    out["path"] = "min-gamma"
    if cert is None or not cert.ok:
        out["path"] = "fixed-gamma-bisection"
        values, cert = None, None
        if r.values is not None and math.isfinite(r.values.gamma2) and r.values.gamma2 > 0:
            # bracket around the solver's (uncertified) gamma first: 7 solves instead of 14
            g0 = math.sqrt(r.values.gamma2)
            values, cert = bisect_fixed_gamma(setup, lam2, lam3, gamma_lo=0.95 * g0,
                                              gamma_hi=4.0 * g0, iters=7, fixed_gains=scaled)
        if cert is None or not cert.ok:
            values, cert = bisect_fixed_gamma(setup, lam2, lam3, fixed_gains=scaled)
    if values is None:
        out.update(design_points={"outcome": "solver_failed", "gamma": "inf"},
                   fine_grid={"outcome": "not_run"})
        return out
    out["design_points"] = _cert_dict(cert)
    nf = cfg.model.verification.fine_grid_points
    fine = make_grid(cfg.box, (nf, nf, 1))
    grid = build_gain_grid(cfg, gains, setup, "none", {}, {}, {})
    pts: list[Rho] = []
    over: dict[Rho, np.ndarray] = {}
    for _i, rho in fine.nodes():
        g = grid.lookup(rho[0], rho[1], setup.grid.axes[2][0]).gain
        key = (rho[0], rho[1], setup.grid.axes[2][0])
        pts.append(key)
        over[key] = gain_from_physical(g, sc, c)
    fc = certify_on_grid(setup, values, lam2, lam3, points=pts, gain_override=over)
    out["fine_grid"] = {**_cert_dict(fc), "points_per_parameter": nf,
                        "note": "interpolated gains; same P~(rho), S~, U(rho) functions"}
    out["time_s"] = time.perf_counter() - t0
    return out


def _cert_dict(c: Certificate) -> dict[str, Any]:
    return {"outcome": c.outcome.value, "gamma": _f(c.gamma), "max_lmi_eig": _f(c.max_lmi_eig),
            "min_pos_eig": _f(c.min_pos_eig), "n_points": c.n_points, "n_lmis": c.n_lmis}


def _f(x: float) -> float | str:
    return float(x) if math.isfinite(x) else str(x)


def closed_loop_checks(cfg: SynthesisConfig, grid: GainGrid, gamma: float) -> dict[str, Any]:
    """Frozen roots (two methods), sampled radius and frozen H-inf norm across box and delays."""
    v = cfg.model.verification
    c = cfg.constants()
    h = cfg.model.implementation.sample_period_s
    (k_lo, k_hi), (t_lo, t_hi), _ = cfg.box
    Ks = sorted(set(np.linspace(k_lo, k_hi, 2 * len(grid.K_axis_mmhg_h_per_ml) - 1).tolist()))
    Ts = sorted(set(np.linspace(t_lo, t_hi, 2 * len(grid.T_axis_s) - 1).tolist()))
    rows = []
    worst_root, worst_rad, worst_hinf, worst_gap = -math.inf, 0.0, 0.0, 0.0
    for K in Ks:
        for T in Ts:
            for tau in v.delays_s:
                g = grid.lookup(K, T, tau).gain
                A0, A1, _, _ = cl_matrices(g, K, T, c)
                rr = rightmost_root(A0, A1, tau, v.chebyshev_nodes)
                rad = sampled_spectral_radius(g, K, T, tau, h, c.Lambda_per_s, c.Omega_per_s)
                hn, wpk = hinf_frozen(g, K, T, tau, c, v.n_freq)
                worst_root = max(worst_root, rr.rightmost_chebyshev_per_s)
                worst_gap = max(worst_gap, abs(rr.rightmost_chebyshev_per_s
                                               - rr.rightmost_newton_per_s))
                worst_rad = max(worst_rad, rad)
                worst_hinf = max(worst_hinf, hn)
                rows.append([K, T, tau, rr.rightmost_chebyshev_per_s, rr.rightmost_newton_per_s,
                             rad, hn, wpk])
    return {
        "points": "K x T at grid nodes and midpoints, delays " + str(list(v.delays_s)),
        "columns": ["K", "T_s", "tau_s", "root_chebyshev_per_s", "root_newton_per_s",
                    "sampled_spectral_radius", "hinf_frozen", "hinf_peak_rad_per_s"],
        "rows": rows,
        "continuous_stable": bool(worst_root < 0),
        "worst_rightmost_root_per_s": worst_root,
        "max_root_method_gap_per_s": worst_gap,
        "sampled_period_s": h,
        "sampled_stable": bool(worst_rad < 1),
        "worst_sampled_spectral_radius": worst_rad,
        "max_frozen_hinf": worst_hinf,
        "gamma_certified": gamma,
        "hinf_below_gamma": bool(worst_hinf <= gamma),
    }


def search_summary(s: SearchResult) -> dict[str, Any]:
    pts = [[p.lambda2_s, p.lambda3, _f(p.gamma)] for p in s.points]
    return {
        "search_grid_points_per_parameter": s.search_grid_points,
        "lambda2_axis_s": list(s.lambda2_axis_s), "lambda3_axis": list(s.lambda3_axis),
        "evaluated": pts,
        "n_feasible": sum(1 for p in s.points if math.isfinite(p.gamma)),
        "n_evaluated": len(s.points),
        "best": {"lambda2_s": s.best.lambda2_s, "lambda3": s.best.lambda3,
                 "gamma_search_grid": _f(s.best.gamma)},
        "paper_point": None if s.paper_point is None else {
            "lambda2_s": s.paper_point.lambda2_s, "lambda3": s.paper_point.lambda3,
            "gamma": _f(s.paper_point.gamma), "solver_status": s.paper_point.solver_status},
        "elapsed_s": s.elapsed_s,
    }


def variant_of(name: str) -> Variant:
    return Variant(name)
