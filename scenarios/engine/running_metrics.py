"""Run metrics so far, updated one row at a time (the live view's metrics table).

:class:`RunningMetrics` keeps the whole-run quantities of
:func:`scenarios.engine.metrics.compute_metrics` as running sums, so that a viewer sees "IAE so
far" while the run goes on; after the last row its :meth:`~RunningMetrics.snapshot` equals the
whole-run values of ``compute_metrics`` on the same rows (up to summation order, ~1e-12 relative;
``tests/scenarios/engine/test_running_metrics.py``). Like ``compute_metrics`` every quantity is on
the *true* MAP. The per-step quantities (rise, settling, overshoot, steady-state error) need a
finished reference segment: they stay in the result folder's ``metrics.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scenarios.engine.closed_loop import StepRecord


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
    """Running sums behind :class:`MetricsSoFar`; :meth:`add` one row per control period.

    Parameters
    ----------
    period_s:
        Control period h [s] (each row stands for h seconds, as in ``compute_metrics``).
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
        self.t_s = math.nan
        self.samples = 0
        self._abs_error_sum_mmhg = 0.0
        self._in_band = 0
        self._below = 0
        self._rate_sum_ml_per_h = 0.0
        self._rate_change_sq_sum = 0.0
        self._last_rate_ml_per_h = math.nan
        self._max_rate_ml_per_h = -math.inf
        self._map_min_mmhg = math.inf
        self._map_max_mmhg = -math.inf
        self._non_auto = 0
        self._alarms_raised = 0

    def add(self, rec: StepRecord) -> None:
        """Account for one row (true MAP, reference, commanded infusion, mode, alarms raised)."""
        y, u = rec.map_true_mmhg, rec.infusion_ml_per_h
        err = abs(rec.reference_mmhg - y)
        self.t_s = rec.t_s
        self.samples += 1
        self._abs_error_sum_mmhg += err
        self._in_band += err <= self.target_band_mmhg
        self._below += y < self.hypotension_threshold_mmhg
        self._rate_sum_ml_per_h += u
        if self.samples > 1:
            self._rate_change_sq_sum += (u - self._last_rate_ml_per_h) ** 2
        self._last_rate_ml_per_h = u
        self._max_rate_ml_per_h = max(self._max_rate_ml_per_h, u)
        self._map_min_mmhg = min(self._map_min_mmhg, y)
        self._map_max_mmhg = max(self._map_max_mmhg, y)
        self._non_auto += rec.mode != "auto"
        self._alarms_raised += len(rec.alarms.split("|")) if rec.alarms else 0

    def snapshot(self) -> MetricsSoFar:
        """The metrics over the rows so far (NaN before the first row)."""
        n, h = self.samples, self.period_s
        if n == 0:
            nan = math.nan
            return MetricsSoFar(nan, 0, nan, nan, nan, nan, 0.0, nan, nan, nan, nan, 0, 0)
        return MetricsSoFar(
            t_s=self.t_s, samples=n,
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
