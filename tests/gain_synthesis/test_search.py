"""The one compass search against a plain reference implementation and a known minimum."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from gain_synthesis.search import Task, compass_search


@dataclass(frozen=True)
class _Point:
    lambda2_s: float
    lambda3: float
    gamma: float


def _bowl(center: tuple[float, float]):  # noqa: ANN202
    """gamma = 1 + (log l2 - log c2)^2 + (l3 - c3)^2, inf (not certified) for l3 > 0.55."""
    def gamma(l2: float, l3: float) -> float:
        if l3 > 0.55:
            return math.inf
        return 1.0 + (math.log(l2) - math.log(center[0])) ** 2 + (l3 - center[1]) ** 2
    return gamma


def _reference(gamma, l2_axis, l3_axis, iterations):  # noqa: ANN001, ANN202
    """The compass search written out plainly (no cache, one track)."""
    pts = [_Point(a, b, gamma(a, b)) for a in l2_axis for b in l3_axis]
    best = min(pts, key=lambda p: p.gamma)
    s2 = math.log(l2_axis[1] / l2_axis[0]) / 2 if len(l2_axis) > 1 else 0.3
    s3 = (l3_axis[1] - l3_axis[0]) / 2 if len(l3_axis) > 1 else 0.1
    for _ in range(iterations):
        cand = [_Point(best.lambda2_s * math.exp(d2 * s2), best.lambda3 + d3 * s3,
                       gamma(best.lambda2_s * math.exp(d2 * s2), best.lambda3 + d3 * s3))
                for d2, d3 in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        pts += cand
        c = min(cand, key=lambda p: p.gamma)
        if c.gamma < best.gamma:
            best = c
        else:
            s2, s3 = s2 / 2, s3 / 2
    return best, pts


L2 = tuple(float(v) for v in np.geomspace(12.0, 800.0, 5))
L3 = tuple(float(v) for v in np.linspace(-0.6, 0.6, 5))


@pytest.mark.parametrize("center", [(97.0, 0.3), (20.0, -0.5), (700.0, 0.0)])
def test_matches_the_reference_and_reuses_points(center: tuple[float, float]) -> None:
    gamma = _bowl(center)
    calls: list[list[Task]] = []

    def evaluate(tasks: list[Task]) -> list[_Point]:
        calls.append(tasks)
        return [_Point(a, b, gamma(a, b)) for _k, a, b in tasks]

    found = compass_search(evaluate, L2, L3, 8)[None]
    best, ref_pts = _reference(gamma, L2, L3, 8)
    assert found.best == best
    keys = [(round(math.log(p.lambda2_s), 9), round(p.lambda3, 9)) for p in found.points]
    assert len(keys) == len(set(keys))  # never re-evaluated
    ref_keys = {(round(math.log(p.lambda2_s), 9), round(p.lambda3, 9)) for p in ref_pts}
    assert set(keys) == ref_keys
    assert len(calls) == 9  # the coarse grid, then one batch a round
    assert best.gamma <= min(gamma(a, b) for a in L2 for b in L3) and best.gamma < 1.05


def test_tracks_are_independent_and_share_batches() -> None:
    bowls = {"a": _bowl((97.0, 0.3)), "b": _bowl((30.0, -0.2)), "dead": lambda _a, _b: math.inf}
    calls: list[list[Task]] = []

    def evaluate(tasks: list[Task]) -> list[_Point]:
        calls.append(tasks)
        return [_Point(a, b, bowls[str(k)](a, b)) for k, a, b in tasks]

    cached: list[int] = []
    found = compass_search(evaluate, L2, L3, 4, tracks=("a", "b", "dead"),
                           extra_points=[(10.45, -0.55)], on_cached=cached.append)
    for k in ("a", "b"):
        best, _ = _reference(bowls[k], L2, L3, 4)
        # the extra point is worse than the coarse best here, so the searches agree
        assert found[k].best == best
        assert found[k].points[len(L2) * len(L3)] == _Point(10.45, -0.55, bowls[k](10.45, -0.55))
    assert math.isinf(found["dead"].best.gamma)
    assert len(found["dead"].points) == len(L2) * len(L3) + 1  # a dead track stops
    assert all({k for k, _a, _b in batch} <= {"a", "b"} for batch in calls[1:])
    assert len(calls) == 5 and len(cached) == 4
