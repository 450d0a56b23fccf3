"""Metrics so far (the live view's table): closed forms, and the whole-run metrics of
``compute_metrics`` (which folds the same accumulator) after the last row."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.metrics import compute_metrics
from scenarios.engine.running_metrics import RunningMetrics

WHOLE_RUN = ("iae_mmhg_s", "time_in_band_fraction", "time_below_hypotension_s", "total_drug_ml",
             "infusion_variability_ml_per_h", "max_infusion_ml_per_h", "map_min_mmhg",
             "map_max_mmhg", "non_auto_samples")


@pytest.mark.parametrize("name", ["paper_disturbance_noise", "paper_tracking"])
def test_last_snapshot_equals_compute_metrics(name: str) -> None:
    scenario = load_scenario(name).with_overrides(duration_s=900.0)
    records = simulate(scenario, "pi").records
    running = RunningMetrics(scenario.control_period_s,
                             target_band_mmhg=scenario.target_band_mmhg,
                             hypotension_threshold_mmhg=scenario.hypotension_threshold_mmhg)
    for rec in records:
        running.add(rec)
    got = running.snapshot()
    col = {k: np.array([getattr(r, k) for r in records]) for k in
           ("t_s", "map_true_mmhg", "reference_mmhg", "infusion_ml_per_h")}
    want = compute_metrics(col["t_s"], col["map_true_mmhg"], col["reference_mmhg"],
                           col["infusion_ml_per_h"], [r.mode for r in records],
                           period_s=scenario.control_period_s,
                           target_band_mmhg=scenario.target_band_mmhg,
                           hypotension_threshold_mmhg=scenario.hypotension_threshold_mmhg)
    for key in WHOLE_RUN:  # row by row against numpy's sum of the run: the summation order
        assert getattr(got, key) == pytest.approx(getattr(want, key), rel=1e-12, abs=1e-9), key
    batch = RunningMetrics(scenario.control_period_s, target_band_mmhg=scenario.target_band_mmhg,
                           hypotension_threshold_mmhg=scenario.hypotension_threshold_mmhg)
    batch.add_many(col["t_s"], col["map_true_mmhg"], col["reference_mmhg"],
                   col["infusion_ml_per_h"], [r.mode for r in records])
    for key in WHOLE_RUN:  # the same rows at once: compute_metrics' numbers, bit for bit
        assert getattr(batch.snapshot(), key) == getattr(want, key), key
    assert got.samples == len(records) and got.t_s == records[-1].t_s
    assert got.time_in_band_s == pytest.approx(want.time_in_band_fraction * scenario.duration_s)
    assert got.alarms_raised == sum(len(r.alarms.split("|")) for r in records if r.alarms)


def test_closed_form_of_four_rows() -> None:
    """|r - MAP| = 5, 15, 5, 0 mmHg; rates 0, 10, 10, 40 ml/h; h = 2 s."""
    y, r, u = [70.0, 60.0, 80.0, 75.0], [75.0] * 4, [0.0, 10.0, 10.0, 40.0]
    mode = ["auto", "fallback", "auto", "manual"]
    want = {"iae_mmhg_s": 25.0 * 2, "time_in_band_fraction": 0.75, "time_below_hypotension_s": 2.0,
            "total_drug_ml": 60.0 * 2 / 3600, "infusion_variability_ml_per_h": math.sqrt(1000 / 3),
            "max_infusion_ml_per_h": 40.0, "map_min_mmhg": 60.0, "map_max_mmhg": 80.0,
            "non_auto_samples": 2}
    whole = compute_metrics(np.arange(4.0) * 2, np.array(y), np.array(r), np.array(u), mode,
                            period_s=2.0)
    row = simulate(load_scenario("paper_tracking").with_overrides(duration_s=1.0), "pi").records[0]
    running = RunningMetrics(2.0)
    for i in range(4):
        running.add(dataclasses.replace(row, t_s=2.0 * i, map_true_mmhg=y[i], reference_mmhg=r[i],
                                        infusion_ml_per_h=u[i], mode=mode[i],
                                        alarms="a|b" if i == 1 else ""))
        if i == 1:
            running.snapshot()  # a look in between changes nothing
    got = running.snapshot()
    for key, value in want.items():
        assert getattr(whole, key) == pytest.approx(value, rel=1e-15), key
        assert getattr(got, key) == pytest.approx(value, rel=1e-15), key
    assert (got.time_in_band_s, got.samples, got.t_s, got.alarms_raised) == (6.0, 4, 6.0, 2)


def test_batches_give_the_whole_run_up_to_summation_order() -> None:
    scenario = load_scenario("paper_disturbance_noise").with_overrides(duration_s=900.0)
    records = simulate(scenario, "lpv").records
    col = {k: np.array([getattr(r, k) for r in records]) for k in
           ("t_s", "map_true_mmhg", "reference_mmhg", "infusion_ml_per_h")}
    mode = [r.mode for r in records]
    want = RunningMetrics(scenario.control_period_s)
    want.add_many(col["t_s"], col["map_true_mmhg"], col["reference_mmhg"],
                  col["infusion_ml_per_h"], mode)
    got = RunningMetrics(scenario.control_period_s)
    cuts = [0, 1, 2, 50, 333, 334, 700, len(records)]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        got.add_many(*(col[k][a:b] for k in ("t_s", "map_true_mmhg", "reference_mmhg",
                                               "infusion_ml_per_h")), mode[a:b])
    w, g = want.snapshot(), got.snapshot()
    for key in WHOLE_RUN:
        assert getattr(g, key) == pytest.approx(getattr(w, key), rel=1e-12, abs=1e-12), key
    assert (g.samples, g.time_in_band_s, g.non_auto_samples) == (w.samples, w.time_in_band_s,
                                                                w.non_auto_samples)


def test_a_nan_map_is_kept_in_the_range_as_numpy_keeps_it() -> None:
    running = RunningMetrics(1.0)
    running.add_many([0.0, 1.0], [70.0, math.nan], [70.0, 70.0], [1.0, 2.0])
    running.add_many([2.0], [72.0], [70.0], [3.0])
    snap = running.snapshot()
    assert math.isnan(snap.map_min_mmhg) and math.isnan(snap.map_max_mmhg)
    assert snap.max_infusion_ml_per_h == 3.0


def test_snapshot_before_any_row_is_empty() -> None:
    snap = RunningMetrics(1.0).snapshot()
    assert snap.samples == 0 and math.isnan(snap.iae_mmhg_s) and snap.total_drug_ml == 0.0


def test_iae_grows_row_by_row() -> None:
    scenario = load_scenario("paper_tracking").with_overrides(duration_s=900.0)
    running = RunningMetrics(scenario.control_period_s)
    iae = []
    records = simulate(scenario, "pi").records
    for rec in records:
        running.add(rec)
        iae.append(running.snapshot().iae_mmhg_s)
    assert all(b >= a for a, b in zip(iae, iae[1:], strict=False)) and iae[-1] > 0.0
    want = compute_metrics(np.array([r.t_s for r in records]),
                           np.array([r.map_true_mmhg for r in records]),
                           np.array([r.reference_mmhg for r in records]),
                           np.array([r.infusion_ml_per_h for r in records]),
                           period_s=scenario.control_period_s)
    assert iae[-1] == pytest.approx(want.iae_mmhg_s, rel=1e-12)  # one row per batch
