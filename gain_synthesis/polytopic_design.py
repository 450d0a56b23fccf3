"""The whole-box design (``synthesize --form polytopic``): polytopic Theorem 2 -> gain-grid file.

Steps:

1. (lambda2, lambda3) compass search (:func:`gain_synthesis.compass.compass_search`) of the
   polytopic LMI (19) with one constant gain (Y, U constant; P~ affine in theta);
2. design gain K = Y U^-1 and its quasi-static implementation gain (k_u = 0, see
   :func:`gain_synthesis.gain_file.implementation_gain`) if ``reduce_filter_gain``;
3. certificate of the *shipped* gain: the same polytopic LMI with Y := K U, re-searched over the
   lambdas, numpy-checked at all (theta vertex, rate vertex) pairs, which covers the whole box by
   convexity, and spot-checked at random admissible interior points (K, T, K', T');
4. closed-loop checks (frozen roots, 1 s sampled radius, frozen H-inf) and the file, whose gain
   table is the constant gain at every node (exact everywhere under multilinear interpolation).

Every solver answer is re-checked with numpy; an answer that fails the re-check falls back to the
max-margin problem at a slightly larger gamma (:class:`gain_synthesis.certified.CertifiedSolver`,
policy ``POLYTOPIC_FALLBACK``).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.certified import POLYTOPIC_FALLBACK, CertifiedSolve, CertifiedSolver
from gain_synthesis.compass import (
    LAMBDA_AXES,
    CompassResult,
    Task,
    compass_search,
    grid,
    lambda_steps,
)
from gain_synthesis.config import SynthesisConfig
from gain_synthesis.gain_file import (
    IMPLEMENTATION_RULE,
    box_record,
    build_gain_grid,
    certificate_summary,
    checks_pass,
    closed_loop_checks,
    constant_gains,
    delay_record,
    finite_or_str,
    gamma_record,
    implementation_gain,
    provenance,
)
from gain_synthesis.gridded import Theorem2Setup, Variant
from gain_synthesis.model import gain_from_physical, gain_to_physical
from gain_synthesis.polytopic import (
    PolytopicProblem,
    PolyValues,
    ThetaRegion,
    certify_on_vertices,
    check_points,
    random_interior_pairs,
    theta_region,
)
from gain_synthesis.search import lambda_axes
from lpv_controller_node.gain_grid import GainGrid
from map_interfaces.errors import GainGridError

PolytopicSolve = CertifiedSolve[PolyValues]


class PolytopicSolver:
    """The certified solver of the polytopic LMI (19) (policy
    :data:`gain_synthesis.certified.POLYTOPIC_FALLBACK`) and its (lambda2, lambda3) search."""

    def __init__(self, setup: Theorem2Setup, region: ThetaRegion,
                 fixed_gain_scaled: np.ndarray | None = None) -> None:
        self.solver: CertifiedSolver[PolyValues] = CertifiedSolver(
            lambda fixed_gamma: PolytopicProblem(setup, region, fixed_gain_scaled, fixed_gamma),
            lambda v, point: certify_on_vertices(setup, region, v, point[0], point[1],
                                                 gain_scaled=fixed_gain_scaled),
            POLYTOPIC_FALLBACK)

    @property
    def n_solves(self) -> int:
        return self.solver.n_solves

    def solve(self, lam2_s: float, lam3: float) -> PolytopicSolve:
        return self.solver.solve((lam2_s, lam3))

    def search(self, lambda2_axis_s: tuple[float, ...], lambda3_axis: tuple[float, ...],
               iterations: int) -> CompassResult[PolytopicSolve]:
        """Compass search of the certified gamma over (lambda2, lambda3), one solve at a time."""
        def evaluate(tasks: list[Task]) -> list[PolytopicSolve]:
            return [self.solver.solve(point) for _track, point in tasks]

        return compass_search(evaluate, LAMBDA_AXES, grid(lambda2_axis_s, lambda3_axis),
                              lambda_steps(lambda2_axis_s, lambda3_axis), iterations)[None]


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
    l2_axis, l3_axis = lambda_axes(cfg)
    iters = m.lambda_search.refine_iterations
    design_solver = PolytopicSolver(setup, region)
    found = design_solver.search(l2_axis, l3_axis, iters)
    best, pts = found.best, list(found.points)
    log(f"[whole-box] design search: {len(pts)} points, best ({best.lambda2_s:.4g}, "
        f"{best.lambda3:.3g}) gamma {best.gamma:.4g} ({time.perf_counter() - t0:.1f} s)")
    if best.values is None:
        raise RuntimeError("whole-box: no certified polytopic design")
    v = best.values
    K_design = gain_to_physical(v.Y @ np.linalg.inv(v.U), sc, c)
    K_ship = (implementation_gain(K_design, c.Lambda_per_s, c.Omega_per_s)
              if m.implementation.reduce_filter_gain else K_design.copy())
    Ks = gain_from_physical(K_ship, sc, c)
    ship_solver = PolytopicSolver(setup, region, fixed_gain_scaled=Ks)
    found = ship_solver.search((best.lambda2_s,), (best.lambda3,), iters)
    ship, ship_pts = found.best, list(found.points)
    if not math.isfinite(ship.gamma):  # the design lambdas may not suit the shipped gain
        found = ship_solver.search(l2_axis, l3_axis, iters)
        ship = found.best
        ship_pts += found.points
    log(f"[whole-box] shipped-gain certificate ({ship.lambda2_s:.4g}, {ship.lambda3:.3g}) gamma "
        f"{ship.gamma:.4g} ({time.perf_counter() - t0:.1f} s)")
    certificate = "none"
    interior: dict[str, Any] = {"outcome": "not_run"}
    if ship.values is not None and ship.certificate is not None and ship.certificate.ok:
        pairs = random_interior_pairs(cfg.box, setup.rate_bounds, n_interior, seed=0)
        lm, pm = check_points(setup, region, ship.values, ship.gamma, ship.lambda2_s,
                              ship.lambda3, pairs, gain_scaled=Ks)
        interior = {"outcome": "passed" if (lm < 0 and pm > 0) else "failed",
                    "n_points": n_interior, "max_lmi_eig": lm, "min_P_eig": pm,
                    "sampling": "uniform K, T in the box and K', T' in the rate box, seed 0; "
                                "LMI at the certified gamma"}
        certificate = "whole-box" if interior["outcome"] == "passed" else "none"
    gamma_ship = ship.gamma if certificate == "whole-box" else math.inf
    gains = constant_gains(setup, K_ship)
    checks = closed_loop_checks(cfg, build_gain_grid(cfg, gains, setup, certificate, {}, {}, {}),
                                gamma_ship)
    log(f"[whole-box] closed-loop checks: {time.perf_counter() - t0:.1f} s")
    design = {
        "theorem": "Theorem 2, LMI (19), polytopic form in theta = (1/T, K/T): P~ affine in "
                   "theta, S~, U, Q~, R~, Y constant (one robust gain K = Y U^-1)",
        "variant": "polytopic",
        "gamma": gamma_ship,
        "gamma_design_gains": best.gamma,
        **gamma_record(cfg),
        "lambda2_s": ship.lambda2_s, "lambda3": ship.lambda3,
        "design_lambdas": {"lambda2_s": best.lambda2_s, "lambda3": best.lambda3,
                           "solver_status": best.solver_status, "path": best.path},
        "box": box_record(cfg),
        "theta_region": {"kind": region.kind,
                         "vertices_theta1_per_s_theta2_mmhg_h_per_ml_s": [list(t)
                                                                          for t in region.vertices],
                         "rate_bounds_theta1_theta2_per_s": list(region.rate_bounds),
                         "rate_bound_derivation": "|theta1'| <= nu_T/T_lo^2, |theta2'| <= "
                                                  "nu_K/T_lo + K_hi nu_T/T_lo^2"},
        "rate_bounds": dict(cfg.raw["rate_bounds"]),
        **delay_record(cfg, setup),
        "scaling": dict(cfg.raw["scaling"]),
        "solver": {"name": m.solver.name, "status": ship.solver_status, "path": ship.path,
                   "margin": m.solver.margin},
        "implementation": {
            "reduce_filter_gain": m.implementation.reduce_filter_gain,
            "rule": IMPLEMENTATION_RULE,
            "design_gain": K_design.reshape(3).tolist(),
            "shipped_gain": K_ship.reshape(3).tolist(),
            "gain_table": "the shipped gain at every node (constant; exact under interpolation)",
        },
        "search": {"design_points": [[p.lambda2_s, p.lambda3, finite_or_str(p.gamma)]
                                     for p in pts],
                   "shipped_points": [[p.lambda2_s, p.lambda3, finite_or_str(p.gamma)]
                                      for p in ship_pts],
                   "lambda2_axis_s": list(l2_axis), "lambda3_axis": list(l3_axis)},
    }
    verification = {
        "numpy_recheck": {
            "method": "polytopic LMI (19) with Y = K U (Theorem 1, closed loop substituted)",
            "lambda2_s": ship.lambda2_s, "lambda3": ship.lambda3,
            "vertices": {**certificate_summary(ship.certificate),
                         "checked_at": f"{len(region.vertices)} theta vertices x "
                                       f"{len(region.rate_vertices())} theta-rate vertices"},
            "interior_spot_check": interior,
            "design_gain_vertices": certificate_summary(best.certificate),
        },
        "closed_loop": checks,
        "certificate_meaning": {
            "whole-box": "LMI (19) with the shipped (constant) gain holds at every theta vertex x "
                         "rate vertex; it is affine in (theta, theta'), so it holds on the whole "
                         "(K, T) box for all rates within the bounds and every delay in the tau box "
                         "(numpy re-checked; random interior points re-checked too)"},
    }
    prov = provenance(cfg, command, time.perf_counter() - t0,
                      n_solves=design_solver.n_solves + ship_solver.n_solves)
    grid = build_gain_grid(cfg, gains, setup, certificate, design, verification, prov)
    ok = certificate == "whole-box" and checks_pass(checks)
    grid.verification["status"] = "certified" if ok else "checks_failed"
    return WholeBoxRun(ok, grid, time.perf_counter() - t0)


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
    solver = PolytopicSolver(setup, region, fixed_gain_scaled=Ks)
    tried = []
    for lam2, lam3 in lambdas:
        r = solver.solve(lam2, lam3)
        tried.append([lam2, lam3, finite_or_str(r.gamma)])
        if math.isfinite(r.gamma):
            return {"method": "polytopic LMI (19) with Y = K U (Theorem 1, closed loop "
                              "substituted) at every theta vertex x rate vertex",
                    "lambda2_s": lam2, "lambda3": lam3, "path": r.path,
                    "solver_status": r.solver_status,
                    "whole_box": certificate_summary(r.certificate), "tried": tried}
    return {"method": "polytopic LMI (19) with Y = K U", "whole_box": {"outcome": "not_certified"},
            "tried": tried}
