"""The paper's 2-D (lambda2, lambda3) search: coarse grid, then local pattern-search refinement.

Each worker process compiles the DPP problem once per variant and re-solves it for new lambdas;
every solver answer is re-checked with numpy and only the certified gamma counts (inf otherwise).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from gain_synthesis.config import SynthesisConfig, parse_config
from gain_synthesis.gridded import GriddedProblem, Variant, certify_on_grid
from gain_synthesis.problem import SolveOutcome

PAPER_LAMBDAS = (10.45, -0.55)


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
    _WORKER["problems"] = {}


def _problem(variant: str) -> GriddedProblem:
    probs: dict[str, GriddedProblem] = _WORKER["problems"]
    if variant not in probs:
        cfg: SynthesisConfig = _WORKER["cfg"]
        k = _WORKER["points"]
        probs[variant] = GriddedProblem(cfg.setup(Variant(variant), (k, k, 1)))
    return probs[variant]


def evaluate_point(task: tuple[str, float, float]) -> LambdaPoint:
    """Solve LMI (19) at one lambda pair and certify with numpy (runs in a worker)."""
    variant, lam2, lam3 = task
    pr = _problem(variant)
    r = pr.solve(lam2, lam3)
    gamma = math.inf
    if r.values is not None and r.outcome is not SolveOutcome.INFEASIBLE:
        c = certify_on_grid(pr.setup, r.values, lam2, lam3)
        if c.ok:
            gamma = c.gamma
    return LambdaPoint(variant, lam2, lam3, gamma, r.status[:60], r.solve_time_s)


def _run(tasks: list[tuple[str, float, float]], pool: ProcessPoolExecutor | None,
         progress: Callable[[int], None]) -> list[LambdaPoint]:
    out: list[LambdaPoint] = []
    if pool is None:
        for t in tasks:
            out.append(evaluate_point(t))
            progress(1)
        return out
    for p in pool.map(evaluate_point, tasks):
        out.append(p)
        progress(1)
    return out


def lambda_search(cfg: SynthesisConfig, variants: list[str], show_progress: bool = True,
                  workers: int | None = None) -> dict[str, SearchResult]:
    """Coarse (lambda2, lambda3) grid per variant, then pattern-search refinement of the best."""
    s = cfg.model.lambda_search
    n2, n3 = s.coarse_points
    l2_axis = tuple(float(v) for v in np.geomspace(s.lambda2_s[0], s.lambda2_s[1], n2))
    l3_axis = tuple(float(v) for v in np.linspace(s.lambda3[0], s.lambda3[1], n3))
    nw = workers if workers is not None else s.workers
    t0 = time.perf_counter()
    tasks = [(v, a, b) for v in variants for a in l2_axis for b in l3_axis]
    if s.include_paper_point:
        tasks += [(v, *PAPER_LAMBDAS) for v in variants]
    total = len(tasks) + len(variants) * 4 * s.refine_iterations
    bar = _progress_bar(total, show_progress)
    pool = None
    if nw > 1:
        ctx = mp.get_context("fork")
        pool = ProcessPoolExecutor(nw, mp_context=ctx, initializer=_init_worker,
                                   initargs=(cfg.raw, s.search_grid_points))
    else:
        _init_worker(cfg.raw, s.search_grid_points)
    try:
        coarse = _run(tasks, pool, bar.update)
        results: dict[str, SearchResult] = {}
        refined: dict[str, list[LambdaPoint]] = {v: [] for v in variants}
        best = {v: min((p for p in coarse if p.variant == v), key=lambda p: p.gamma)
                for v in variants}
        # pattern search in (log lambda2, lambda3), all variants in parallel per iteration
        step2 = {v: math.log(l2_axis[1] / l2_axis[0]) / 2 if n2 > 1 else 0.3 for v in variants}
        step3 = {v: (l3_axis[1] - l3_axis[0]) / 2 if n3 > 1 else 0.1 for v in variants}
        seen: dict[tuple[str, float, float], LambdaPoint] = {
            (p.variant, round(math.log(p.lambda2_s), 9), round(p.lambda3, 9)): p for p in coarse}
        for _ in range(s.refine_iterations):
            tasks = []
            cached: list[LambdaPoint] = []
            for v in variants:
                b = best[v]
                if not math.isfinite(b.gamma):
                    continue
                for d2, d3 in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                    t = (v, b.lambda2_s * math.exp(d2 * step2[v]), b.lambda3 + d3 * step3[v])
                    key = (v, round(math.log(t[1]), 9), round(t[2], 9))
                    if key in seen:  # evaluated before: reuse, do not re-solve
                        cached.append(seen[key])
                    else:
                        tasks.append(t)
            bar.update(len(cached))
            new_pts = _run(tasks, pool, bar.update)
            for p in new_pts:
                seen[(p.variant, round(math.log(p.lambda2_s), 9), round(p.lambda3, 9))] = p
            pts = new_pts + cached
            for v in variants:
                mine = [p for p in pts if p.variant == v]
                refined[v] += [p for p in new_pts if p.variant == v]
                cand = min(mine, key=lambda p: p.gamma, default=best[v])
                if cand.gamma < best[v].gamma:
                    best[v] = cand
                else:
                    step2[v] /= 2
                    step3[v] /= 2
    finally:
        if pool is not None:
            pool.shutdown()
        bar.close()
    elapsed = time.perf_counter() - t0
    for v in variants:
        allp = tuple(p for p in coarse if p.variant == v) + tuple(refined[v])
        paper = next((p for p in allp if (p.lambda2_s, p.lambda3) == PAPER_LAMBDAS), None)
        results[v] = SearchResult(v, allp, best[v], paper, l2_axis, l3_axis, elapsed,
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
