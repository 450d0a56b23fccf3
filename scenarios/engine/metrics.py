"""Closed-loop performance metrics of one run.

Definitions (all on the *true* MAP, so noise does not blur the comparison; the measured MAP is what
the controller sees):

- per reference step (a change of the reference), over the segment until the next change:
  rise time 10 %-90 % of the step, settling time to stay within ``settle_band_mmhg`` (**default**
  2 mmHg) until the segment ends, overshoot beyond the new reference in % of the step size,
  steady-state error = mean |r - MAP| over the segment's last ``steady_window_s`` (**default**
  120 s);
- whole run: IAE = integral |r - MAP| dt [mmHg s], fraction of time within ``target_band_mmhg`` of
  the reference, time below the hypotension threshold (65 mmHg) [s], total drug [ml], infusion
  variability = RMS of the rate change between samples [ml/h], and the number of samples the
  controller was not in AUTO mode (alarms are added by the safety layer).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class StepMetrics:
    t_start_s: float
    from_mmhg: float
    to_mmhg: float
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    steady_state_error_mmhg: float


@dataclass(frozen=True)
class RunMetrics:
    iae_mmhg_s: float
    time_in_band_fraction: float
    time_below_hypotension_s: float
    total_drug_ml: float
    infusion_variability_ml_per_h: float
    max_infusion_ml_per_h: float
    map_min_mmhg: float
    map_max_mmhg: float
    non_auto_samples: int
    mean_rise_time_s: float
    mean_settling_time_s: float
    max_overshoot_pct: float
    mean_steady_state_error_mmhg: float
    steps: list[StepMetrics] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        return {k: _jsonable(v) for k, v in asdict(self).items()}


def _jsonable(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no NaN: "not reached" is null
    return obj


def _step_metrics(t: NDArray[np.float64], y: NDArray[np.float64], r0: float, r1: float,
                  settle_band: float, steady_window: float) -> StepMetrics:
    dr = r1 - r0
    t0 = float(t[0])
    rel = (y - r0) / dr if dr != 0 else np.zeros_like(y)
    rise = math.nan
    i10 = np.flatnonzero(rel >= 0.1)
    i90 = np.flatnonzero(rel >= 0.9)
    if i10.size and i90.size:
        rise = float(t[i90[0]] - t[i10[0]])
    outside = np.flatnonzero(np.abs(y - r1) > settle_band)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == len(y) - 1:
        settling = math.nan  # never settled within the segment
    else:
        settling = float(t[outside[-1] + 1] - t0)
    overshoot = float(max(np.max((y - r1) * np.sign(dr)), 0.0) / abs(dr) * 100.0) if dr else 0.0
    tail = t >= t[-1] - steady_window
    sse = float(np.mean(np.abs(r1 - y[tail])))
    return StepMetrics(t0, r0, r1, rise, settling, overshoot, sse)


def compute_metrics(t_s: NDArray[np.float64], map_true_mmhg: NDArray[np.float64],
                    reference_mmhg: NDArray[np.float64], infusion_ml_per_h: NDArray[np.float64],
                    mode: list[str] | None = None, *, period_s: float,
                    target_band_mmhg: float = 5.0, hypotension_threshold_mmhg: float = 65.0,
                    settle_band_mmhg: float = 2.0, steady_window_s: float = 120.0) -> RunMetrics:
    """Metrics of one run from its sampled series (see the module docstring)."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(map_true_mmhg, dtype=float)
    r = np.asarray(reference_mmhg, dtype=float)
    u = np.asarray(infusion_ml_per_h, dtype=float)
    if t.size == 0:
        nan = math.nan
        return RunMetrics(nan, nan, nan, 0.0, nan, nan, nan, nan, 0, nan, nan, nan, nan)
    err = np.abs(r - y)
    steps: list[StepMetrics] = []
    change = np.flatnonzero(np.diff(r) != 0) + 1
    bounds = [0, *change.tolist(), t.size]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if a == 0:
            continue  # the initial level is not a commanded step
        steps.append(_step_metrics(t[a:b], y[a:b], float(r[a - 1]), float(r[a]),
                                   settle_band_mmhg, steady_window_s))

    def _mean(vals: list[float]) -> float:
        finite = [v for v in vals if math.isfinite(v)]
        return float(np.mean(finite)) if finite else math.nan

    non_auto = sum(1 for m in (mode or []) if m != "auto")
    return RunMetrics(
        iae_mmhg_s=float(np.sum(err) * period_s),
        time_in_band_fraction=float(np.mean(err <= target_band_mmhg)),
        time_below_hypotension_s=float(np.sum(y < hypotension_threshold_mmhg) * period_s),
        total_drug_ml=float(np.sum(u) * period_s / 3600.0),
        infusion_variability_ml_per_h=float(np.sqrt(np.mean(np.diff(u) ** 2))) if u.size > 1 else 0.0,
        max_infusion_ml_per_h=float(np.max(u)),
        map_min_mmhg=float(np.min(y)),
        map_max_mmhg=float(np.max(y)),
        non_auto_samples=non_auto,
        mean_rise_time_s=_mean([s.rise_time_s for s in steps]),
        mean_settling_time_s=_mean([s.settling_time_s for s in steps]),
        max_overshoot_pct=max((s.overshoot_pct for s in steps), default=0.0),
        mean_steady_state_error_mmhg=_mean([s.steady_state_error_mmhg for s in steps]),
        steps=steps,
    )
