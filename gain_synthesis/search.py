"""The gridded design's (lambda2, lambda3) search: coarse axes and the process-pool driver.

:func:`lambda_search` runs :func:`gain_synthesis.compass.compass_search` (the one compass search)
over (lambda2, lambda3) for the gridded design, one track per variant: each worker process
compiles the DPP problem once per variant and re-solves it for new lambdas; every solver answer
is re-checked with numpy (:class:`gain_synthesis.certified.CertifiedSolver`, no fallback during the
search) and only the certified gamma counts (inf otherwise).
"""

from __future__ import annotations

import multiprocessing as mp
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.certified import NO_FALLBACK, CertifiedSolver
from gain_synthesis.compass import LAMBDA_AXES, Task, compass_search, grid, lambda_steps
from gain_synthesis.config import SynthesisConfig, parse_config
from gain_synthesis.gridded import VariableValues, Variant, gridded_solver

PAPER_LAMBDAS = (10.45, -0.55)


def lambda_axes(cfg: SynthesisConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Coarse axes: lambda2 [s] log-spaced, lambda3 linear (``lambda_search`` of the config)."""
    s = cfg.model.lambda_search
    n2, n3 = s.coarse_points
    return (tuple(float(v) for v in np.geomspace(s.lambda2_s[0], s.lambda2_s[1], n2)),
            tuple(float(v) for v in np.linspace(s.lambda3[0], s.lambda3[1], n3)))


# --- the gridded lambda search ------------------------------------------------------------------

@dataclass(frozen=True)
class LambdaPoint:
    """One evaluated (lambda2 [s], lambda3) point; gamma is the numpy-certified gamma or inf."""

    variant: str
    lambda2_s: float
    lambda3: float
    gamma: float
    solver_status: str
    solve_time_s: float


@dataclass(frozen=True)
class SearchResult:
    variant: str
    points: tuple[LambdaPoint, ...]
    best: LambdaPoint
    paper_point: LambdaPoint | None
    lambda2_axis_s: tuple[float, ...]
    lambda3_axis: tuple[float, ...]
    elapsed_s: float
    search_grid_points: int


_WORKER: dict[str, Any] = {}


def _init_worker(raw: dict[str, Any], points: int) -> None:
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    _WORKER["cfg"] = parse_config(raw)
    _WORKER["points"] = points
    _WORKER["solvers"] = {}


def _solver(variant: str) -> CertifiedSolver[VariableValues]:
    solvers: dict[str, CertifiedSolver[VariableValues]] = _WORKER["solvers"]
    if variant not in solvers:
        cfg: SynthesisConfig = _WORKER["cfg"]
        k = _WORKER["points"]
        solvers[variant] = gridded_solver(cfg.setup(Variant(variant), (k, k, 1)),
                                          policy=NO_FALLBACK)
    return solvers[variant]


def evaluate_point(task: Task) -> LambdaPoint:
    """Solve LMI (19) at one lambda pair and certify with numpy (runs in a worker)."""
    variant, (lam2, lam3) = task
    r = _solver(str(variant)).solve((lam2, lam3))
    return LambdaPoint(str(variant), lam2, lam3, r.gamma, r.solver_status[:60], r.elapsed_s)


def lambda_search(cfg: SynthesisConfig, variants: list[str], show_progress: bool = True,
                  workers: int | None = None) -> dict[str, SearchResult]:
    """Coarse (lambda2, lambda3) grid per variant, then compass-search refinement of the best."""
    s = cfg.model.lambda_search
    l2_axis, l3_axis = lambda_axes(cfg)
    nw = workers if workers is not None else s.workers
    t0 = time.perf_counter()
    extra: list[tuple[float, ...]] = [PAPER_LAMBDAS] if s.include_paper_point else []
    n_coarse = len(variants) * (len(l2_axis) * len(l3_axis) + len(extra))
    bar = _progress_bar(n_coarse + len(variants) * 4 * s.refine_iterations, show_progress)
    pool = None
    if nw > 1:
        ctx = mp.get_context("fork")
        pool = ProcessPoolExecutor(nw, mp_context=ctx, initializer=_init_worker,
                                   initargs=(cfg.raw, s.search_grid_points))
    else:
        _init_worker(cfg.raw, s.search_grid_points)

    def evaluate(tasks: list[Task]) -> list[LambdaPoint]:
        out = []
        for p in (map(evaluate_point, tasks) if pool is None else pool.map(evaluate_point, tasks)):
            out.append(p)
            bar.update(1)
        return out

    try:
        found = compass_search(evaluate, LAMBDA_AXES, grid(l2_axis, l3_axis) + extra,
                               lambda_steps(l2_axis, l3_axis), s.refine_iterations,
                               tracks=variants, on_cached=bar.update)
    finally:
        if pool is not None:
            pool.shutdown()
        bar.close()
    elapsed = time.perf_counter() - t0
    results: dict[str, SearchResult] = {}
    for v in variants:
        allp = found[v].points
        paper = next((p for p in allp if (p.lambda2_s, p.lambda3) == PAPER_LAMBDAS), None)
        results[v] = SearchResult(v, allp, found[v].best, paper, l2_axis, l3_axis, elapsed,
                                  s.search_grid_points)
    return results


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(total: int, show: bool) -> Any:
    if not show:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc="lambda search", unit="solve")
