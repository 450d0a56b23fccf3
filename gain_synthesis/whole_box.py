"""Whole-box design: polytopic Theorem 2 (:mod:`gain_synthesis.polytopic`) -> gain-grid file.

Pipeline:

1. (lambda2, lambda3) search (coarse log/linear grid + pattern-search refinement) of the
   polytopic LMI (19) with one constant gain (Y, U constant; P~ affine in theta);
2. design gain K = Y U^-1 and its quasi-static implementation gain (k_u = 0, see
   :func:`gain_synthesis.synthesize.implementation_gain`) if ``reduce_filter_gain``;
3. certificate of the *shipped* gain: the same polytopic LMI with Y := K U, re-searched over the
   lambdas, numpy-checked at all (theta vertex, rate vertex) pairs, which covers the whole box by
   convexity, and spot-checked at random admissible interior points (K, T, K', T');
4. closed-loop checks (frozen roots, 1 s sampled radius, frozen H-inf) and the file, whose gain
   table is the constant gain at every node (exact everywhere under multilinear interpolation).

Every solver answer is re-checked with numpy; an answer that fails the re-check falls back to the
max-margin problem at a slightly larger gamma.
"""

from __future__ import annotations

import datetime as _dt
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.certify import Certificate
from gain_synthesis.config import SynthesisConfig
from gain_synthesis.gridded import Theorem2Setup, Variant
from gain_synthesis.model import gain_from_physical, gain_to_physical, physical_gamma_lower_bound
from gain_synthesis.polytopic import (
    PolytopicProblem,
    PolyValues,
    ThetaRegion,
    certify_on_vertices,
    check_points,
    random_interior_pairs,
    theta_region,
)
from gain_synthesis.problem import SolveOutcome
from gain_synthesis.synthesize import build_gain_grid, closed_loop_checks, implementation_gain
from lpv_controller_node.gain_grid import GainGrid
from map_interfaces.errors import GainGridError

FALLBACK_GAMMA_FACTORS = (1.02, 1.1, 1.5)


@dataclass(frozen=True)
class PolySolve:
    """A numpy-certified polytopic solve at one lambda pair (gamma = inf if not certified)."""

    lam2_s: float
    lam3: float
    gamma: float
    values: PolyValues | None
    certificate: Certificate | None
    path: str
    status: str


class PolySolver:
    """Compiled min-gamma and max-margin problems; certified solve at any (lambda2, lambda3)."""

    def __init__(self, setup: Theorem2Setup, region: ThetaRegion,
                 fixed_gain_scaled: np.ndarray | None = None) -> None:
        self.setup, self.region, self.gain = setup, region, fixed_gain_scaled
        self.min_problem = PolytopicProblem(setup, region, fixed_gain_scaled)
        self._mm: PolytopicProblem | None = None
        self.n_solves = 0

    def _max_margin(self) -> PolytopicProblem:
        if self._mm is None:
            self._mm = PolytopicProblem(self.setup, self.region, self.gain, fixed_gamma=True)
        return self._mm

    def solve(self, lam2_s: float, lam3: float) -> PolySolve:
        r = self.min_problem.solve(lam2_s, lam3)
        self.n_solves += 1
        if r.values is not None:
            c = certify_on_vertices(self.setup, self.region, r.values, lam2_s, lam3,
                                    gain_scaled=self.gain)
            if c.ok:
                return PolySolve(lam2_s, lam3, c.gamma, r.values, c, "min-gamma", r.status)
        if r.values is None or r.outcome is SolveOutcome.INFEASIBLE:
            return PolySolve(lam2_s, lam3, math.inf, None, None, "min-gamma", r.status)
        for f in FALLBACK_GAMMA_FACTORS:
            g2 = r.values.gamma2 * f * f
            rm = self._max_margin().solve(lam2_s, lam3, gamma2=g2)
            self.n_solves += 1
            if rm.values is None or not rm.margin > 0:
                continue
            c = certify_on_vertices(self.setup, self.region, rm.values, lam2_s, lam3,
                                    gain_scaled=self.gain)
            if c.ok:
                return PolySolve(lam2_s, lam3, c.gamma, rm.values, c,
                                 f"max-margin at {f} x solver gamma", r.status)
        return PolySolve(lam2_s, lam3, math.inf, None, None, "failed", r.status)


def pattern_search(solve: Callable[[float, float], PolySolve], l2_axis: tuple[float, ...],
                   l3_axis: tuple[float, ...], iterations: int) -> tuple[PolySolve, list[PolySolve]]:
    """Coarse grid, then compass search in (log lambda2, lambda3) halving the step on failure."""
    pts = [solve(a, b) for a in l2_axis for b in l3_axis]
    best = min(pts, key=lambda p: p.gamma)
    s2 = math.log(l2_axis[1] / l2_axis[0]) / 2 if len(l2_axis) > 1 else 0.3
    s3 = (l3_axis[1] - l3_axis[0]) / 2 if len(l3_axis) > 1 else 0.1
    for _ in range(iterations):
        if not math.isfinite(best.gamma):
            break
        cand = [solve(best.lam2_s * math.exp(d2 * s2), best.lam3 + d3 * s3)
                for d2, d3 in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        pts += cand
        c = min(cand, key=lambda p: p.gamma)
        if c.gamma < best.gamma:
            best = c
        else:
            s2, s3 = s2 / 2, s3 / 2
    return best, pts


def _axes(cfg: SynthesisConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    s = cfg.model.lambda_search
    n2, n3 = s.coarse_points
    return (tuple(float(v) for v in np.geomspace(s.lambda2_s[0], s.lambda2_s[1], n2)),
            tuple(float(v) for v in np.linspace(s.lambda3[0], s.lambda3[1], n3)))


def cert_summary(c: Certificate | None) -> dict[str, Any]:
    if c is None:
        return {"outcome": "not_certified"}
    return {"outcome": c.outcome.value, "gamma": _f(c.gamma), "max_lmi_eig": _f(c.max_lmi_eig),
            "min_pos_eig": _f(c.min_pos_eig), "n_lmis": c.n_lmis, "where": c.where}


def _f(x: float) -> float | str:
    return float(x) if math.isfinite(x) else str(x)


@dataclass(frozen=True)
class WholeBoxRun:
    ok: bool
    grid: GainGrid
    elapsed_s: float


def run_whole_box(cfg: SynthesisConfig, n_interior: int | None = None, command: str = "",
                  log: Any = print) -> WholeBoxRun:
    """Polytopic whole-box synthesis; returns a gain grid carrying the 'whole-box' certificate."""
    t0 = time.perf_counter()
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    m = cfg.model
    wb = m.whole_box
    n_interior = wb.interior_points if n_interior is None else n_interior
    setup = cfg.setup(Variant.RIGOROUS)
    region = theta_region(cfg.box, setup.rate_bounds, wb.theta_region)
    sc, c = setup.scaling, setup.constants
    l2_axis, l3_axis = _axes(cfg)
    iters = m.lambda_search.refine_iterations
    design_solver = PolySolver(setup, region)
    best, pts = pattern_search(design_solver.solve, l2_axis, l3_axis, iters)
    log(f"[whole-box] design search: {len(pts)} points, best ({best.lam2_s:.4g}, "
        f"{best.lam3:.3g}) gamma {best.gamma:.4g} ({time.perf_counter() - t0:.1f} s)")
    if best.values is None:
        raise RuntimeError("whole-box: no certified polytopic design")
    v = best.values
    K_design = gain_to_physical(v.Y @ np.linalg.inv(v.U), sc, c)
    K_ship = (implementation_gain(K_design, c.Lambda_per_s, c.Omega_per_s)
              if m.implementation.reduce_filter_gain else K_design.copy())
    Ks = gain_from_physical(K_ship, sc, c)
    ship_solver = PolySolver(setup, region, fixed_gain_scaled=Ks)
    ship, ship_pts = pattern_search(ship_solver.solve, (best.lam2_s,), (best.lam3,), iters)
    if not math.isfinite(ship.gamma):  # the design lambdas may not suit the shipped gain
        ship, more = pattern_search(ship_solver.solve, l2_axis, l3_axis, iters)
        ship_pts += more
    log(f"[whole-box] shipped-gain certificate ({ship.lam2_s:.4g}, {ship.lam3:.3g}) gamma "
        f"{ship.gamma:.4g} ({time.perf_counter() - t0:.1f} s)")
    certificate = "none"
    interior: dict[str, Any] = {"outcome": "not_run"}
    if ship.values is not None and ship.certificate is not None and ship.certificate.ok:
        pairs = random_interior_pairs(cfg.box, setup.rate_bounds, n_interior, seed=0)
        lm, pm = check_points(setup, region, ship.values, ship.gamma, ship.lam2_s, ship.lam3,
                              pairs, gain_scaled=Ks)
        interior = {"outcome": "passed" if (lm < 0 and pm > 0) else "failed",
                    "n_points": n_interior, "max_lmi_eig": lm, "min_P_eig": pm,
                    "sampling": "uniform K, T in the box and K', T' in the rate box, seed 0; "
                                "LMI at the certified gamma"}
        certificate = "whole-box" if interior["outcome"] == "passed" else "none"
    gamma_ship = ship.gamma if certificate == "whole-box" else math.inf
    tmp = _grid(cfg, setup, K_ship, certificate, {}, {}, {})
    checks = closed_loop_checks(cfg, tmp, gamma_ship)
    log(f"[whole-box] closed-loop checks: {time.perf_counter() - t0:.1f} s")
    bound = physical_gamma_lower_bound(c.psi, cfg.box[0][0]) * c.Lambda_per_s / c.Omega_per_s
    design = {
        "theorem": "Theorem 2, LMI (19), polytopic form in theta = (1/T, K/T): P~ affine in "
                   "theta, S~, U, Q~, R~, Y constant (one robust gain K = Y U^-1)",
        "variant": "polytopic",
        "gamma": gamma_ship,
        "gamma_design_gains": best.gamma,
        "gamma_refers_to": f"z = [phi x_e, psi u_a], x_e in mmHg * ({c.xe_time_unit_s} s), "
                           "w = [r, d_o] in mmHg, u_a in ml/h",
        "xe_time_unit_s": c.xe_time_unit_s,
        "gamma_lower_bound_sqrt2_psi_over_Kmin": bound,
        "lambda2_s": ship.lam2_s, "lambda3": ship.lam3,
        "design_lambdas": {"lambda2_s": best.lam2_s, "lambda3": best.lam3,
                           "solver_status": best.status, "path": best.path},
        "box": {"K_mmhg_h_per_ml": list(cfg.box[0]), "T_s": list(cfg.box[1]),
                "tau_s": list(cfg.box[2])},
        "theta_region": {"kind": region.kind,
                         "vertices_theta1_per_s_theta2_mmhg_h_per_ml_s": [list(t)
                                                                          for t in region.vertices],
                         "rate_bounds_theta1_theta2_per_s": list(region.rate_bounds),
                         "rate_bound_derivation": "|theta1'| <= nu_T/T_lo^2, |theta2'| <= "
                                                  "nu_K/T_lo + K_hi nu_T/T_lo^2"},
        "rate_bounds": dict(cfg.raw["rate_bounds"]),
        "tau_n_s": m.tau_n_s, "mu_s": m.mu_s, "nu_tau": m.nu_tau, "F_nu_tau": setup.F,
        "weights": {"phi": c.phi, "psi": c.psi},
        "scaling": dict(cfg.raw["scaling"]),
        "solver": {"name": m.solver.name, "status": ship.status, "path": ship.path,
                   "margin": m.solver.margin},
        "implementation": {
            "reduce_filter_gain": m.implementation.reduce_filter_gain,
            "rule": "k' = k Lambda/(Lambda - Omega k_u) on (x, x_e), k_u' = 0",
            "design_gain": K_design.reshape(3).tolist(),
            "shipped_gain": K_ship.reshape(3).tolist(),
            "gain_table": "the shipped gain at every node (constant; exact under interpolation)",
        },
        "search": {"design_points": [[p.lam2_s, p.lam3, _f(p.gamma)] for p in pts],
                   "shipped_points": [[p.lam2_s, p.lam3, _f(p.gamma)] for p in ship_pts],
                   "lambda2_axis_s": list(l2_axis), "lambda3_axis": list(l3_axis)},
    }
    verification = {
        "numpy_recheck": {
            "method": "polytopic LMI (19) with Y = K U (Theorem 1, closed loop substituted)",
            "lambda2_s": ship.lam2_s, "lambda3": ship.lam3,
            "vertices": {**cert_summary(ship.certificate),
                         "checked_at": f"{len(region.vertices)} theta vertices x "
                                       f"{len(region.rate_vertices())} theta-rate vertices"},
            "interior_spot_check": interior,
            "design_gain_vertices": cert_summary(best.certificate),
        },
        "closed_loop": checks,
        "certificate_meaning": {
            "whole-box": "LMI (19) with the shipped (constant) gain holds at every theta vertex x "
                         "rate vertex; it is affine in (theta, theta'), so it holds on the whole "
                         "(K, T) box for all rates within the bounds and every delay in the tau box "
                         "(numpy re-checked; random interior points re-checked too)"},
    }
    provenance = {"software": _versions(), "command": command,
                  "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                  "config": cfg.raw, "elapsed_s": time.perf_counter() - t0,
                  "n_solves": design_solver.n_solves + ship_solver.n_solves}
    grid = _grid(cfg, setup, K_ship, certificate, design, verification, provenance)
    ok = (certificate == "whole-box" and checks["continuous_stable"] and checks["sampled_stable"]
          and checks["hinf_below_gamma"])
    grid.verification["status"] = "certified" if ok else "checks_failed"
    return WholeBoxRun(ok, grid, time.perf_counter() - t0)


def _grid(cfg: SynthesisConfig, setup: Theorem2Setup, gain: np.ndarray, certificate: str,
          design: dict[str, Any], verification: dict[str, Any],
          provenance: dict[str, Any]) -> GainGrid:
    gains = {rho: np.asarray(gain).reshape(1, 3) for _i, rho, _s in setup.points()}
    return build_gain_grid(cfg, gains, setup, certificate, design, verification, provenance)


def _versions() -> dict[str, str]:
    from gain_synthesis.pipeline import _versions as v

    return v()


def analyze_whole_box(cfg: SynthesisConfig, grid: GainGrid,
                      lambdas: list[tuple[float, float]]) -> dict[str, Any]:
    """Whole-box certificate of a grid holding one constant gain (polytopic LMI (19), Y = K U).

    Tries ``lambdas`` in order and reports the first pair at which the numpy re-check passes.
    """
    g = np.asarray(grid.gains, dtype=float).reshape(-1, 3)
    if float(np.max(np.abs(g - g[0]))) > 1e-12:
        raise GainGridError("gains: the whole-box (polytopic) analysis needs one constant gain")
    setup = cfg.setup(Variant.RIGOROUS)
    region = theta_region(cfg.box, setup.rate_bounds, cfg.model.whole_box.theta_region)
    Ks = gain_from_physical(g[0].reshape(1, 3), setup.scaling, setup.constants)
    solver = PolySolver(setup, region, fixed_gain_scaled=Ks)
    tried = []
    for lam2, lam3 in lambdas:
        r = solver.solve(lam2, lam3)
        tried.append([lam2, lam3, _f(r.gamma)])
        if math.isfinite(r.gamma):
            return {"method": "polytopic LMI (19) with Y = K U (Theorem 1, closed loop "
                              "substituted) at every theta vertex x rate vertex",
                    "lambda2_s": lam2, "lambda3": lam3, "path": r.path,
                    "solver_status": r.status, "whole_box": cert_summary(r.certificate),
                    "tried": tried}
    return {"method": "polytopic LMI (19) with Y = K U", "whole_box": {"outcome": "not_certified"},
            "tried": tried}
