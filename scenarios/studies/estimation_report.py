"""``docs/estimation.md`` and its figures from an estimation study (``map-testbed estimation``).

The prose explains the estimator (its model, bank, traps and assumptions, with the settings read
from :class:`map_interfaces.estimation.EstimatorConfig`); every number in a table or a summary
line comes from :class:`scenarios.studies.estimation.StudyResult`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from map_interfaces.estimation import EstimatorConfig  # noqa: E402
from map_interfaces.scenario import load_scenario  # noqa: E402
from scenarios.engine.closed_loop import simulate  # noqa: E402
from scenarios.engine.formatting import fixed, interval, md_table, percent  # noqa: E402
from scenarios.engine.plots import plot_estimation  # noqa: E402
from scenarios.studies.cohort import patient_scenario, series_of  # noqa: E402
from scenarios.studies.estimation import (  # noqa: E402
    IAE_RATIO_LIMIT,
    LAW_AGNOSTIC,
    TUNING_SEED,
    StudyResult,
    accuracy_rows,
    base_name,
    cost_rows,
    criterion,
    jump_rows,
    source_of,
)
from scenarios.studies.estimation_design import DESIGN  # noqa: E402


def _ordered(rows: list[dict[str, Any]], scenarios: Sequence[str],
             controllers: Sequence[str]) -> list[dict[str, Any]]:
    """Rows in the study's order: scenarios as given, then controllers as given."""
    def key(r: Mapping[str, Any]) -> tuple[int, str, int]:
        name = base_name(r.get("scenario", r.get("case", "")))
        first = next((i for i, s in enumerate(scenarios) if name.startswith(s)), len(scenarios))
        c = r["controller"]
        return first, name, controllers.index(c) if c in controllers else len(controllers)
    return sorted(rows, key=key)


#: A number with fixed decimals (1 unless given), "n/a" where there is none.
_f = partial(fixed, missing="n/a")


def ablation_label(scenario: str) -> str:
    """``X-estimator`` is the shipped estimator, ``X-law-agnostic`` the one without priors."""
    return f"{base_name(scenario)} (shipped)" if scenario != base_name(scenario) \
        else scenario.replace("-law-agnostic", " (law-agnostic)")


def accuracy_md(rows: Sequence[Mapping[str, Any]], label: Any = base_name) -> list[str]:
    return [*md_table(
        ("scenario", "controller", "n", "K err % med [p90]", "T err % med [p90]",
         "tau err s med [p90]", "cov K / T / tau", "conv K s (share)", "conv T s (share)",
         "conv tau s (share)"),
        [(label(r["scenario"]), r["controller"], str(r["n"]),
          f"{_f(r['K_med'])} [{_f(r['K_p90'])}]", f"{_f(r['T_med'])} [{_f(r['T_p90'])}]",
          f"{_f(r['tau_med'])} [{_f(r['tau_p90'])}]",
          f"{_f(r['K_cov'], 2)} / {_f(r['T_cov'], 2)} / {_f(r['tau_cov'], 2)}",
          *(f"{_f(r[f'{p}_conv_s'], 0)} ({percent(r[f'{p}_conv_share'], missing='n/a')})"
            for p in ("K", "T", "tau")))
         for r in rows]), ""]


def _against(r: Mapping[str, Any], tag: str) -> list[str]:
    """The estimate runs against the reference runs (``tag`` '' oracle, '_truth' exact oracle):
    IAE ratio, overshoot, time below 65 mmHg, runs longer below."""
    return [f"{_f(r[f'ratio_med{tag}'], 3)} [{_f(r[f'ratio_p90{tag}'], 3)}]",
            f"{_f(r[f'overshoot_oracle{tag}'])} / {_f(r['overshoot_est'])}",
            f"{_f(r[f'below_oracle_s{tag}'], 0)} / {_f(r['below_est_s'], 0)}",
            f"{r[f'runs_longer_below{tag}']} ({_f(r[f'max_longer_below_s{tag}'], 0)})"]


def cost_md(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    return [*md_table(
        ("scenario", "controller", "n", "IAE oracle", "IAE estimate", "IAE ratio med [p90]",
         "overshoot % oracle / est", "< 65 mmHg s oracle / est (total)",
         "runs longer < 65 (max extra s)"),
        [(r["scenario"], r["controller"], str(r["n"]), _f(r["iae_oracle"], 0),
          _f(r["iae_est"], 0), *_against(r, "")) for r in rows]), ""]


def truth_md(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The scenarios whose oracle has an error: estimate against the exact oracle (the truth)."""
    return [*md_table(
        ("scenario", "controller", "n", "IAE oracle (as shipped)", "IAE exact oracle",
         "IAE estimate", "exact / oracle med", "estimate / exact med [p90]",
         "overshoot % exact / est", "< 65 mmHg s exact / est (total)",
         "runs longer < 65 than exact (max extra s)"),
        [(r["scenario"], r["controller"], str(r["n"]), _f(r["iae_oracle"], 0),
          _f(r["iae_oracle_truth"], 0), _f(r["iae_est"], 0), _f(r["truth_over_oracle_med"], 3),
          *_against(r, "_truth")) for r in rows if r["exact"]]), ""]


def jump_md(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    return [*md_table(
        ("case", "controller", "n", "true tau before -> after s (median)",
         "median abs err s: before / first 600 s / later", "re-converged (<= 10 s to the end)"),
        [(r["case"], r["controller"], str(r["n"]), f"{_f(r['tau_before'])} -> {_f(r['tau_after'])}",
          f"{_f(r['err_before'])} / {_f(r['err_first'])} / {_f(r['err_later'])}",
          f"{r['reconverged']}/{r['n']} runs, median {_f(r['reconverge_s'], 0)} s after the jump")
         for r in rows]), ""]


def _box(ax: Any, groups: Sequence[tuple[str, np.ndarray]], ylabel: str) -> None:
    data = [g[np.isfinite(g)] for _, g in groups]
    ax.boxplot(data, showfliers=True, flierprops={"markersize": 2})
    ax.set_xticks(range(1, len(groups) + 1), [label for label, _ in groups], rotation=30,
                  ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def _group_key(order: tuple[Sequence[str], Sequence[str]]) -> Any:
    """Sort key of ``((scenario, controller), group)`` items in the study's order."""
    scenarios, controllers = order

    def key(item: tuple[tuple[str, str], Any]) -> tuple[int, str, int]:
        (scenario, controller), _ = item
        name = base_name(scenario)
        return (scenarios.index(name) if name in scenarios else len(scenarios), scenario,
                controllers.index(controller) if controller in controllers else len(controllers))
    return key


def plot_errors(df: pd.DataFrame, seed: int, path: Path,
                order: tuple[Sequence[str], Sequence[str]]) -> Path:
    """Per-run estimation errors (K %, T %, tau s) by scenario and controller."""
    est = df[df["scheduled_on_estimator"] == 1.0]
    groups = sorted(est.groupby(["scenario", "controller"], sort=False), key=_group_key(order))
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for ax, col, label in zip(axes, ("est_K_err_median_pct", "est_T_err_median_pct",
                                     "est_tau_err_median_s"),
                              ("K error [%]", "T error [%]", "tau error [s]"), strict=True):
        _box(ax, [(f"{base_name(s).replace('paper_', '')}/{c}", g[col].to_numpy(float))
                  for (s, c), g in groups], label)
    fig.suptitle(f"Per-run median estimation errors after 10 min of infusion (seed {seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_ratios(df: pd.DataFrame, seed: int, path: Path,
                order: tuple[Sequence[str], Sequence[str]]) -> Path:
    """Per-patient IAE on estimates over IAE on the oracle, by scenario and controller; where the
    scenario's oracle has an error, a shaded box against the exact oracle (the truth) next to it."""
    d = df.assign(scenario=df["scenario"].map(base_name), source=source_of(df))
    wide = d.pivot_table(index=["scenario", "controller", "patient"], columns="source",
                         values="iae_mmhg_s", aggfunc="first")
    groups, hatched = [], []
    for (s, c), g in sorted(wide.groupby(level=[0, 1], sort=False), key=_group_key(order)):
        label = f"{s.replace('paper_', '')}/{c}"
        groups.append((label, (g["est"] / g["oracle"]).to_numpy(float)))
        if "exact" in g and g["exact"].notna().all():
            hatched.append(len(groups))
            groups.append((f"{label} vs exact", (g["est"] / g["exact"]).to_numpy(float)))
    fig, ax = plt.subplots(figsize=(9, 4))
    _box(ax, groups, "IAE estimate / IAE oracle [-]")
    for i in hatched:
        ax.axvspan(i + 0.55, i + 1.45, color="tab:green", alpha=0.12, lw=0)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(IAE_RATIO_LIMIT, color="tab:red", lw=0.8, ls="--", label="criterion (1.15)")
    handles, _ = ax.get_legend_handles_labels()
    if hatched:
        handles.append(Patch(color="tab:green", alpha=0.12, label="against the exact oracle (truth)"))
    ax.legend(handles=handles, fontsize=8)
    ax.set_title(f"Closed-loop cost of scheduling on the estimator (seed {seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_example(scenario: str, controller: str, patient: int, seed: int, path: Path,
                 duration_s: float | None) -> Path:
    """One cohort patient's run scheduled on the estimator: estimates vs truth, +-2 sd."""
    base = load_scenario(scenario)
    if base.scheduling.source != "estimator":
        base = base.with_overrides(scheduling={"source": "estimator"})
    sc = patient_scenario(base, patient, seed, duration_s=duration_s)
    series = series_of(simulate(sc, controller).records)
    return plot_estimation(series, f"{sc.name} patient {patient} seed {seed} ({controller})", path)


def _settings_md() -> list[str]:
    c = EstimatorConfig()
    grid = c.delay_grid_s
    return [
        f"- Delay bank: {len(grid)} hypotheses, {grid[0]:g} to {grid[-1]:g} s every "
        f"{c.delay_step_s:g} s; rise {c.delay_rise_s_per_ml:g} s per ml delivered, diffusion "
        f"{c.delay_diffusion_s2_per_s:g} s^2/s while infusing, jump probability "
        f"{c.delay_floor_probability:g} per period; mixing every {c.mix_every_n} periods.",
        f"- Priors: K {c.prior_K_mmhg_h_per_ml:g} +- {c.prior_K_sd_mmhg_h_per_ml:g} mmHg h/ml, "
        f"T {c.prior_T_s:g} +- {c.prior_T_sd_s:g} s, delay 0 s, output disturbance 0 +- "
        f"{c.prior_bias_sd_mmhg:g} mmHg.",
        f"- Drift priors from laws (24a-c) at Table I midpoints: k1 = "
        f"{c.K_rate_sensitivity_h_per_ml:g} h/ml, a_k = {c.K_lag_s:g} s, T rise "
        f"{c.T_rise_s_per_ml:g} s/ml.",
        f"- Disturbance mode: quiet random walk {c.bias_drift_mmhg_per_sqrt_s:g}, disturbance "
        f"{c.bias_manoeuvre_mmhg_per_sqrt_s:g} mmHg/sqrt(s); onset {c.disturbance_onset_probability:g}"
        f" per period; hold {c.disturbance_hold_s:g} s; not within "
        f"{c.disturbance_quiet_window_s:g} s of a {c.disturbance_quiet_rate_change_ml_per_h:g} ml/h "
        "rate move.",
        f"- Noise floor {c.noise_sd_floor_mmhg:g} mmHg, memory {c.noise_memory_s:g} s; gate "
        f"{c.innovation_gate_sigma:g} sd and {c.innovation_gate_min_mmhg:g} mmHg, step after "
        f"{c.max_gated_samples} gated samples; frozen after {c.frozen_samples} repeats; plausible "
        f"MAP {c.plausible_map_mmhg[0]:g}-{c.plausible_map_mmhg[1]:g} mmHg.",
        f"- Reported box: K {interval(c.K_box_mmhg_h_per_ml, 3)} mmHg h/ml, T "
        f"{interval(c.T_box_s, 3)} s, tau {interval(c.tau_box_s, 3)} s (projections flagged).", ""]


def write_report(result: StudyResult, out_dir: str | Path, command: str) -> Path:
    """Write ``OUT/estimation.md`` and ``OUT/figures/estimation_*.png``; return the page."""
    out = Path(out_dir)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    spec = result.spec
    seeds = sorted(result.cohorts)
    order = (spec.scenarios, spec.controllers)
    acc = {s: _ordered(accuracy_rows(result.cohorts[s]), *order) for s in seeds}
    cost = {s: _ordered(cost_rows(result.cohorts[s]), *order) for s in seeds}
    verdict = criterion(cost)
    lines = ["# Online estimation of K, T and tau", "",
             f"Generated by `{command}`; every number below comes from that run.", ""]
    lines += ["## Summary", ""]
    for s in seeds:
        worst = {p: max(r[f"{p}_med"] for r in acc[s]) for p in ("K", "T", "tau")}
        tuned = " (the tuning seed)" if s == TUNING_SEED else " (never tuned on)"
        lines.append(f"- Seed {s}{tuned}, {spec.n_patients} patients: worst cohort median error "
                     f"over scenarios and controllers K {_f(worst['K'])} %, T {_f(worst['T'])} %, "
                     f"tau {_f(worst['tau'])} s.")
    truth = criterion(cost, against="truth")
    if verdict is not None and truth is not None:
        rule = (f"median IAE within {(IAE_RATIO_LIMIT - 1) * 100:.0f} % of the reference run's, "
                "no run longer below 65 mmHg than its reference run")
        lines.append(f"- Criterion against the scenario's oracle (the issue's wording; {rule}), "
                     f"judged with the best LPV on estimates, `{verdict.controller}`, over "
                     f"{len(verdict.judged)} seed/scenario pairs: "
                     + ("**holds**." if verdict.holds else "**fails**: " + "; ".join(verdict.failures)
                        + "."))
        lines.append(f"- The same criterion against the truth (the exact oracle where the "
                     f"scenario's oracle has an error, see below), `{truth.controller}`: "
                     + ("**holds**." if truth.holds else "**fails**: " + "; ".join(truth.failures)
                        + "."))
        exact = [(seed, r) for seed, rows in cost.items() for r in rows
                 if r["exact"] and r["controller"] == verdict.controller]
        if exact:
            lines.append(
                f"- Where the scenario's oracle has an error, `{verdict.controller}` on the exact "
                "oracle (the patient's true K, T, tau, no estimation at all) has a median IAE "
                "ratio over the shipped oracle of "
                + ", ".join(f"{_f(r['truth_over_oracle_med'], 3)} ({r['scenario']}, seed {seed})"
                            for seed, r in exact)
                + ", against "
                + ", ".join(f"{_f(r['ratio_med'], 3)}" for _, r in exact)
                + " on estimates: what a comparison with that oracle measures is the effect of "
                  "its error, not the cost of estimating.")
    if result.cost_us:
        cu = result.cost_us
        lines.append("- Cost per in-process step (paper_tracking, medians): " + ", ".join(
            f"{k} {_f(cu[f'{k} oracle'])} us oracle -> {_f(cu[f'{k} estimator'])} us estimator "
            f"({(cu[f'{k} ratio'] - 1) * 100:+.0f} %)" for k in ("pi", "lpv") if f"{k} ratio" in cu))
    lines += ["", "## How to regenerate", "", "```bash", command, "```", "",
              "Runs are kept per task in the cohort folder (resumable: the same command skips "
              "finished runs); the per-patient tables are `per_patient.csv` there.", "",
              DESIGN, "### Settings (the defaults of `EstimatorConfig`)", "", *_settings_md()]
    for s in seeds:
        df = result.cohorts[s]
        lines += [f"## Seed {s}: accuracy", "",
                  "Estimator runs; per-run median |error| after the first 10 min of infusion; "
                  "cohort median [p90]; coverage of +-2 sd (cohort median); convergence time "
                  "after the infusion start (median over the runs that converge; share that "
                  "does, to 15 % / 20 % / 10 s to the end of the hour).", "",
                  *accuracy_md(acc[s]),
                  f"![errors](figures/estimation_errors_seed{s}.png)", "",
                  f"## Seed {s}: closed loop on estimates vs on the oracle", "",
                  "Per patient: the same controller scheduled on the estimator and on the "
                  "oracle (the scenario's scheduling: in paper_delay_underestimate the oracle "
                  "reports half the true delay).", "", *cost_md(cost[s]),
                  "Against the truth, where the scenario's oracle has an error: the same "
                  "patients scheduled on their true K, T and tau (the exact oracle).", "",
                  *truth_md(cost[s]),
                  f"![ratios](figures/estimation_iae_ratio_seed{s}.png)", ""]
        plot_errors(df, s, figures / f"estimation_errors_seed{s}.png", order)
        plot_ratios(df, s, figures / f"estimation_iae_ratio_seed{s}.png", order)
    example = plot_example("paper_disturbance_noise", spec.controllers[0], 1, seeds[0],
                           figures / "estimation_example.png", spec.duration_s)
    lines += ["## An example run", "", f"![example](figures/{example.name})", ""]
    if result.jump is not None:
        lines += ["## Delay jump", "",
                  f"`delay_jump` (delay scale 1 -> 2 at 2400 s) and its reverse (2 -> 1), seed "
                  f"{seeds[0]}, {spec.jump_patients} patients, scheduled on the estimator. The "
                  "loop is steady before the reference step at 2700 s, so a jump shows only "
                  "through small rate corrections until then.", "",
                  *jump_md(_ordered(jump_rows(result.jump), ("delay_jump_up", "delay_jump_down"),
                                    spec.jump_controllers))]
        jump = plot_example("delay_jump", spec.jump_controllers[0], 1, seeds[0],
                            figures / "estimation_jump_example.png", spec.duration_s)
        lines += [f"![jump](figures/{jump.name})", ""]
    if result.ablation is not None:
        lines += ["## Without the drift priors (tuning seed)", "",
                  "The shipped estimator against a law-agnostic one ("
                  + ", ".join(f"{k} = {v:g}" for k, v in LAW_AGNOSTIC.items())
                  + f"), seed {TUNING_SEED}, {spec.ablation_patients} patients, scheduled on "
                  "the estimator.", "",
                  *accuracy_md(_ordered(accuracy_rows(result.ablation), *order),
                               ablation_label)]
    lines += ["## Run times", "", "Wall time of this invocation (finished runs are read back from the cohort "
              "folder, not re-run).", "", *(f"- {k}: {v:.0f} s wall" for k, v in result.wall_s.items()), ""]
    page = out / "estimation.md"
    page.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return page
