"""Issue-10 criteria of the lpv-2dof report, judged on a hand-made cohort table."""

from __future__ import annotations

import pandas as pd

from scenarios.studies.cohort_summary import all_paired
from scenarios.studies.two_dof_report import criteria_rows


def _table(iae_new: list[float], iae_pi: list[float], drug_new: float) -> pd.DataFrame:
    rows = []
    for sc in ("paper_tracking", "paper_disturbance_noise", "paper_delay_underestimate"):
        for i, (a, b) in enumerate(zip(iae_new, iae_pi, strict=True)):
            base = {"scenario": sc, "patient": i, "time_below_hypotension_s": 0.0,
                    "oscillation_crossings": 0.0, "complete": True}
            rows.append({**base, "controller": "lpv-2dof", "iae_mmhg_s": a,
                         "max_overshoot_pct": 1.0, "total_drug_ml": drug_new})
            rows.append({**base, "controller": "pi", "iae_mmhg_s": b,
                         "max_overshoot_pct": 5.0, "total_drug_ml": 10.0})
    df = pd.DataFrame(rows)
    for c in ("mean_rise_time_s", "mean_settling_time_s", "mean_steady_state_error_mmhg",
              "post_disturbance_iae_mmhg_s", "time_in_band_fraction",
              "infusion_variability_ml_per_h"):
        df[c] = 1.0
    return df


def _judge(df: pd.DataFrame) -> dict[str, bool]:
    summary = {"paired": [r.__dict__ for r in all_paired(df)]}
    return {c: ok for c, _, ok in criteria_rows(df, summary)}


def test_criteria_met_and_lost() -> None:
    good = _judge(_table([1.0, 1.0, 1.0, 3.0, 1.0], [2.0] * 5, drug_new=10.5))
    assert good["paper_tracking: IAE win >= 60 %, median <= PI"]
    assert good["paper_delay_underestimate: overshoot win >= 80 %"]
    assert good["paper_tracking: drug <= +10 %"]
    bad = _judge(_table([3.0, 3.0, 3.0, 1.0, 1.0], [2.0] * 5, drug_new=11.5))
    assert not bad["paper_tracking: IAE win >= 60 %, median <= PI"]  # wins 2/5
    assert not bad["paper_tracking: drug <= +10 %"]
