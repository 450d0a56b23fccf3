"""The estimation study: its tables against hand-made per-patient tables, the criterion, and one
small end-to-end run of ``map-testbed estimation`` (cohorts, report, figures)."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from map_interfaces.errors import CohortError
from scenarios.cli import main
from scenarios.studies.estimation import (
    EstimationStudySpec,
    accuracy_rows,
    cost_rows,
    criterion,
    jump_rows,
)


def _paired(iae_est: list[float], below_est: list[float],
            iae_exact: list[float] | None = None) -> pd.DataFrame:
    """Three patients of one scenario and controller: oracle IAE 100, 200, 400; the estimate
    runs' IAE and time below 65 mmHg as given (oracle 0 s, 10 s, 0 s); with ``iae_exact`` also
    exact-oracle runs (time below 65 mmHg 0 s, overshoot 1.5 %)."""
    rows = []
    exact = iae_exact or [math.nan] * 3
    for p, (io, ie, bo, be, ix) in enumerate(zip([100.0, 200.0, 400.0], iae_est, [0.0, 10.0, 0.0],
                                                 below_est, exact, strict=True)):
        runs = [(0.0, io, bo, "paper_tracking"), (1.0, ie, be, "paper_tracking-estimator")]
        if iae_exact is not None:
            runs.append((0.0, ix, 0.0, "paper_tracking-exact"))
        for source, iae, below, scenario in runs:
            rows.append({"scenario": scenario, "controller": "lpv", "patient": p,
                         "scheduled_on_estimator": source, "iae_mmhg_s": iae,
                         "max_overshoot_pct": 1.5 if scenario.endswith("-exact") else 1.0 + source,
                         "time_below_hypotension_s": below,
                         "est_K_err_median_pct": 2.0 * p if source else math.nan,
                         "est_T_err_median_pct": 1.0, "est_tau_err_median_s": 3.0,
                         "est_K_coverage_fraction": 1.0, "est_T_coverage_fraction": 0.5,
                         "est_tau_coverage_fraction": 1.0, "est_K_converge_s": 10.0,
                         "est_T_converge_s": math.nan if p == 0 else 5.0,
                         "est_tau_converge_s": 0.0})
    return pd.DataFrame(rows)


def test_cost_rows_pair_each_patient_with_its_oracle_run() -> None:
    (row,) = cost_rows(_paired([110.0, 200.0, 300.0], [0.0, 10.0, 0.0]))
    assert row["scenario"] == "paper_tracking" and row["n"] == 3
    assert (row["iae_oracle"], row["iae_est"]) == (200.0, 200.0)
    assert row["ratio_med"] == pytest.approx(1.0)  # ratios 1.1, 1.0, 0.75
    assert row["ratio_p90"] == pytest.approx(1.08) and row["ratio_max"] == pytest.approx(1.1)
    assert (row["overshoot_oracle"], row["overshoot_est"]) == (1.0, 2.0)
    assert (row["below_oracle_s"], row["below_est_s"], row["runs_longer_below"]) == (10.0, 10.0, 0)
    # no exact-oracle runs: the oracle is the truth
    assert not row["exact"] and row["ratio_med_truth"] == row["ratio_med"]
    assert row["truth_over_oracle_med"] == 1.0


def test_cost_rows_compare_with_the_exact_oracle_where_there_is_one() -> None:
    df = _paired([110.0, 200.0, 300.0], [0.0, 10.0, 0.0], iae_exact=[100.0, 250.0, 600.0])
    (row,) = cost_rows(df)
    assert row["exact"] and row["n"] == 3
    assert row["ratio_med"] == pytest.approx(1.0)  # against the oracle: 1.1, 1.0, 0.75
    assert row["ratio_med_truth"] == pytest.approx(0.8)  # against the truth: 1.1, 0.8, 0.5
    assert row["truth_over_oracle_med"] == pytest.approx(1.25)  # 1.0, 1.25, 1.5
    assert (row["iae_oracle"], row["iae_oracle_truth"]) == (200.0, 250.0)
    assert row["overshoot_oracle_truth"] == 1.5
    # patient 1 is 10 s below 65 mmHg on estimates, 0 s on the exact oracle
    assert (row["runs_longer_below_truth"], row["max_longer_below_s_truth"]) == (1, 10.0)
    assert row["runs_longer_below"] == 0
    assert accuracy_rows(df)[0]["n"] == 3  # the exact runs are not estimator runs
    verdict = criterion({3001: [row]}, against="truth")
    assert verdict is not None and not verdict.holds
    assert verdict.failures == ("seed 3001, paper_tracking: 1 runs longer below 65 mmHg "
                                "(at most 10 s)",)
    assert criterion({3001: [row]}).holds  # type: ignore[union-attr]
    with pytest.raises(CohortError, match="against"):
        criterion({3001: [row]}, against="oracles")


def test_accuracy_rows_summarise_the_estimator_runs_only() -> None:
    (row,) = accuracy_rows(_paired([110.0, 200.0, 300.0], [0.0, 10.0, 0.0]))
    assert row["scenario"] == "paper_tracking-estimator" and row["n"] == 3
    assert row["K_med"] == 2.0 and row["K_p90"] == pytest.approx(3.6)  # 0, 2, 4
    assert row["T_cov"] == 0.5 and row["T_conv_s"] == 5.0
    assert row["T_conv_share"] == pytest.approx(2 / 3)


def test_the_criterion_judges_the_best_lpv() -> None:
    ok = {3001: cost_rows(_paired([110.0, 200.0, 300.0], [0.0, 10.0, 0.0]))}
    verdict = criterion(ok)
    assert verdict is not None and verdict.controller == "lpv" and verdict.holds
    worse = {3001: cost_rows(_paired([130.0, 240.0, 480.0], [0.0, 10.0, 5.0]))}
    verdict = criterion(worse)
    assert verdict is not None and not verdict.holds
    assert any("median IAE ratio 1.200" in f for f in verdict.failures)
    assert any("1 runs longer below 65 mmHg" in f for f in verdict.failures)


def test_jump_rows() -> None:
    df = pd.DataFrame([{"scenario": "delay_jump_up", "controller": "pi", "patient": p,
                        "jump_tau_before_s": 20.0, "jump_tau_after_s": 40.0,
                        "jump_err_before_median_s": 1.0, "jump_err_first_window_median_s": 9.0,
                        "jump_err_later_median_s": 2.0,
                        "jump_reconverge_s": math.nan if p else 300.0} for p in range(2)])
    (row,) = jump_rows(df)
    assert (row["tau_before"], row["tau_after"], row["reconverged"], row["reconverge_s"]) == \
        (20.0, 40.0, 1, 300.0)


def test_bad_study_settings() -> None:
    with pytest.raises(CohortError, match="seeds"):
        EstimationStudySpec(n_patients=2, seeds=())
    with pytest.raises(CohortError, match="jump_patients"):
        EstimationStudySpec(n_patients=2, seeds=(3001,), jump_patients=-1)


@pytest.mark.slow
def test_the_command_writes_the_report(tmp_path: Path) -> None:
    out, cohorts = tmp_path / "docs", tmp_path / "cohort"
    code = main(["estimation", "--out", str(out), "--patients", "2", "--seeds", "3001",
                 "--controllers", "lpv,pi", "--jump-patients", "1", "--ablation-patients", "1",
                 "--cohort-dir", str(cohorts), "--workers", "1", "--duration-s", "2700",
                 "--cost-repeats", "1", "--quiet"])
    assert code == 0
    page = (out / "estimation.md").read_text()
    for heading in ("## Summary", "## Seed 3001: accuracy", "## Seed 3001: closed loop",
                    "## Delay jump", "## Without the drift priors (tuning seed)",
                    "Criterion against the scenario's oracle", "criterion against the truth",
                    "--patients 2 --seeds 3001"):
        assert heading in page, heading
    for png in ("estimation_errors_seed3001", "estimation_iae_ratio_seed3001",
                "estimation_example", "estimation_jump_example"):
        assert (out / "figures" / f"{png}.png").stat().st_size > 10_000, png
    runs = list((cohorts / "seed3001" / "runs").rglob("p*.json"))
    # patients x (scenarios x sources + the exact oracle of paper_delay_underestimate) x laws
    assert len(runs) == 2 * (3 * 2 + 1) * 2
