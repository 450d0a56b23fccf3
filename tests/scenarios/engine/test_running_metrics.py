"""Metrics so far (the live view's table) equal the whole-run metrics after the last row."""

from __future__ import annotations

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
    for key in WHOLE_RUN:
        assert getattr(got, key) == pytest.approx(getattr(want, key), rel=1e-12, abs=1e-9), key
    assert got.samples == len(records) and got.t_s == records[-1].t_s
    assert got.time_in_band_s == pytest.approx(want.time_in_band_fraction * scenario.duration_s)
    assert got.alarms_raised == sum(len(r.alarms.split("|")) for r in records if r.alarms)


def test_snapshot_before_any_row_is_empty() -> None:
    snap = RunningMetrics(1.0).snapshot()
    assert snap.samples == 0 and math.isnan(snap.iae_mmhg_s) and snap.total_drug_ml == 0.0


def test_iae_grows_row_by_row() -> None:
    scenario = load_scenario("paper_tracking").with_overrides(duration_s=900.0)
    running = RunningMetrics(scenario.control_period_s)
    iae = []
    for rec in simulate(scenario, "pi").records:
        running.add(rec)
        iae.append(running.snapshot().iae_mmhg_s)
    assert all(b >= a for a, b in zip(iae, iae[1:], strict=False)) and iae[-1] > 0.0
