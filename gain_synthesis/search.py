"""The (lambda2, lambda3) search of Theorem 2: one compass search, and the gridded search driver.

:func:`compass_search` is the one search both designs use: a coarse grid (log-spaced lambda2,
linear lambda3), then a compass search in (log lambda2, lambda3) around the best point that halves
the step when no neighbour improves. It runs several independent searches ("tracks", e.g. the
paper and rigorous variants) side by side and evaluates each round's candidates in one batch
through a callable, which may be a plain loop or a process-pool map; a point evaluated before is
reused, never re-solved.

:func:`lambda_search` drives it for the gridded design: each worker process compiles the DPP
problem once per variant and re-solves it for new lambdas; every solver answer is re-checked with
numpy and only the certified gamma counts (inf otherwise).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
import warnings
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from gain_synthesis.config import SynthesisConfig, parse_config
from gain_synthesis.gridded import GriddedProblem, Variant, certify_on_grid
from gain_synthesis.problem import SolveOutcome

PAPER_LAMBDAS = (10.45, -0.55)
COMPASS_DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1))  # (log lambda2, lambda3) steps

#: One point to evaluate: (track, lambda2 [s], lambda3).
Task = tuple[Hashable, float, float]


class Evaluated(Protocol):
    """What the compass search reads from an evaluated point (gamma = inf if not certified)."""

    @property
    def lambda2_s(self) -> float: ...

    @property
    def lambda3(self) -> float: ...

    @property
    def gamma(self) -> float: ...


Point = TypeVar("Point", bound=Evaluated)


@dataclass(frozen=True)
class CompassResult(Generic[Point]):
    """Best point of one track and every point evaluated for it (coarse grid first)."""

    best: Point
    points: tuple[Point, ...]


def lambda_axes(cfg: SynthesisConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Coarse axes: lambda2 [s] log-spaced, lambda3 linear (``lambda_search`` of the config)."""
    s = cfg.model.lambda_search
    n2, n3 = s.coarse_points
    return (tuple(float(v) for v in np.geomspace(s.lambda2_s[0], s.lambda2_s[1], n2)),
            tuple(float(v) for v in np.linspace(s.lambda3[0], s.lambda3[1], n3)))


def _key(task: Task) -> tuple[Hashable, float, float]:
    return (task[0], round(math.log(task[1]), 9), round(task[2], 9))


def compass_search(evaluate: Callable[[list[Task]], Sequence[Point]],
                   lambda2_axis_s: Sequence[float], lambda3_axis: Sequence[float],
                   iterations: int, tracks: Sequence[Hashable] = (None,),
                   extra_points: Sequence[tuple[float, float]] = (),
                   on_cached: Callable[[int], None] | None = None
                   ) -> dict[Hashable, CompassResult[Point]]:
    """Coarse grid, then compass search in (log lambda2, lambda3) halving the step on failure.

    Parameters
    ----------
    evaluate:
        Evaluates a batch of tasks (track, lambda2 [s], lambda3), results in the same order.
    lambda2_axis_s, lambda3_axis:
        The coarse grid; the first steps are half its spacing (0.3 in log lambda2 and 0.1 in
        lambda3 for a one-point axis).
    iterations:
        Compass rounds; a track whose best point is not certified (gamma = inf) stops.
    tracks:
        Independent searches evaluated side by side.
    extra_points:
        (lambda2 [s], lambda3) pairs evaluated with the coarse grid (e.g. the paper's).
    on_cached:
        Called with the number of candidates reused from earlier rounds (progress display).
    """
    l2, l3 = tuple(lambda2_axis_s), tuple(lambda3_axis)
    tasks: list[Task] = [(k, a, b) for k in tracks for a in l2 for b in l3]
    tasks += [(k, a, b) for k in tracks for a, b in extra_points]
    points: dict[Hashable, list[Point]] = {k: [] for k in tracks}
    seen: dict[tuple[Hashable, float, float], Point] = {}
    for t, p in zip(tasks, evaluate(tasks), strict=True):
        points[t[0]].append(p)
        seen[_key(t)] = p
    best = {k: min(points[k], key=lambda p: p.gamma) for k in tracks}
    step = {k: (math.log(l2[1] / l2[0]) / 2 if len(l2) > 1 else 0.3,
                (l3[1] - l3[0]) / 2 if len(l3) > 1 else 0.1) for k in tracks}
    for _ in range(iterations):
        tasks = []
        candidates: dict[Hashable, list[Point]] = {k: [] for k in tracks}
        cached: dict[Hashable, list[Point]] = {k: [] for k in tracks}
        for k in tracks:
            b, (s2, s3) = best[k], step[k]
            if not math.isfinite(b.gamma):
                continue
            for d2, d3 in COMPASS_DIRECTIONS:
                t = (k, b.lambda2_s * math.exp(d2 * s2), b.lambda3 + d3 * s3)
                if _key(t) in seen:  # evaluated before: reuse, do not re-solve
                    cached[k].append(seen[_key(t)])
                else:
                    tasks.append(t)
        if on_cached is not None:
            on_cached(sum(len(c) for c in cached.values()))
        for t, p in zip(tasks, evaluate(tasks), strict=True):
            seen[_key(t)] = p
            points[t[0]].append(p)
            candidates[t[0]].append(p)
        for k in tracks:
            cand = min(candidates[k] + cached[k], key=lambda p: p.gamma, default=best[k])
            if cand.gamma < best[k].gamma:
                best[k] = cand
            else:
                step[k] = (step[k][0] / 2, step[k][1] / 2)
    return {k: CompassResult(best[k], tuple(points[k])) for k in tracks}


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
    _WORKER["problems"] = {}


def _problem(variant: str) -> GriddedProblem:
    probs: dict[str, GriddedProblem] = _WORKER["problems"]
    if variant not in probs:
        cfg: SynthesisConfig = _WORKER["cfg"]
        k = _WORKER["points"]
        probs[variant] = GriddedProblem(cfg.setup(Variant(variant), (k, k, 1)))
    return probs[variant]


def evaluate_point(task: Task) -> LambdaPoint:
    """Solve LMI (19) at one lambda pair and certify with numpy (runs in a worker)."""
    variant, lam2, lam3 = task
    pr = _problem(str(variant))
    r = pr.solve(lam2, lam3)
    gamma = math.inf
    if r.values is not None and r.outcome is not SolveOutcome.INFEASIBLE:
        c = certify_on_grid(pr.setup, r.values, lam2, lam3)
        if c.ok:
            gamma = c.gamma
    return LambdaPoint(str(variant), lam2, lam3, gamma, r.status[:60], r.solve_time_s)


def lambda_search(cfg: SynthesisConfig, variants: list[str], show_progress: bool = True,
                  workers: int | None = None) -> dict[str, SearchResult]:
    """Coarse (lambda2, lambda3) grid per variant, then compass-search refinement of the best."""
    s = cfg.model.lambda_search
    l2_axis, l3_axis = lambda_axes(cfg)
    nw = workers if workers is not None else s.workers
    t0 = time.perf_counter()
    extra = [PAPER_LAMBDAS] if s.include_paper_point else []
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
        found = compass_search(evaluate, l2_axis, l3_axis, s.refine_iterations, tracks=variants,
                               extra_points=extra, on_cached=bar.update)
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
