"""The whole-run metrics of a run, accumulated: the one implementation behind ``metrics.json``
and the live view's metrics table.

:class:`RunningMetrics` keeps each whole-run quantity (IAE, time in the target band, time below
the hypotension threshold, drug, infusion variability, highest rate, MAP range, samples not in
AUTO) as a running sum or extreme. The terms of a row are written once (:func:`row_terms`,
:func:`rate_change_sq`, :func:`not_auto_count`, :func:`alarm_count`), the running state is updated in
one place (``_fold``) and the quantities are formed in one place (:meth:`~RunningMetrics.snapshot`).
Rows come in two ways: :meth:`~RunningMetrics.add_many` takes columns (numpy, one pass per
quantity) and :meth:`~RunningMetrics.add` one row (the live view: one row per control period, in
plain floats, as cheap as the sums themselves).

:func:`scenarios.engine.metrics.compute_metrics` adds a whole run in one call and takes the
snapshot, so the numbers of ``metrics.json`` are the accumulator's by construction (numpy's sum
of the run is the only addition: bit for bit the whole-run sums). The live view adds row by row,
so its last snapshot differs from them only by the summation order (~1e-12 relative), and does
not depend on when it is looked at. Every quantity is on the *true* MAP. The per-step
quantities (rise, settling, overshoot, steady-state error) need a finished reference segment:
they stay in :mod:`scenarios.engine.metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from scenarios.engine.closed_loop import StepRecord

#: A float (one row) or a float array (many rows): the row terms are the same expressions.
Value = TypeVar("Value", float, np.ndarray)


def row_terms(map_true_mmhg: Value, reference_mmhg: Value, target_band_mmhg: float,
              hypotension_threshold_mmhg: float) -> tuple[Value, Any, Any]:
    """|r - MAP| [mmHg], whether it is within the band, whether MAP is below the threshold."""
    err = abs(reference_mmhg - map_true_mmhg)
    return err, err <= target_band_mmhg, map_true_mmhg < hypotension_threshold_mmhg


def rate_change_sq(rate_ml_per_h: Value, previous_rate_ml_per_h: Value) -> Value:
    """The squared change of the rate from the row before [(ml/h)^2] (infusion variability)."""
    return (rate_ml_per_h - previous_rate_ml_per_h) ** 2


def not_auto_count(modes: Sequence[str]) -> int:
    """Rows whose controller mode is not AUTO."""
    return len(modes) - modes.count("auto")


def alarm_count(alarms: str) -> int:
    """Alarms raised at the row ('|'-separated kinds, '' = none)."""
    return len(alarms.split("|")) if alarms else 0


def _nan_max(a: float, b: float) -> float:
    """The larger of ``a`` and ``b``, NaN if either is (as ``np.maximum``, as ``np.max`` of a run)."""
    return b if b > a or b != b else a


def _nan_min(a: float, b: float) -> float:
    """The smaller of ``a`` and ``b``, NaN if either is (as ``np.minimum``)."""
    return b if b < a or b != b else a


class _Rows(NamedTuple):
    """Rows reduced to what the running state takes (sums, counts, extremes, the last rate)."""

    n: int
    t_last_s: float
    abs_error_mmhg: float
    in_band: int
    below: int
    rate_ml_per_h: float
    rate_change_sq: float
    rate_last_ml_per_h: float
    rate_max_ml_per_h: float
    map_min_mmhg: float
    map_max_mmhg: float
    non_auto: int
    alarms: int


@dataclass(frozen=True)
class MetricsSoFar:
    """Whole-run metrics over the rows seen so far (names as in ``metrics.json``)."""

    t_s: float
    samples: int
    iae_mmhg_s: float
    time_in_band_fraction: float
    time_in_band_s: float
    time_below_hypotension_s: float
    total_drug_ml: float
    infusion_variability_ml_per_h: float
    max_infusion_ml_per_h: float
    map_min_mmhg: float
    map_max_mmhg: float
    non_auto_samples: int
    alarms_raised: int


class RunningMetrics:
    """Running sums behind :class:`MetricsSoFar`: :meth:`add` one row per control period, or
    :meth:`add_many` rows at once.

    Parameters
    ----------
    period_s:
        Control period h [s] (each row stands for h seconds).
    target_band_mmhg:
        Half-width of the target band around the reference [mmHg].
    hypotension_threshold_mmhg:
        MAP below this counts as hypotension [mmHg].
    """

    def __init__(self, period_s: float, *, target_band_mmhg: float = 5.0,
                 hypotension_threshold_mmhg: float = 65.0) -> None:
        self.period_s = period_s
        self.target_band_mmhg = target_band_mmhg
        self.hypotension_threshold_mmhg = hypotension_threshold_mmhg
        self._t_s = math.nan
        self._samples = 0
        # -0.0 is the identity of float addition (0.0 + -0.0 would be 0.0): the first batch's
        # numpy sum is kept bit for bit
        self._abs_error_sum_mmhg = -0.0
        self._rate_sum_ml_per_h = -0.0
        self._rate_change_sq_sum = -0.0
        self._in_band = 0
        self._below = 0
        self._last_rate_ml_per_h = math.nan
        self._max_rate_ml_per_h = -math.inf
        self._map_min_mmhg = math.inf
        self._map_max_mmhg = -math.inf
        self._non_auto = 0
        self._alarms_raised = 0

    def _fold(self, rows: _Rows) -> None:
        """The running state after ``rows`` (the one place it changes)."""
        self._t_s = rows.t_last_s
        self._samples += rows.n
        self._abs_error_sum_mmhg += rows.abs_error_mmhg
        self._in_band += rows.in_band
        self._below += rows.below
        self._rate_sum_ml_per_h += rows.rate_ml_per_h
        self._rate_change_sq_sum += rows.rate_change_sq
        self._last_rate_ml_per_h = rows.rate_last_ml_per_h
        self._max_rate_ml_per_h = _nan_max(self._max_rate_ml_per_h, rows.rate_max_ml_per_h)
        self._map_min_mmhg = _nan_min(self._map_min_mmhg, rows.map_min_mmhg)
        self._map_max_mmhg = _nan_max(self._map_max_mmhg, rows.map_max_mmhg)
        self._non_auto += rows.non_auto
        self._alarms_raised += rows.alarms

    def add_many(self, t_s: ArrayLike, map_true_mmhg: ArrayLike, reference_mmhg: ArrayLike,
                 infusion_ml_per_h: ArrayLike, mode: Sequence[str] | None = None,
                 alarms: Sequence[str] | None = None) -> None:
        """Account for rows given as columns: time [s], true MAP and reference [mmHg], commanded
        infusion [ml/h], controller mode (None: all AUTO), alarms raised ('|'-separated)."""
        y = np.asarray(map_true_mmhg, dtype=float)
        if y.size == 0:
            return
        r = np.asarray(reference_mmhg, dtype=float)
        u = np.asarray(infusion_ml_per_h, dtype=float)
        err, inside, below = row_terms(y, r, self.target_band_mmhg,
                                       self.hypotension_threshold_mmhg)
        # the rate changes between the rows, the first from the last row added before
        v = np.concatenate(((self._last_rate_ml_per_h,), u)) if self._samples else u
        self._fold(_Rows(
            int(y.size), float(np.asarray(t_s, dtype=float)[-1]), float(err.sum()),
            int(np.count_nonzero(inside)), int(np.count_nonzero(below)), float(u.sum()),
            float(rate_change_sq(v[1:], v[:-1]).sum()), float(u[-1]), float(u.max()),
            float(y.min()), float(y.max()),
            0 if mode is None else not_auto_count(mode),
            sum(alarm_count(a) for a in (() if alarms is None else alarms))))

    def add(self, rec: StepRecord) -> None:
        """Account for one row (true MAP, reference, commanded infusion, mode, alarms raised)."""
        y, u = rec.map_true_mmhg, rec.infusion_ml_per_h
        err, inside, below = row_terms(y, rec.reference_mmhg, self.target_band_mmhg,
                                       self.hypotension_threshold_mmhg)
        change = rate_change_sq(u, self._last_rate_ml_per_h) if self._samples else 0.0
        self._fold(_Rows(1, rec.t_s, err, int(inside), int(below), u, change, u, u, y, y,
                         not_auto_count((rec.mode,)), alarm_count(rec.alarms)))

    def snapshot(self) -> MetricsSoFar:
        """The metrics over the rows so far (NaN before the first row).

        IAE = h sum |r - MAP| [mmHg s], time in band = the share (and h times the number) of
        rows with |r - MAP| <= the band, time below = h times the rows with MAP below the
        threshold [s], drug = h sum u / 3600 [ml], variability = RMS of the rate change between
        rows [ml/h] (0 for one row).
        """
        n, h = self._samples, self.period_s
        if n == 0:
            nan = math.nan
            return MetricsSoFar(nan, 0, nan, nan, nan, nan, 0.0, nan, nan, nan, nan, 0, 0)
        return MetricsSoFar(
            t_s=self._t_s, samples=n,
            iae_mmhg_s=self._abs_error_sum_mmhg * h,
            time_in_band_fraction=self._in_band / n,
            time_in_band_s=self._in_band * h,
            time_below_hypotension_s=self._below * h,
            total_drug_ml=self._rate_sum_ml_per_h * h / 3600.0,
            infusion_variability_ml_per_h=math.sqrt(self._rate_change_sq_sum / (n - 1))
            if n > 1 else 0.0,
            max_infusion_ml_per_h=self._max_rate_ml_per_h,
            map_min_mmhg=self._map_min_mmhg, map_max_mmhg=self._map_max_mmhg,
            non_auto_samples=self._non_auto, alarms_raised=self._alarms_raised)
