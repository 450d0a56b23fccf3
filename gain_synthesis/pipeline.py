"""`synthesize` command body: search, design, certify, verify, and the gain-grid file."""

from __future__ import annotations

import datetime as _dt
import enum
import math
import multiprocessing as mp
import platform
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.config import SynthesisConfig, parse_config
from gain_synthesis.gridded import GriddedProblem
from gain_synthesis.model import physical_gamma_lower_bound
from gain_synthesis.search import PAPER_LAMBDAS, SearchResult, lambda_search
from gain_synthesis.synthesize import (
    DesignResult,
    build_gain_grid,
    certify_shipped,
    closed_loop_checks,
    implementation_gain,
    search_summary,
    solve_design,
    variant_of,
)
from lpv_controller_node.gain_grid import GainGrid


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


def _versions() -> dict[str, str]:
    import clarabel
    import cvxpy
    import scipy

    return {"python": sys.version.split()[0], "numpy": np.__version__, "scipy": scipy.__version__,
            "cvxpy": cvxpy.__version__, "clarabel": getattr(clarabel, "__version__", "?"),
            "platform": platform.platform()}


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
    shipped: dict[str, Any] = {}
    c = cfg.constants()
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
    tmp = build_gain_grid(cfg, gains, setup, certificate, {}, {}, {})
    checks = closed_loop_checks(cfg, tmp, gamma_ship)
    log(f"closed-loop checks: {time.perf_counter() - t0:.1f} s")
    bound = physical_gamma_lower_bound(c.psi, cfg.box[0][0]) * c.Lambda_per_s / c.Omega_per_s
    design_doc = {
        "theorem": "Theorem 2, LMI (19); gains K = Y U^-1",
        "variant": m.variant,
        "variant_meaning": {"paper": "P~, S~, U, Y parameter dependent (as printed)",
                            "rigorous": "U and S~ constant, P~ and Y parameter dependent"},
        "gamma": gamma_ship,
        "gamma_design_gains": design.certificate.gamma,
        "gamma_refers_to": f"z = [phi x_e, psi u_a], x_e in mmHg * ({c.xe_time_unit_s} s), "
                           "w = [r, d_o] in mmHg, u_a in ml/h",
        "xe_time_unit_s": c.xe_time_unit_s,
        "gamma_lower_bound_sqrt2_psi_over_Kmin": bound,
        "lambda2_s": design.lambda2_s, "lambda3": design.lambda3,
        "paper_table_II": {"lambda2": 10.45, "lambda3": -0.55, "gamma": 33.08},
        "box": {"K_mmhg_h_per_ml": list(cfg.box[0]), "T_s": list(cfg.box[1]),
                "tau_s": list(cfg.box[2])},
        "design_grid": {"K": list(setup.grid.axes[0]), "T_s": list(setup.grid.axes[1]),
                        "tau_s": list(setup.grid.axes[2])},
        "rate_bounds": dict(cfg.raw["rate_bounds"]),
        "rate_vertices_per_point": len(setup.vertices()),
        "tau_n_s": m.tau_n_s, "mu_s": m.mu_s, "nu_tau": m.nu_tau, "F_nu_tau": setup.F,
        "weights": {"phi": c.phi, "psi": c.psi},
        "parameter_dependence": "quadratic (Remark 1) in K and T"
                                + (" and tau" if m.tau_dependence else "; tau-independent"),
        "scaling": dict(cfg.raw["scaling"]),
        "solver": {"name": m.solver.name, "status": design.solver_status, "path": design.path,
                   "margin": m.solver.margin},
        "implementation": {
            "reduce_filter_gain": m.implementation.reduce_filter_gain,
            "rule": "k' = k Lambda/(Lambda - Omega k_u) on (x, x_e), k_u' = 0",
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
    provenance = {"software": _versions(), "command": command,
                  "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                  "config": cfg.raw, "elapsed_s": time.perf_counter() - t0}
    grid = build_gain_grid(cfg, gains, setup, certificate, design_doc, verification, provenance)
    if certificate == "none":
        status = SynthesisStatus.NOT_CERTIFIED
    elif checks["continuous_stable"] and checks["sampled_stable"] and checks["hinf_below_gamma"]:
        status = SynthesisStatus.CERTIFIED
    else:
        status = SynthesisStatus.CHECKS_FAILED
    grid.verification["status"] = status.value
    return SynthesisRun(status, grid, out, time.perf_counter() - t0)


def _f(x: float) -> float | str:
    return float(x) if math.isfinite(x) else str(x)


def _design_variant(task: tuple[dict[str, Any], str, SearchResult]
                    ) -> tuple[dict[str, Any], tuple[Any, ...] | None]:
    """Design, paper-point check and shipped-gain certificate of one variant (worker process)."""
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    raw, v, s = task
    cfg = parse_config(raw)
    m = cfg.model
    c = cfg.constants()
    setup = cfg.setup(variant_of(v))
    ranked = sorted((p for p in s.points if math.isfinite(p.gamma)), key=lambda p: p.gamma)
    design: DesignResult | None = None
    problem = GriddedProblem(setup)  # compiled once, re-solved for each lambda pair
    for p in ranked[:4]:  # best search points first; the design grid may need another
        design = solve_design(setup, p.lambda2_s, p.lambda3, problem=problem)
        if design.certificate.ok:
            break
    paper_design = solve_design(setup, *PAPER_LAMBDAS, fallback=False, problem=problem)
    entry: dict[str, Any] = {"search": search_summary(s)}
    entry["paper_lambdas_on_design_grid"] = {
        "outcome": paper_design.certificate.outcome.value,
        "gamma": _f(paper_design.certificate.gamma), "solver_status": paper_design.solver_status}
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
