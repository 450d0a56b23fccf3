"""The comparison study: R's clauses and the selection on hand-made tables; the pipeline end to
end on a tiny cohort (slow)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from map_interfaces.errors import CohortError
from scenarios.studies.comparison import (
    TRAINING_VARIANTS,
    ComparisonSpec,
    Requirement,
    meets,
    objective,
    paired_win,
    quantiles,
    select,
)


def _table(iae: dict[str, list[float]], overshoot: list[float], tail: int = 0,
           below: float = 0.0, drug: float = 10.0, incomplete: int = 0) -> pd.DataFrame:
    rows = []
    for v in TRAINING_VARIANTS:
        for i, value in enumerate(iae.get(v, iae["tracking"])):
            rows.append({"variant": v, "patient": i, "iae_mmhg_s": value,
                         "max_overshoot_pct": overshoot[i] if v == "underestimate" else 0.0,
                         "tail_oscillation_crossings": tail, "time_below_hypotension_s": below,
                         "total_drug_ml": drug, "unreachable_steps": 0,
                         "complete": not (v == "disturbance" and i < incomplete)})
    return pd.DataFrame(rows)


def test_quantiles_leave_patients_without_a_reachable_step_out_of_the_overshoot() -> None:
    # ten patients, overshoot 0..8 %, and one whose every step is unreachable (NaN)
    q = quantiles(_table({"tracking": [1.0] * 10}, [*range(9), math.nan]))
    assert q["underestimate_overshoot_p90"] == pytest.approx(np.percentile(np.arange(9.0), 90))


def test_each_clause_of_R_and_the_selection() -> None:
    req = Requirement()
    pi = quantiles(_table({"tracking": [100.0] * 5, "disturbance": [200.0] * 5},
                          [20.0] * 5, below=10.0, drug=10.0))
    good = quantiles(_table({"tracking": [80.0] * 5, "disturbance": [190.0] * 5}, [5.0] * 5,
                            below=10.0, drug=10.5))
    assert all(meets(good, pi, req).values())
    assert objective(good, pi) == pytest.approx(0.8 + 0.95)
    fast_but_overshoots = quantiles(_table({"tracking": [50.0] * 5}, [12.0] * 5, drug=10.0))
    oscillates = quantiles(_table({"tracking": [60.0] * 5}, [1.0] * 5, tail=2))
    hypotensive = quantiles(_table({"tracking": [60.0] * 5}, [1.0] * 5, below=10.2))
    thirsty = quantiles(_table({"tracking": [60.0] * 5}, [1.0] * 5, drug=11.1))
    assert not meets(fast_but_overshoots, pi, req)["overshoot"]
    assert not meets(oscillates, pi, req)["oscillation"]
    assert not meets(hypotensive, pi, req)["hypotension"]
    assert not meets(thirsty, pi, req)["drug"]
    lost = quantiles(_table({"tracking": [60.0] * 5}, [1.0] * 5, incomplete=1))
    assert not meets(lost, pi, req)["complete"]
    assert all(v for k, v in meets(lost, pi, req).items() if k != "complete")
    training = pd.DataFrame([
        {"law": "x", "params": json.dumps({"k": 1}), "meets_R": False, "J": 0.5},
        {"law": "x", "params": json.dumps({"k": 2}), "meets_R": True, "J": 1.2},
        {"law": "x", "params": json.dumps({"k": 3}), "meets_R": True, "J": 0.9},
        {"law": "y", "params": json.dumps({"k": 1}), "meets_R": False, "J": 0.1}])
    assert select(training) == {"x": {"k": 3}}   # y has no setting under R


def test_wins_are_paired_by_patient() -> None:
    a = pd.DataFrame({"variant": "tracking", "patient": [0, 1, 2, 3], "iae_mmhg_s": [1, 5, 3, 9.0]})
    b = pd.DataFrame({"variant": "tracking", "patient": [3, 2, 1, 0], "iae_mmhg_s": [8, 4, 6, 2.0]})
    w = paired_win(a, b, "tracking")
    assert (w["wins"], w["n"]) == (3, 4) and w["ci"][0] < 0.75 < w["ci"][1]


def test_the_training_seed_is_never_a_reporting_seed() -> None:
    with pytest.raises(CohortError, match="reporting_seeds"):
        ComparisonSpec(training_seed=5000, reporting_seeds=(5000, 5101))


@pytest.mark.slow
@pytest.mark.xdist_group("batch_kernels")  # the batched engine: compiled once (test_equivalence)
def test_compare_runs_end_to_end_and_writes_the_page(tmp_path: Path) -> None:
    from scenarios.cli import main

    out = tmp_path / "docs"
    code = main(["compare", "--out", str(out), "--cohort-dir", str(tmp_path / "runs"),
                 "--train-patients", "1", "--report-patients", "1", "--reporting-seeds", "7",
                 "--duration-s", "300", "--quick", "--workers", "1", "--quiet"])
    assert code == 0
    page = (out / "comparison.md").read_text()
    assert "## Reporting seed 7" in page and "The requirement R" in page
    assert (out / "figures" / "comparison_fronts.png").stat().st_size > 10_000
