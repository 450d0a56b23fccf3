"""The default-grid design (``synthesize``): search, design, shipped-gain certificate, gain-grid file.

Per variant (DESIGN.md section 4, issue 4):

1. (lambda2, lambda3) search on a coarse design grid (:func:`gain_synthesis.search.lambda_search`);
2. LMI (19) on the design grid at the best lambdas, the one certified solve
   (:class:`gain_synthesis.certified.CertifiedSolver`): numpy re-check; if the solver answer does
   not certify, a fixed-gamma max-margin bisection (policy ``GRIDDED_DESIGN_FALLBACK``);
3. design gains K = Y U^-1 at the nodes (scaled back to physical units, x_e in mmHg s);
4. implementation gains: the LMI puts a large negative gain on the filter state u (filter pole
   near -Omega |k_u|), which the 1 s sampled controller cannot realize. The shipped gain is the
   quasi-static equivalent with k_u = 0 (:func:`gain_synthesis.gain_file.implementation_gain`);
5. certificate of the *shipped* gains: LMI (19) with Y := K U (Theorem 1 with the closed loop
   substituted and the slack structure of Theorem 2), numpy re-checked at the design points and
   again on a fine grid with the multilinearly interpolated gains the controller uses;
6. closed-loop verification (:func:`gain_synthesis.gain_file.closed_loop_checks`) and the file.
"""

from __future__ import annotations

import enum
import math
import multiprocessing as mp
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.certified import GRIDDED_SHIPPED_FALLBACK, NO_FALLBACK, CertifiedSolver
from gain_synthesis.certify import Certificate, not_certified
from gain_synthesis.config import SynthesisConfig, parse_config
from gain_synthesis.gain_file import (
    IMPLEMENTATION_RULE,
    box_record,
    build_gain_grid,
    certificate_summary,
    checks_pass,
    closed_loop_checks,
    delay_record,
    finite_or_str,
    gamma_record,
    implementation_gain,
    provenance,
)
from gain_synthesis.gridded import (
    Rho,
    Theorem2Setup,
    VariableValues,
    Variant,
    certify_on_grid,
    gridded_solver,
)
from gain_synthesis.model import gain_from_physical, gain_to_physical
from gain_synthesis.paramdep import eval_param, make_grid
from gain_synthesis.search import PAPER_LAMBDAS, SearchResult, lambda_search
from lpv_controller_node.gain_grid import GainGrid


@dataclass(frozen=True)
class DesignResult:
    """Theorem 2 result on the design grid at given lambdas."""

    variant: str
    lambda2_s: float
    lambda3: float
    certificate: Certificate
    solver_status: str
    path: str  # "min-gamma", "fixed-gamma-bisection" or "failed" (CertifiedSolve.path)
    design_gains: dict[Rho, np.ndarray]
    solve_time_s: float


def solve_design(setup: Theorem2Setup, lam2: float, lam3: float, fallback: bool = True,
                 solver: CertifiedSolver[VariableValues] | None = None) -> DesignResult:
    """Certified solve of (19) on the design grid (:func:`gain_synthesis.gridded.gridded_solver`,
    policy :data:`gain_synthesis.certified.GRIDDED_DESIGN_FALLBACK`; none if not ``fallback``).

    Pass a ``solver`` (same setup) to re-solve its compiled problems without recompiling.
    """
    sv = solver if solver is not None else gridded_solver(setup)
    r = sv.solve((lam2, lam3), policy=None if fallback else NO_FALLBACK)
    gains: dict[Rho, np.ndarray] = {}
    if r.values is not None:
        deps = setup.var_deps()
        for _i, rho, s in setup.points():
            U = eval_param(r.values.U, deps["U"], s)
            Y = eval_param(r.values.Y, deps["Y"], s)
            gains[rho] = gain_to_physical(Y @ np.linalg.inv(U), setup.scaling, setup.constants)
    cert = r.certificate if r.certificate is not None else not_certified(len(setup.points()))
    return DesignResult(setup.variant.value, lam2, lam3, cert, r.solver_status[:80], r.path, gains,
                        r.elapsed_s)


def certify_shipped(cfg: SynthesisConfig, setup: Theorem2Setup, gains: dict[Rho, np.ndarray],
                    lam2: float, lam3: float) -> dict[str, Any]:
    """Certificate of given gains at the design points and on a fine grid (interpolated gains);
    policy :data:`gain_synthesis.certified.GRIDDED_SHIPPED_FALLBACK`."""
    sc, c = setup.scaling, setup.constants
    scaled = {rho: gain_from_physical(k, sc, c) for rho, k in gains.items()}
    t0 = time.perf_counter()
    r = gridded_solver(setup, fixed_gains=scaled, policy=GRIDDED_SHIPPED_FALLBACK).solve((lam2, lam3))
    out: dict[str, Any] = {"method": "LMI (19) with Y = K U (Theorem 1, closed loop substituted)",
                           "lambda2_s": lam2, "lambda3": lam3,
                           "solver_status": r.solver_status[:80], "path": r.path}
    if r.values is None or r.certificate is None:
        out.update(design_points={"outcome": "solver_failed", "gamma": "inf"},
                   fine_grid={"outcome": "not_run"})
        return out
    out["design_points"] = certificate_summary(r.certificate)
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
    fc = certify_on_grid(setup, r.values, lam2, lam3, points=pts, gain_override=over)
    out["fine_grid"] = {**certificate_summary(fc), "points_per_parameter": nf,
                        "note": "interpolated gains; same P~(rho), S~, U(rho) functions"}
    out["time_s"] = time.perf_counter() - t0
    return out


def search_summary(s: SearchResult) -> dict[str, Any]:
    """The file's record of one variant's lambda search."""
    pts = [[p.lambda2_s, p.lambda3, finite_or_str(p.gamma)] for p in s.points]
    return {
        "search_grid_points_per_parameter": s.search_grid_points,
        "lambda2_axis_s": list(s.lambda2_axis_s), "lambda3_axis": list(s.lambda3_axis),
        "evaluated": pts,
        "n_feasible": sum(1 for p in s.points if math.isfinite(p.gamma)),
        "n_evaluated": len(s.points),
        "best": {"lambda2_s": s.best.lambda2_s, "lambda3": s.best.lambda3,
                 "gamma_search_grid": finite_or_str(s.best.gamma)},
        "paper_point": None if s.paper_point is None else {
            "lambda2_s": s.paper_point.lambda2_s, "lambda3": s.paper_point.lambda3,
            "gamma": finite_or_str(s.paper_point.gamma),
            "solver_status": s.paper_point.solver_status},
        "elapsed_s": s.elapsed_s,
    }


# --- the synthesize command ------------------------------------------------------------------------

class SynthesisStatus(enum.Enum):
    CERTIFIED = "certified"  # shipped gains numpy-certified and closed-loop checks pass
    CHECKS_FAILED = "checks_failed"  # certified, but a closed-loop check failed
    NOT_CERTIFIED = "not_certified"


@dataclass(frozen=True)
class SynthesisRun:
    status: SynthesisStatus
    grid: GainGrid
    variants: dict[str, dict[str, Any]]
    elapsed_s: float


ShippedDesign = tuple[DesignResult, dict[Rho, np.ndarray], dict[str, Any], Theorem2Setup]


def run_synthesis(cfg: SynthesisConfig, workers: int | None = None, show_progress: bool = True,
                  command: str = "", log: Any = print) -> SynthesisRun:
    """Run the whole synthesis of DESIGN.md section 4 and return the gain grid for cfg.variant."""
    t0 = time.perf_counter()
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    m = cfg.model
    variants: list[str] = list(dict.fromkeys([str(v) for v in m.report_variants] + [m.variant]))
    searches: dict[str, SearchResult] = lambda_search(cfg, variants, show_progress, workers)
    log(f"lambda search: {time.perf_counter() - t0:.1f} s")
    out: dict[str, dict[str, Any]] = {}
    shipped: dict[str, ShippedDesign] = {}
    nw = workers if workers is not None else m.lambda_search.workers
    tasks = [(cfg.raw, v, searches[v]) for v in variants]
    if nw > 1 and len(variants) > 1:  # one process per variant (compiles dominate)
        ctx = mp.get_context("fork")
        with ProcessPoolExecutor(min(nw, len(variants)), mp_context=ctx) as pool:
            results = list(pool.map(_design_variant, tasks))
    else:
        results = [_design_variant(t) for t in tasks]
    for v, (entry, ship) in zip(variants, results, strict=True):
        out[v] = entry
        if ship is None:
            log(f"[{v}] no certified design")
            continue
        design, _gains, cert, _setup = ship
        shipped[v] = ship
        log(f"[{v}] lambdas ({design.lambda2_s:.4g}, {design.lambda3:.4g}): design gamma "
            f"{design.certificate.gamma:.4g}; shipped-gain gamma "
            f"{cert['design_points'].get('gamma')}; fine grid {cert['fine_grid'].get('outcome')}")
    if m.variant not in shipped:
        raise RuntimeError(f"variant {m.variant!r}: no certified design; see the log")
    design, gains, cert, setup = shipped[m.variant]
    dp_ok = cert["design_points"]["outcome"] == "certified"
    fg_ok = cert["fine_grid"].get("outcome") == "certified"
    certificate = "fine-grid" if (dp_ok and fg_ok) else ("design-points" if dp_ok else "none")
    gamma_ship = float(cert["design_points"]["gamma"]) if dp_ok else math.inf
    log(f"designs and certificates: {time.perf_counter() - t0:.1f} s")
    checks = closed_loop_checks(cfg, build_gain_grid(cfg, gains, setup, certificate, {}, {}, {}),
                                gamma_ship)
    log(f"closed-loop checks: {time.perf_counter() - t0:.1f} s")
    design_doc = {
        "theorem": "Theorem 2, LMI (19); gains K = Y U^-1",
        "variant": m.variant,
        "variant_meaning": {"paper": "P~, S~, U, Y parameter dependent (as printed)",
                            "rigorous": "U and S~ constant, P~ and Y parameter dependent"},
        "gamma": gamma_ship,
        "gamma_design_gains": design.certificate.gamma,
        **gamma_record(cfg),
        "lambda2_s": design.lambda2_s, "lambda3": design.lambda3,
        "paper_table_II": {"lambda2": 10.45, "lambda3": -0.55, "gamma": 33.08},
        "box": box_record(cfg),
        "design_grid": {"K": list(setup.grid.axes[0]), "T_s": list(setup.grid.axes[1]),
                        "tau_s": list(setup.grid.axes[2])},
        "rate_bounds": dict(cfg.raw["rate_bounds"]),
        "rate_vertices_per_point": len(setup.vertices()),
        **delay_record(cfg, setup),
        "parameter_dependence": "quadratic (Remark 1) in K and T"
                                + (" and tau" if m.tau_dependence else "; tau-independent"),
        "scaling": dict(cfg.raw["scaling"]),
        "solver": {"name": m.solver.name, "status": design.solver_status, "path": design.path,
                   "margin": m.solver.margin},
        "implementation": {
            "reduce_filter_gain": m.implementation.reduce_filter_gain,
            "rule": IMPLEMENTATION_RULE,
            "design_gains": {str(list(rho)): k.reshape(3).tolist()
                             for rho, k in design.design_gains.items()},
        },
        "variants": out,
    }
    verification = {"numpy_recheck": cert, "closed_loop": checks,
                    "certificate_meaning": {
                        "design-points": "LMI (19) with the shipped gains passes at every design "
                                         "point and rate vertex",
                        "fine-grid": "also passes on the fine grid with interpolated gains",
                        "whole-box": "not produced by the gridded design; the polytopic "
                                     "design (synthesize --form polytopic) ships "
                                     "whole_box_gain_grid.json"}}
    grid = build_gain_grid(cfg, gains, setup, certificate, design_doc, verification,
                           provenance(cfg, command, time.perf_counter() - t0))
    if certificate == "none":
        status = SynthesisStatus.NOT_CERTIFIED
    elif checks_pass(checks):
        status = SynthesisStatus.CERTIFIED
    else:
        status = SynthesisStatus.CHECKS_FAILED
    grid.verification["status"] = status.value
    return SynthesisRun(status, grid, out, time.perf_counter() - t0)


def _design_variant(task: tuple[dict[str, Any], str, SearchResult]
                    ) -> tuple[dict[str, Any], ShippedDesign | None]:
    """Design, paper-point check and shipped-gain certificate of one variant (worker process)."""
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    raw, v, s = task
    cfg = parse_config(raw)
    m = cfg.model
    c = cfg.constants()
    setup = cfg.setup(Variant(v))
    ranked = sorted((p for p in s.points if math.isfinite(p.gamma)), key=lambda p: p.gamma)
    design: DesignResult | None = None
    solver = gridded_solver(setup)  # compiled once, re-solved for each lambda pair
    for p in ranked[:4]:  # best search points first; the design grid may need another
        design = solve_design(setup, p.lambda2_s, p.lambda3, solver=solver)
        if design.certificate.ok:
            break
    paper_design = solve_design(setup, *PAPER_LAMBDAS, fallback=False, solver=solver)
    entry: dict[str, Any] = {"search": search_summary(s)}
    entry["paper_lambdas_on_design_grid"] = {
        "outcome": paper_design.certificate.outcome.value,
        "gamma": finite_or_str(paper_design.certificate.gamma),
        "solver_status": paper_design.solver_status}
    if design is None or not design.certificate.ok:
        entry["design"] = {"outcome": "not_certified"}
        return entry, None
    entry["design"] = {"lambda2_s": design.lambda2_s, "lambda3": design.lambda3,
                       "gamma_certified": design.certificate.gamma,
                       "solver_status": design.solver_status, "path": design.path,
                       "max_lmi_eig": design.certificate.max_lmi_eig,
                       "min_pos_eig": design.certificate.min_pos_eig,
                       "n_lmis": design.certificate.n_lmis, "time_s": design.solve_time_s}
    if m.implementation.reduce_filter_gain:
        gains = {rho: implementation_gain(k, c.Lambda_per_s, c.Omega_per_s)
                 for rho, k in design.design_gains.items()}
    else:
        gains = dict(design.design_gains)
    cert = certify_shipped(cfg, setup, gains, design.lambda2_s, design.lambda3)
    entry["shipped_gain_certificate"] = cert
    return entry, (design, gains, cert, setup)
