"""Cohort studies: patient scenarios, resumability, Dask determinism, statistics, CLI."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lpv_controller_node.gain_grid import GainGrid
from map_interfaces.errors import CohortError
from map_interfaces.scenario import load_scenario
from map_patient_node.coefficients import draw_cohort
from map_patient_node.step import build_patient, patient_coefficients
from scenarios.studies.cohort import (
    DEFAULT_CONTROLLERS,
    CohortSpec,
    MetricSpec,
    oscillation_crossings,
    patient_scenario,
    run_cohort,
    task_path,
)
from scenarios.studies.cohort_summary import paired_comparison, wilson_interval
from scenarios.studies.commands import add_subcommands
from scenarios.studies.envelope import design_envelope, exposure_flags

SHORT = 240.0  # [s] run length in these tests: enough for a reference step at 120 s


def _spec(n: int, **kw: object) -> CohortSpec:
    args: dict[str, object] = {"scenarios": ("paper_tracking", "paper_delay_underestimate"),
                               "n_patients": n, "seed": 7, "duration_s": SHORT,
                               "controllers": ("lpv", "pi")}
    args.update(kw)
    return CohortSpec(**args)  # type: ignore[arg-type]


# --- statistics ------------------------------------------------------------------------------------

def test_wilson_interval_matches_the_score_test_inversion() -> None:
    # Independent reference: the interval is {p : (p^ - p)^2 <= z^2 p (1 - p) / n}, i.e. the roots
    # of (1 + z^2/n) p^2 - (2 p^ + z^2/n) p + p^2 = 0.
    z = 1.959963984540054
    for k, n in ((8, 10), (0, 12), (12, 12), (37, 50), (1, 3)):
        ph = k / n
        roots = np.sort(np.roots([1 + z * z / n, -(2 * ph + z * z / n), ph * ph]).real)
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(max(roots[0], 0.0), abs=1e-12)
        assert hi == pytest.approx(min(roots[1], 1.0), abs=1e-12)
    # Textbook value for 8/10 at 95 %: [0.4902, 0.9433].
    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    # Closed form at k = 0: upper = z^2 / (n + z^2).
    assert wilson_interval(0, 20)[1] == pytest.approx(z * z / (20 + z * z))
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 3)


def test_paired_comparison_counts_wins_ties_and_unreached() -> None:
    rows = []
    lpv = [1.0, 2.0, np.nan, 5.0, np.nan]
    pi = [2.0, 2.0, 3.0, np.nan, np.nan]  # win, tie, loss (n/r), win (PI n/r), tie (both n/r)
    for i, (a, b) in enumerate(zip(lpv, pi, strict=True)):
        rows.append({"scenario": "s", "controller": "lpv", "patient": i, "m_s": a, "band": a})
        rows.append({"scenario": "s", "controller": "pi", "patient": i, "m_s": b, "band": b})
    df = pd.DataFrame(rows)
    lower, higher = paired_comparison(df, [MetricSpec("m_s", "m"), MetricSpec("band", "b", True)])
    assert (lower.wins, lower.ties, lower.losses, lower.n) == (2, 2, 1, 5)
    assert (lower.ci_low, lower.ci_high) == wilson_interval(2, 5)
    assert (lower.not_reached, lower.baseline_not_reached) == (2, 2)
    # Higher is better: 1 < 2 is a loss, n/r is the worst value.
    assert (higher.wins, higher.ties, higher.losses) == (1, 2, 2)


def test_oscillation_crossings_counts_reference_crossings() -> None:
    t = np.arange(0.0, 600.0)
    r = np.where(t < 100, 70.0, 80.0)
    monotone = np.where(t < 100, 70.0, 80.0 - 10.0 * np.exp(-(t - 100) / 30.0))
    assert oscillation_crossings(t, monotone, r) == 0
    # A damped oscillation around 80 whose amplitude stays above 1 mmHg for 4 half periods.
    omega, decay = 2 * np.pi / 100.0, 100.0
    osc = np.where(t < 100, 70.0, 80.0 - 10.0 * np.exp(-(t - 100) / decay) * np.cos(omega * (t - 100)))
    amplitude_half_periods = [10.0 * np.exp(-50.0 * k / decay) for k in range(20)]
    expected = sum(1 for a in amplitude_half_periods[1:] if a > 1.0)
    assert oscillation_crossings(t, osc, r) == expected


def _crossings_one_by_one(y: np.ndarray, r: np.ndarray, band: float) -> int:
    """The definition, sample by sample: a change of side of the band, counted per segment."""
    e = y - r
    starts = [0, *(np.flatnonzero(np.diff(r) != 0) + 1).tolist(), len(e)]
    count = 0
    for a, b in zip(starts[:-1], starts[1:], strict=False):
        state = 0
        for v in e[a:b]:
            s = 1 if v > band else (-1 if v < -band else 0)
            if s and state and s != state:
                count += 1
            if s:
                state = s
    return count


def test_oscillation_crossings_equals_the_sample_by_sample_definition() -> None:
    rng = np.random.default_rng(4)
    for _ in range(40):
        n = int(rng.integers(1, 300))
        r = np.repeat(rng.choice([70.0, 80.0, 90.0], size=6), n // 6 + 1)[:n]
        y = r + rng.normal(0.0, 1.5, n)
        y[rng.random(n) < 0.02] = np.nan
        for band in (0.0, 1.0):
            assert oscillation_crossings(np.arange(n), y, r, band) == \
                _crossings_one_by_one(y, r, band)


# --- design envelope -------------------------------------------------------------------------------

def test_design_envelope_reads_the_grid_and_falls_back_to_defaults(test_grid: GainGrid) -> None:
    env = design_envelope(test_grid)
    assert env.K_range_mmhg_h_per_ml == (0.2, 0.8) and env.T_range_s == (100.0, 400.0)
    assert env.max_dK_dt_mmhg_h_per_ml_per_s == 2e-4 and "synthesis config" in env.sources["dK_dt"]
    grid = GainGrid(test_grid.K_axis_mmhg_h_per_ml, test_grid.T_axis_s, test_grid.tau_axis_s,
                    test_grid.gains, design={"rate_bounds": {"K": 5e-4, "T": 0.1}})
    env = design_envelope(grid)
    assert env.max_dK_dt_mmhg_h_per_ml_per_s == 5e-4 and env.max_dT_dt_s_per_s == 0.1
    assert env.sources["dK_dt"] == "gain-grid design.rate_bounds.K"
    flags = exposure_flags({"K_min_mmhg_h_per_ml": 0.15, "K_max_mmhg_h_per_ml": 0.5, "T_min_s": 150,
                            "T_max_s": 150, "tau_min_s": 0, "tau_max_s": 70,
                            "max_abs_dK_dt_mmhg_h_per_ml_per_s": 6e-4, "max_abs_dT_dt_s_per_s": 0.01,
                            "max_abs_dtau_dt_s_per_s": 0.1}, env)
    assert flags["outside_box_K"] and not flags["outside_box_T"] and not flags["outside_box_tau"]
    assert flags["outside_design_box"] and flags["exceeds_dK_dt"] and not flags["exceeds_dT_dt"]


# --- patient scenarios -----------------------------------------------------------------------------

def test_patient_scenario_is_cohort_patient_i_and_keeps_other_settings() -> None:
    cohort = draw_cohort(6, seed=11)
    for i in (0, 5):
        sc = patient_scenario("paper_delay_underestimate", i, 11)
        assert patient_coefficients(sc) == cohort[i][0]
        assert sc.patient.delay_scale == load_scenario("paper_delay_underestimate").patient.delay_scale
        assert build_patient(sc).scheduling().K_mmhg_h_per_ml == pytest.approx(
            cohort[i][0].k0_mmhg_h_per_ml)
    with pytest.raises(CohortError, match="patient_index"):
        patient_scenario("paper_tracking", -1, 0)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"n_patients": 0}, "patients"),
    ({"controllers": ("lpv", "mpc")}, "controllers"),
    ({"controllers": ("pi", "pi")}, "controllers"),
    ({"seed": -1}, "seed"),
    ({"duration_s": 0.0}, "duration_s"),
])
def test_cohort_spec_rejects_bad_input(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(CohortError, match=f"^{field}:"):
        _spec(2, **kwargs)


# --- runs, resume, Dask ----------------------------------------------------------------------------

@pytest.mark.slow
def test_resume_executes_only_unfinished_tasks(tmp_path: Path, test_grid: GainGrid) -> None:
    spec = _spec(3)
    out = tmp_path / "c"
    first = run_cohort(spec, out, gain_grid=test_grid, in_process=True, progress=False, max_tasks=5)
    assert (first.n_tasks, first.n_executed, first.n_skipped) == (12, 5, 0)
    assert first.table is None and len(first.missing) == 7  # interrupted: no table yet
    second = run_cohort(spec, out, gain_grid=test_grid, in_process=True, progress=False)
    assert (second.n_executed, second.n_skipped) == (7, 5) and second.table is not None
    assert run_cohort(spec, out, gain_grid=test_grid, in_process=True, progress=False).n_executed == 0
    # A lost file and a truncated file are re-run; nothing else is.
    task_path(out, "paper_tracking", "pi", 1).unlink()
    broken = task_path(out, "paper_delay_underestimate", "lpv", 2)
    broken.write_text(broken.read_text()[:50])
    third = run_cohort(spec, out, gain_grid=test_grid, in_process=True, progress=False)
    assert third.n_executed == 2
    # Growing the cohort runs only the new patient (patients are prefix-stable).
    grown = run_cohort(_spec(4), out, gain_grid=test_grid, in_process=True, progress=False)
    assert grown.n_executed == 4
    # A changed setting (the run length) invalidates every file.
    changed = run_cohort(_spec(4, duration_s=SHORT + 60), out, gain_grid=test_grid, in_process=True,
                         progress=False)
    assert changed.n_executed == 16
    # The resumed table equals an uninterrupted run's.
    fresh = run_cohort(spec, tmp_path / "fresh", gain_grid=test_grid, in_process=True, progress=False)
    assert third.table is not None and fresh.table is not None
    pd.testing.assert_frame_equal(third.table, fresh.table)
    assert sorted(third.table["patient"].unique()) == [0, 1, 2]


@pytest.mark.slow
def test_two_dask_workers_give_identical_tables(tmp_path: Path, test_grid: GainGrid) -> None:
    spec = CohortSpec(n_patients=3, seed=3, duration_s=SHORT,  # the three paper scenarios
                      controllers=("lpv", "pi"))
    one = run_cohort(spec, tmp_path / "w1", gain_grid=test_grid, workers=1, progress=False)
    two = run_cohort(spec, tmp_path / "w2", gain_grid=test_grid, workers=2, progress=False)
    assert one.complete and two.complete and one.n_executed == two.n_executed == 18
    assert (tmp_path / "w1" / "per_patient.csv").read_bytes() == \
        (tmp_path / "w2" / "per_patient.csv").read_bytes()
    a = pd.read_parquet(tmp_path / "w1" / "per_patient.parquet")
    b = pd.read_parquet(tmp_path / "w2" / "per_patient.parquet")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    serial = run_cohort(spec, tmp_path / "s", gain_grid=test_grid, in_process=True, progress=False)
    assert serial.table is not None
    pd.testing.assert_frame_equal(serial.table, a, check_exact=True)
    assert len(a) == 18 and set(a["controller"]) == {"lpv", "pi"}


@pytest.mark.slow
def test_user_law_cohort_on_two_workers_equals_one(tmp_path: Path) -> None:
    """A law from a file, with a parameter, on a 2-worker Dask cluster: the workers import it
    by its spec, and the table equals the 1-worker one (and the in-process one)."""
    law = str(Path(__file__).resolve().parents[3] / "examples" / "minimal_law.py") + ":MinimalPI"
    spec = CohortSpec(scenarios=("paper_tracking",), n_patients=4, seed=5, duration_s=SHORT,
                      controllers=("pi", law, "smith-pi"), law_params={law: {"kp": 5.0}})
    one = run_cohort(spec, tmp_path / "w1", workers=1, progress=False)
    two = run_cohort(spec, tmp_path / "w2", workers=2, progress=False)
    assert one.complete and two.complete and two.n_executed == 12 and two.n_failed == 0
    assert (tmp_path / "w1" / "per_patient.csv").read_bytes() == \
        (tmp_path / "w2" / "per_patient.csv").read_bytes()
    assert two.table is not None and set(two.table["controller"]) == {"pi", "MinimalPI", "smith-pi"}
    serial = run_cohort(spec, tmp_path / "s", in_process=True, progress=False)
    assert serial.table is not None
    pd.testing.assert_frame_equal(serial.table, two.table, check_exact=True)
    # the parameter reached the workers: kp = 5 is not the default 7
    default = run_cohort(CohortSpec(scenarios=("paper_tracking",), n_patients=1, seed=5,
                                    duration_s=SHORT, controllers=(law,)),
                         tmp_path / "d", in_process=True, progress=False)
    assert default.table is not None
    first = two.table[(two.table["controller"] == "MinimalPI") & (two.table["patient"] == 0)]
    assert float(first["iae_mmhg_s"].iloc[0]) != float(default.table["iae_mmhg_s"].iloc[0])


# --- CLI -------------------------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="map-testbed")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    return parser


def test_cli_rejects_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(["cohort", "--patients", "0", "--out", str(tmp_path)])
    assert exc.value.code == 2 and "--patients: must be a positive integer, got 0" in capsys.readouterr().err
    from scenarios.cli import main

    assert main(["cohort", "--patients", "2", "--controllers", "lpv,mpc", "--out",
                 str(tmp_path)]) == 2
    assert "controller 'mpc': not a known law" in capsys.readouterr().err
    assert main(["cohort", "nope", "--patients", "2", "--out", str(tmp_path)]) == 2
    assert "'nope'" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_cohort_writes_tables_plots_and_summary(tmp_path: Path, test_grid_path: Path) -> None:
    out = tmp_path / "cohort"
    args = _parser().parse_args([
        "cohort", "paper_tracking,paper_disturbance_noise", "--patients", "2", "--seed", "4",
        "--out", str(out), "--gain-grid", str(test_grid_path), "--duration-s", "1200",
        "--in-process", "--quiet"])
    assert args.func(args) == 0
    for name in ("per_patient.csv", "per_patient.parquet", "cohort_summary.md", "cohort_summary.json",
                 "cohort_paper_tracking.png", "cohort_paper_disturbance_noise.png", "cohort_rates.png"):
        assert (out / name).stat().st_size > 0, name
    df = pd.read_csv(out / "per_patient.csv")
    # the default laws (the paper's LPV, the three classical laws, lpv-2dof, lpv-imc),
    # 2 scenarios x 2 patients
    assert set(df["controller"]) == set(DEFAULT_CONTROLLERS) and len(df) == 4 * len(DEFAULT_CONTROLLERS)
    assert {"outside_design_box", "exceeds_rate_bounds", "iae_mmhg_s"} <= set(df)
    summary = json.loads((out / "cohort_summary.json").read_text())
    assert "Wilson" in summary["interval"]
    iae = [p for p in summary["paired"] if p["metric"] == "iae_mmhg_s"]
    assert sorted((p["scenario"], p["controller"], p["baseline"]) for p in iae) == [
        (s, c, "pi") for s in ("paper_disturbance_noise", "paper_tracking")
        for c in sorted(set(DEFAULT_CONTROLLERS) - {"pi"})]
    for p in iae:  # the summary agrees with the table
        sub = df[df["scenario"] == p["scenario"]].set_index(["controller", "patient"])["iae_mmhg_s"]
        wins = sum(sub[p["controller"]][i] < sub["pi"][i] for i in (0, 1))
        assert p["wins"] == wins and (p["ci_low"], p["ci_high"]) == pytest.approx(
            wilson_interval(wins, 2))
    exposure = {(e["scenario"], e["controller"]): e for e in summary["exposure"]}
    for (s, c), e in exposure.items():
        sub = df[(df["scenario"] == s) & (df["controller"] == c)]
        assert e["outside_box_patients"] == sub.loc[sub["outside_design_box"], "patient"].tolist()
        assert e["max_abs_dK_dt_observed_mmhg_h_per_ml_per_s"] == pytest.approx(
            sub["max_abs_dK_dt_mmhg_h_per_ml_per_s"].max())
