"""Closed-loop performance metrics of one run.

Definitions (all on the *true* MAP, so noise does not blur the comparison; the measured MAP is what
the controller sees):

- per reference step (a change of the reference), over the segment until the next change:
  rise time 10 %-90 % of the step, settling time to stay within ``settle_band_mmhg`` (**default**
  2 mmHg) until the segment ends, overshoot (below), steady-state error = mean |r - MAP| over the
  segment's last ``steady_window_s`` (**default** 120 s);
- **overshoot** is measured from where MAP is when the step begins, y0, not from the old
  reference: MAP has to go in the direction s = sign(r1 - y0), and the overshoot counts only once
  it has crossed r1 that way, as 100 max(s (y - r1)) / max(|r1 - y0|, |r1 - r0|) % over the rest
  of the segment (0 if it never crosses). So a patient still below 85 mmHg at a 90 -> 85 step has
  no overshoot, and one that then rises through 85 overshoots upward;
- a step is **reached** when MAP comes within ``REACH_TOLERANCE_MMHG`` of r1 (or crosses it) in
  its segment, and **unreachable** when it is not reached while the pump sits at the limit that
  pushes toward it (``max_rate_ml_per_h`` for s > 0, 0 for s < 0) in at least
  ``UNREACHABLE_AT_LIMIT_SHARE`` of the samples of the segment's last
  ``UNREACHABLE_TAIL_FRACTION``: the law asked for all the pump can give. Such a step has no
  overshoot and is left out of ``max_overshoot_pct`` (NaN when every step is unreachable);
  ``unreachable_steps`` counts them (IAE, time below the threshold and drug keep every step);
- whole run: IAE = integral |r - MAP| dt [mmHg s], fraction of time within ``target_band_mmhg`` of
  the reference, time below the hypotension threshold (65 mmHg) [s], total drug [ml], infusion
  variability = RMS of the rate change between samples [ml/h], and the number of samples the
  controller was not in AUTO mode (alarms are added by the safety layer). These are computed in
  one place, :class:`scenarios.engine.running_metrics.RunningMetrics` (the live view's metrics
  too): :func:`compute_metrics` adds the whole run to it and takes its snapshot.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from map_interfaces.bounds import MAX_RATE_ML_PER_H
from scenarios.engine.formatting import jsonable
from scenarios.engine.running_metrics import RunningMetrics

#: A run's columns by ``timeseries.csv`` name.
Series = dict[str, NDArray[np.float64]]


def scheduled_on_estimator(series: Series) -> bool:
    """The run's controller was scheduled on the estimator (``scheduling_source`` column)."""
    source = series.get("scheduling_source")
    return source is not None and len(source) > 0 and str(source[0]) == "estimator"

#: A step is reached once MAP is within this distance of the new reference [mmHg] (**default**).
REACH_TOLERANCE_MMHG = 0.5
#: An unreachable step: the pump at its pushing limit in this share of the samples ...
UNREACHABLE_AT_LIMIT_SHARE = 0.95
#: ... of the segment's last fraction (module docstring).
UNREACHABLE_TAIL_FRACTION = 0.25


@dataclass(frozen=True)
class StepMetrics:
    t_start_s: float
    from_mmhg: float
    to_mmhg: float
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    steady_state_error_mmhg: float
    start_map_mmhg: float = math.nan  # MAP when the step begins (y0)
    reached: bool = True              # MAP crossed the new reference within the segment
    unreachable: bool = False         # not reached while the pump sat at its pushing limit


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
    unreachable_steps: int = 0

    def to_dict(self) -> dict[str, object]:
        """The metrics as JSON values ("not reached", NaN, is null)."""
        return dict(jsonable(asdict(self)))


def step_overshoot(y: NDArray[np.float64], u: NDArray[np.float64], r0: float, r1: float,
                   max_rate_ml_per_h: float) -> tuple[float, bool, bool]:
    """(overshoot [%], reached, unreachable) of one step's segment (module docstring).

    ``y`` true MAP [mmHg] and ``u`` infusion [ml/h] over the segment, from the step's first
    sample; ``r0``, ``r1`` the old and new reference [mmHg].
    """
    y0 = float(y[0])
    s = 1.0 if r1 > y0 else (-1.0 if r1 < y0 else math.copysign(1.0, r1 - r0))
    past = s * (y - r1)
    crossed = np.flatnonzero(past >= 0.0)
    overshoot = 0.0
    if crossed.size:
        scale = max(abs(r1 - y0), abs(r1 - r0))
        overshoot = float(np.max(past[crossed[0]:])) / scale * 100.0 if scale > 0 else 0.0
    if float(np.max(past)) >= -REACH_TOLERANCE_MMHG:
        return overshoot, True, False
    tail = u[int(math.floor((1.0 - UNREACHABLE_TAIL_FRACTION) * u.size)):]
    limit = max_rate_ml_per_h if s > 0 else 0.0
    at_limit = np.abs(tail - limit) <= 1e-9 * max(max_rate_ml_per_h, 1.0)
    return 0.0, False, bool(tail.size and np.mean(at_limit) >= UNREACHABLE_AT_LIMIT_SHARE)


def _step_metrics(t: NDArray[np.float64], y: NDArray[np.float64], u: NDArray[np.float64],
                  r0: float, r1: float, settle_band: float, steady_window: float,
                  max_rate_ml_per_h: float) -> StepMetrics:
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
    overshoot, reached, unreachable = step_overshoot(y, u, r0, r1, max_rate_ml_per_h)
    tail = t >= t[-1] - steady_window
    sse = float(np.mean(np.abs(r1 - y[tail])))
    return StepMetrics(t0, r0, r1, rise, settling, overshoot, sse, float(y[0]), reached,
                       unreachable)


def compute_metrics(t_s: NDArray[np.float64], map_true_mmhg: NDArray[np.float64],
                    reference_mmhg: NDArray[np.float64], infusion_ml_per_h: NDArray[np.float64],
                    mode: list[str] | None = None, *, period_s: float,
                    target_band_mmhg: float = 5.0, hypotension_threshold_mmhg: float = 65.0,
                    settle_band_mmhg: float = 2.0, steady_window_s: float = 120.0,
                    max_rate_ml_per_h: float = MAX_RATE_ML_PER_H) -> RunMetrics:
    """Metrics of one run from its sampled series (see the module docstring).

    ``max_rate_ml_per_h`` is the pump's upper limit [ml/h] (the scenario's
    ``controller.limits.max_rate_ml_per_h``), which makes a step unreachable.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(map_true_mmhg, dtype=float)
    r = np.asarray(reference_mmhg, dtype=float)
    u = np.asarray(infusion_ml_per_h, dtype=float)
    whole_run = RunningMetrics(period_s, target_band_mmhg=target_band_mmhg,
                               hypotension_threshold_mmhg=hypotension_threshold_mmhg)
    whole_run.add_many(t, y, r, infusion_ml_per_h, mode)
    w = whole_run.snapshot()
    steps: list[StepMetrics] = []
    change = np.flatnonzero(np.diff(r) != 0) + 1
    bounds = [0, *change.tolist(), t.size]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if a == 0:
            continue  # the initial level is not a commanded step
        steps.append(_step_metrics(t[a:b], y[a:b], u[a:b], float(r[a - 1]), float(r[a]),
                                   settle_band_mmhg, steady_window_s, max_rate_ml_per_h))

    def _mean(vals: list[float]) -> float:
        finite = [v for v in vals if math.isfinite(v)]
        return float(np.mean(finite)) if finite else math.nan

    metrics = RunMetrics(
        iae_mmhg_s=w.iae_mmhg_s,
        time_in_band_fraction=w.time_in_band_fraction,
        time_below_hypotension_s=w.time_below_hypotension_s,
        total_drug_ml=w.total_drug_ml,
        infusion_variability_ml_per_h=w.infusion_variability_ml_per_h,
        max_infusion_ml_per_h=w.max_infusion_ml_per_h,
        map_min_mmhg=w.map_min_mmhg,
        map_max_mmhg=w.map_max_mmhg,
        non_auto_samples=w.non_auto_samples,
        mean_rise_time_s=_mean([s.rise_time_s for s in steps]),
        mean_settling_time_s=_mean([s.settling_time_s for s in steps]),
        # no step: 0; every step unreachable: NaN (no step to judge, left out of statistics)
        max_overshoot_pct=max((s.overshoot_pct for s in steps if not s.unreachable),
                              default=math.nan if steps else 0.0),
        mean_steady_state_error_mmhg=_mean([s.steady_state_error_mmhg for s in steps]),
        steps=steps,
        unreachable_steps=sum(s.unreachable for s in steps),
    )
    # no rows at all: no overshoot to speak of either (NaN, as the other metrics of no rows)
    return metrics if t.size else replace(metrics, max_overshoot_pct=math.nan)


# --- the scheduling estimator -------------------------------------------------------------------
#: Convergence tolerances of the estimates: |error| within 15 % (K), 20 % (T), 10 s (tau).
ESTIMATE_TOLERANCES = {"K": 15.0, "T": 20.0, "tau": 10.0}
#: Accuracy is judged after the first 10 minutes of infusion.
WINDOW_AFTER_INFUSION_S = 600.0
#: The infusion starts at the first delivered rate of at least 1 ml/h (the disturbance scenario
#: starts with noise-driven rates of a few 0.01 ml/h).
INFUSION_THRESHOLD_ML_PER_H = 1.0


@dataclass(frozen=True)
class EstimationMetrics:
    """Accuracy of the scheduling estimates against the truth in one run.

    Errors are per-run medians and 90th percentiles over ``t >= infusion start + 10 min`` of
    ``|K_hat - K| / K`` and ``|T_hat - T| / T`` [%] and ``|tau_hat - tau|`` [s] (the estimates
    the controller was scheduled on, projected onto the box). Convergence: the time after the
    infusion start from which the error stays within :data:`ESTIMATE_TOLERANCES` to the end of
    the run (NaN: it never does; strict: a late excursion counts). Coverage: the share of the
    window in which the truth lies within estimate +- 2 sd.
    """

    infusion_start_s: float
    K_err_median_pct: float
    K_err_p90_pct: float
    T_err_median_pct: float
    T_err_p90_pct: float
    tau_err_median_s: float
    tau_err_p90_s: float
    K_converge_s: float
    T_converge_s: float
    tau_converge_s: float
    K_coverage_fraction: float
    T_coverage_fraction: float
    tau_coverage_fraction: float

    def to_dict(self) -> dict[str, object]:
        return dict(jsonable(asdict(self)))


def infusion_start_s(t_s: NDArray[np.float64], rate_ml_per_h: NDArray[np.float64],
                     threshold_ml_per_h: float = INFUSION_THRESHOLD_ML_PER_H) -> float:
    """Time of the first delivered rate of at least ``threshold_ml_per_h`` (inf: never)."""
    idx = np.flatnonzero(np.asarray(rate_ml_per_h, dtype=float) >= threshold_ml_per_h)
    return float(np.asarray(t_s)[idx[0]]) if idx.size else math.inf


def converge_time_s(t_s: NDArray[np.float64], err: NDArray[np.float64], tol: float,
                    t0_s: float) -> float:
    """First time after ``t0_s`` from which ``err <= tol`` to the end, minus ``t0_s`` (NaN if
    the last sample is out)."""
    t = np.asarray(t_s, dtype=float)
    bad = np.flatnonzero((t >= t0_s) & (np.asarray(err) > tol))
    if bad.size == 0:
        return 0.0
    if bad[-1] == t.size - 1:
        return math.nan
    return float(t[bad[-1] + 1] - t0_s)


def estimation_metrics(series: dict[str, NDArray[np.float64]]) -> EstimationMetrics:
    """:class:`EstimationMetrics` of a run's series (the time-series columns)."""
    t = np.asarray(series["t_s"], dtype=float)
    t0 = infusion_start_s(t, series["delivered_ml_per_h"])
    win = t >= t0 + WINDOW_AFTER_INFUSION_S
    values: dict[str, float] = {"infusion_start_s": t0}
    for name, true, est, sd, rel in (
            ("K", "K_mmhg_h_per_ml", "K_est_mmhg_h_per_ml", "K_sd_mmhg_h_per_ml", True),
            ("T", "T_s", "T_est_s", "T_sd_s", True), ("tau", "tau_s", "tau_est_s", "tau_sd_s", False)):
        x, x_hat = np.asarray(series[true], dtype=float), np.asarray(series[est], dtype=float)
        err = np.abs(x_hat - x) / x * 100.0 if rel else np.abs(x_hat - x)
        unit = "pct" if rel else "s"
        values[f"{name}_err_median_{unit}"] = float(np.median(err[win])) if win.any() else math.nan
        values[f"{name}_err_p90_{unit}"] = float(np.percentile(err[win], 90)) if win.any() else math.nan
        values[f"{name}_converge_s"] = (converge_time_s(t, err, ESTIMATE_TOLERANCES[name], t0)
                                        if math.isfinite(t0) else math.nan)
        inside = np.abs(x_hat - x) <= 2.0 * np.asarray(series[sd], dtype=float)
        values[f"{name}_coverage_fraction"] = float(np.mean(inside[win])) if win.any() else math.nan
    return EstimationMetrics(**values)


@dataclass(frozen=True)
class DelayJumpMetrics:
    """The delay estimate around a jump of the true delay at ``jump_s``: median |error| [s]
    before it, over the first ``window_s`` after it and later, and the time after the jump from
    which the error stays within ``tolerance_s`` to the end (NaN: never)."""

    tau_before_s: float
    tau_after_s: float
    err_before_median_s: float
    err_first_window_median_s: float
    err_later_median_s: float
    reconverge_s: float


def delay_jump_metrics(t_s: NDArray[np.float64], tau_s: NDArray[np.float64],
                       tau_est_s: NDArray[np.float64], jump_s: float, window_s: float = 600.0,
                       tolerance_s: float = ESTIMATE_TOLERANCES["tau"]) -> DelayJumpMetrics:
    t = np.asarray(t_s, dtype=float)
    tau, err = np.asarray(tau_s, dtype=float), np.abs(np.asarray(tau_est_s) - np.asarray(tau_s))
    before, first = t < jump_s, (t >= jump_s) & (t < jump_s + window_s)
    later = t >= jump_s + window_s

    def med(mask: NDArray[np.bool_]) -> float:
        return float(np.median(err[mask])) if mask.any() else math.nan

    i = int(np.searchsorted(t, jump_s))
    return DelayJumpMetrics(float(tau[max(i - 1, 0)]), float(tau[min(i, t.size - 1)]),
                            med(before), med(first), med(later),
                            converge_time_s(t, err, tolerance_s, jump_s))
