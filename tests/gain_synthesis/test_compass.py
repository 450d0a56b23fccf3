"""The one compass search (N axes) against a plain reference implementation and known minima."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from gain_synthesis.compass import LAMBDA_AXES, Axis, Task, compass_search, grid, lambda_steps


@dataclass(frozen=True)
class _Point:
    at: tuple[float, ...]
    gamma: float


def _bowl(center: Sequence[float], logs: Sequence[bool]) -> Callable[..., float]:
    """gamma = 1 + sum of squared distances to ``center`` (in log for log axes); inf (not
    certified) where the second coordinate is above 0.55."""
    def gamma(*p: float) -> float:
        if p[1] > 0.55:
            return math.inf
        return 1.0 + sum((math.log(v) - math.log(c)) ** 2 if lg else (v - c) ** 2
                         for v, c, lg in zip(p, center, logs, strict=True))
    return gamma


def _reference(gamma: Callable[..., float], axes: Sequence[Axis], start: list[tuple[float, ...]],
               steps: Sequence[float], iterations: int) -> tuple[_Point, list[_Point]]:
    """The compass search written out plainly (no cache, one track)."""
    pts = [_Point(p, gamma(*p)) for p in start]
    best = min(pts, key=lambda q: q.gamma)
    st = list(steps)
    for _ in range(iterations):
        if not math.isfinite(best.gamma):
            break
        cand = []
        for i, ax in enumerate(axes):
            for d in (1.0, -1.0):
                c = list(best.at)
                c[i] = c[i] * math.exp(d * st[i]) if ax.log else c[i] + d * st[i]
                cand.append(_Point(tuple(c), gamma(*c)))
        pts += cand
        c_best = min(cand, key=lambda q: q.gamma)
        if c_best.gamma < best.gamma:
            best = c_best
        else:
            st = [s / 2 for s in st]
    return best, pts


L2 = tuple(float(v) for v in np.geomspace(12.0, 800.0, 5))
L3 = tuple(float(v) for v in np.linspace(-0.6, 0.6, 5))


def _keys(axes: Sequence[Axis], pts: Sequence[tuple[float, ...]]) -> list[tuple[float, ...]]:
    return [tuple(a.key(v) for a, v in zip(axes, p, strict=True)) for p in pts]


@pytest.mark.parametrize("center", [(97.0, 0.3), (20.0, -0.5), (700.0, 0.0)])
def test_two_axes_match_the_reference_and_reuse_points(center: tuple[float, float]) -> None:
    gamma = _bowl(center, (True, False))
    calls: list[list[Task]] = []

    def evaluate(tasks: list[Task]) -> list[_Point]:
        calls.append(tasks)
        return [_Point(p, gamma(*p)) for _k, p in tasks]

    steps = lambda_steps(L2, L3)
    assert steps == (math.log(L2[1] / L2[0]) / 2, (L3[1] - L3[0]) / 2)
    found = compass_search(evaluate, LAMBDA_AXES, grid(L2, L3), steps, 8)[None]
    best, ref_pts = _reference(gamma, LAMBDA_AXES, grid(L2, L3), steps, 8)
    assert found.best == best and found.best_at == best.at
    keys = _keys(LAMBDA_AXES, found.coordinates)
    assert len(keys) == len(set(keys))  # never re-evaluated
    assert set(keys) == set(_keys(LAMBDA_AXES, [p.at for p in ref_pts]))
    assert len(calls) == 9  # the start grid, then one batch a round
    assert best.gamma <= min(gamma(a, b) for a in L2 for b in L3) and best.gamma < 1.05


def test_three_axes_find_the_minimum_of_a_known_function() -> None:
    """(log lambda2, lambda3, log kappa): the minimum 1 at (150, -0.1, 0.3) to 1e-6, from a coarse
    start grid that does not contain it; the same points as the plain reference."""
    axes = (Axis("lambda2_s", log=True), Axis("lambda3"), Axis("kappa", log=True))
    gamma = _bowl((150.0, -0.1, 0.3), (True, False, True))
    start = grid((20.0, 400.0), (-0.25, 0.25), (0.1, 10.0))
    steps = (math.log(20.0) / 2, 0.25, math.log(100.0) / 2)

    def evaluate(tasks: list[Task]) -> list[_Point]:
        return [_Point(p, gamma(*p)) for _k, p in tasks]

    found = compass_search(evaluate, axes, start, steps, 60)[None]
    best, _ = _reference(gamma, axes, start, steps, 60)
    assert found.best == best
    assert found.best.gamma == pytest.approx(1.0, abs=1e-6)
    lam2, lam3, kappa = found.best_at
    assert lam2 == pytest.approx(150.0, rel=1e-3) and lam3 == pytest.approx(-0.1, abs=1e-3)
    assert kappa == pytest.approx(0.3, rel=1e-3)


def test_tracks_are_independent_and_share_batches() -> None:
    bowls = {"a": _bowl((97.0, 0.3), (True, False)), "b": _bowl((30.0, -0.2), (True, False)),
             "dead": lambda *_p: math.inf}
    calls: list[list[Task]] = []

    def evaluate(tasks: list[Task]) -> list[_Point]:
        calls.append(tasks)
        return [_Point(p, bowls[str(k)](*p)) for k, p in tasks]

    cached: list[int] = []
    start = [*grid(L2, L3), (10.45, -0.55)]
    steps = lambda_steps(L2, L3)
    found = compass_search(evaluate, LAMBDA_AXES, start, steps, 4, tracks=("a", "b", "dead"),
                           on_cached=cached.append)
    for k in ("a", "b"):
        best, _ = _reference(bowls[k], LAMBDA_AXES, start, steps, 4)
        assert found[k].best == best
        assert found[k].points[len(L2) * len(L3)] == _Point((10.45, -0.55),
                                                             bowls[k](10.45, -0.55))
    assert math.isinf(found["dead"].best.gamma)
    assert len(found["dead"].points) == len(L2) * len(L3) + 1  # a dead track stops
    assert all({k for k, _p in batch} <= {"a", "b"} for batch in calls[1:])
    assert len(calls) == 5 and len(cached) == 4


def test_a_repeated_start_point_is_evaluated_once() -> None:
    seen: list[tuple[float, ...]] = []

    def evaluate(tasks: list[Task]) -> list[_Point]:
        seen.extend(p for _k, p in tasks)
        return [_Point(p, 1.0 + p[0] ** 2) for _k, p in tasks]

    compass_search(evaluate, (Axis("x"),), [(1.0,), (1.0,), (2.0,)], (0.5,), 0)
    assert seen == [(1.0,), (2.0,)]


def test_steps_and_start_must_match_the_axes() -> None:
    with pytest.raises(ValueError, match="one value per axis"):
        compass_search(lambda t: [], LAMBDA_AXES, [(1.0, 0.0)], (0.1,), 1)
    with pytest.raises(ValueError, match="one value per axis"):
        compass_search(lambda t: [], LAMBDA_AXES, [(1.0,)], (0.1, 0.1), 1)
