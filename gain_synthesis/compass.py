"""The one compass search of the synthesis: N axes, a batch of candidates a round, no re-solve.

Every design searches the multipliers of Theorem 2 the same way: evaluate start points, then move
the best point one step along each axis in turn (+axis 0, -axis 0, +axis 1, ...), keep the best
candidate if it improves and halve every step if none does. An axis is searched in log(value)
(lambda2, the integrator-channel scaling kappa) or linearly (lambda3). The gridded and polytopic
designs search (lambda2, lambda3), the band design (lambda2, lambda3, kappa).

Several independent searches ("tracks", e.g. the paper and rigorous variants) run side by side
and each round's candidates of all tracks go to ``evaluate`` in one batch, which may be a plain
loop or a process-pool map. A point evaluated before (same track, same coordinates to 1e-9 in
the search coordinates) is reused, never re-solved. A track whose best point has an infinite
gamma (nothing certified) stops.

This module imports nothing of the designs (no gridded problem, no config), so every design can
use it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

Coordinates = tuple[float, ...]
#: One point to evaluate: (track, coordinates in axis order).
Task = tuple[Hashable, Coordinates]


@dataclass(frozen=True)
class Axis:
    """One search coordinate; ``log``: steps are in log(value) (the values must be positive)."""

    name: str
    log: bool = False

    def moved(self, value: float, step: float) -> float:
        """``value`` moved by ``step`` in the search coordinate."""
        return value * math.exp(step) if self.log else value + step

    def key(self, value: float) -> float:
        """The search coordinate rounded to 1e-9 (the cache key of a point)."""
        return round(math.log(value), 9) if self.log else round(value, 9)

    def half_spacing(self, values: Sequence[float], default: float) -> float:
        """Half the spacing of the first two grid values in the search coordinate (``default``
        for a one-value axis): the first step of a search that starts from that grid."""
        if len(values) < 2:
            return default
        if self.log:
            return math.log(values[1] / values[0]) / 2
        return (values[1] - values[0]) / 2


#: The (lambda2 [s], lambda3) axes of Theorem 2.
LAMBDA_AXES = (Axis("lambda2_s", log=True), Axis("lambda3"))


def lambda_steps(lambda2_axis_s: Sequence[float], lambda3_axis: Sequence[float]
                 ) -> tuple[float, float]:
    """First (lambda2, lambda3) steps of a search from the coarse grid of these axes: half its
    spacing, 0.3 in log lambda2 and 0.1 in lambda3 for a one-point axis."""
    return (LAMBDA_AXES[0].half_spacing(lambda2_axis_s, 0.3),
            LAMBDA_AXES[1].half_spacing(lambda3_axis, 0.1))


class Evaluated(Protocol):
    """What the search reads from an evaluated point (gamma = inf if not certified)."""

    @property
    def gamma(self) -> float: ...


Point = TypeVar("Point", bound=Evaluated)


@dataclass(frozen=True)
class CompassResult(Generic[Point]):
    """Best point of one track, its coordinates, and every point evaluated for it in order
    (start points first) with their coordinates."""

    best: Point
    best_at: Coordinates
    points: tuple[Point, ...]
    coordinates: tuple[Coordinates, ...]


def grid(*axis_values: Sequence[float]) -> list[Coordinates]:
    """Every combination of the values of each axis (the last axis varies fastest)."""
    return [tuple(float(v) for v in p) for p in itertools.product(*axis_values)]


def compass_search(evaluate: Callable[[list[Task]], Sequence[Point]], axes: Sequence[Axis],
                   start: Sequence[Coordinates], steps: Sequence[float], iterations: int,
                   tracks: Sequence[Hashable] = (None,),
                   on_cached: Callable[[int], None] | None = None
                   ) -> dict[Hashable, CompassResult[Point]]:
    """Best of ``start``, then compass rounds halving the steps when no candidate improves.

    Parameters
    ----------
    evaluate:
        Evaluates a batch of tasks (track, coordinates); results in the same order.
    axes:
        The search coordinates (one :class:`Axis` per coordinate of a point).
    start:
        Points evaluated first (for every track); the best of them starts the search.
    steps:
        First step along each axis, in its search coordinate.
    iterations:
        Compass rounds.
    tracks:
        Independent searches evaluated side by side.
    on_cached:
        Called each round with the number of candidates reused from earlier rounds (progress).
    """
    if len(steps) != len(axes) or any(len(p) != len(axes) for p in start):
        raise ValueError(f"steps, start: one value per axis ({len(axes)}) required")

    def key(track: Hashable, p: Coordinates) -> tuple[Hashable, tuple[float, ...]]:
        return track, tuple(a.key(v) for a, v in zip(axes, p, strict=True))

    seen: dict[tuple[Hashable, tuple[float, ...]], Point] = {}
    points: dict[Hashable, list[tuple[Coordinates, Point]]] = {k: [] for k in tracks}

    def run(tasks: list[Task]) -> None:
        """Evaluate the tasks not seen before (once each), in one batch."""
        fresh: dict[tuple[Hashable, tuple[float, ...]], Task] = {}
        for task in tasks:
            if key(*task) not in seen:
                fresh.setdefault(key(*task), task)
        batch = list(fresh.values())
        for (track, p), r in zip(batch, evaluate(batch), strict=True):
            seen[key(track, p)] = r
            points[track].append((p, r))

    run([(k, tuple(p)) for k in tracks for p in start])
    best = {k: min(((tuple(p), seen[key(k, tuple(p))]) for p in start),
                   key=lambda q: q[1].gamma) for k in tracks}
    step = {k: list(steps) for k in tracks}
    moves = [(i, d) for i in range(len(axes)) for d in (1.0, -1.0)]
    for _ in range(iterations):
        candidates: dict[Hashable, list[Coordinates]] = {k: [] for k in tracks}
        for k in tracks:
            at, b = best[k]
            if not math.isfinite(b.gamma):
                continue
            for i, d in moves:
                c = list(at)
                c[i] = axes[i].moved(at[i], d * step[k][i])
                candidates[k].append(tuple(c))
        tasks = [(k, c) for k in tracks for c in candidates[k]]
        if on_cached is not None:
            on_cached(sum(1 for k, c in tasks if key(k, c) in seen))
        run(tasks)
        for k in tracks:
            cand = min(((c, seen[key(k, c)]) for c in candidates[k]),
                       key=lambda q: q[1].gamma, default=best[k])
            if cand[1].gamma < best[k][1].gamma:
                best[k] = cand
            else:
                step[k] = [s / 2 for s in step[k]]
    return {k: CompassResult(best[k][1], best[k][0], tuple(r for _p, r in points[k]),
                             tuple(p for p, _r in points[k])) for k in tracks}
