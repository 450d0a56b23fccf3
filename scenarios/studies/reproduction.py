"""Paper reproduction: the three scenarios of Section IV, figures, metrics and the paper's claims.

The claims are judged as the paper states them, with the paper's LPV (``lpv``: one degree of
freedom, the paper's box) against the PI baseline. Every other controller of the run (the
Smith-predictor PI, a new LPV design, a user's law) is a further column of the tables and the
figures, and the same claims are judged again with it in the LPV's place ("challengers"), each
table labelled.

:func:`reproduce` runs ``paper_tracking``, ``paper_disturbance_noise`` and
``paper_delay_underestimate`` in-process with both controllers, draws the figures (like the paper's
Figs. 3-6), evaluates each of the paper's claims from the measured numbers (:data:`CLAIMS`), compares
the gain grid's design with Table II, optionally adds a seeded cohort study, and writes
``OUT/reproduction.md`` with ``OUT/figures/reproduction_*.png`` and ``cohort_*.png``. Nothing in the
document is written by hand: ``map-testbed reproduce --out docs`` regenerates it.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lpv_controller_node.gain_grid import DEFAULT_GAIN_GRID_PATH, GainGrid, file_sha256, load_gain_grid
from lpv_controller_node.registry import display_name
from map_interfaces.paper import TABLE_II
from map_interfaces.scenario import Scenario, load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.formatting import md_table, sig
from scenarios.engine.plots import Series, plot_comparison, plot_disturbance
from scenarios.studies.cohort import (
    COMPARED_METRICS,
    DEFAULT_CONTROLLERS,
    DEFAULT_SCENARIOS,
    CohortSpec,
    run_cohort,
    run_values,
    series_of,
)
from scenarios.studies.envelope import design_value

#: The controllers of the reproduction: the paper's two and the further baselines.
#: **defaults** of this project for claims the paper states without a number.
ZERO_SSE_TOLERANCE_MMHG = 0.5
NARROW_OVERSHOOT_PCT = 10.0
GAMMA_MATCH_TOLERANCE = 0.05
#: The classical laws scheduled on the same information as the LPV laws: the paper's claims
#: against the PI are judged again with each of them in the PI's place.
STRONGER_BASELINES = ("pi-scheduled", "smith-pi")
#: How a metric that was not reached (NaN) reads in the tables and claims.
NOT_REACHED = "not reached"


@dataclass(frozen=True)
class ClaimSpec:
    """One claim of the paper, as a test on measured values.

    ``left`` and ``right`` are ``"lpv"``, ``"pi"`` or a number; ``op`` is ``<``, ``>``, ``<=`` or
    ``>=``. A metric that was not reached (NaN) counts as the worst value of the metric.
    """

    scenario: str
    figure: str
    claim: str
    metric: str
    left: str | float
    op: str
    right: str | float
    higher_is_better: bool = False


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec("paper_tracking", "Fig. 3", "LPV rises faster than PI", "mean_rise_time_s", "lpv", "<", "pi"),
    ClaimSpec("paper_tracking", "Fig. 3", "LPV settles faster than PI (minimal settling time)",
              "mean_settling_time_s", "lpv", "<", "pi"),
    ClaimSpec("paper_tracking", "Fig. 3", "LPV tracks better than PI (IAE)", "iae_mmhg_s", "lpv", "<", "pi"),
    ClaimSpec("paper_tracking", "Fig. 3",
              f"LPV has zero steady-state error (<= {ZERO_SSE_TOLERANCE_MMHG} mmHg, our tolerance)",
              "mean_steady_state_error_mmhg", "lpv", "<=", ZERO_SSE_TOLERANCE_MMHG),
    ClaimSpec("paper_tracking", "Fig. 3",
              f"LPV overshoot stays in a narrow range (<= {NARROW_OVERSHOOT_PCT:g} %, our bound)",
              "max_overshoot_pct", "lpv", "<=", NARROW_OVERSHOOT_PCT),
    ClaimSpec("paper_disturbance_noise", "Fig. 5", "LPV rises faster than PI", "mean_rise_time_s",
              "lpv", "<", "pi"),
    ClaimSpec("paper_disturbance_noise", "Fig. 5", "LPV responds faster than PI (settling time)",
              "mean_settling_time_s", "lpv", "<", "pi"),
    ClaimSpec("paper_disturbance_noise", "Fig. 5",
              "LPV rejects the disturbances better than PI (IAE from the first disturbance on)",
              "post_disturbance_iae_mmhg_s", "lpv", "<", "pi"),
    ClaimSpec("paper_disturbance_noise", "Fig. 5", "LPV keeps MAP in the target band longer than PI",
              "time_in_band_fraction", "lpv", ">", "pi", higher_is_better=True),
    ClaimSpec("paper_disturbance_noise", "Fig. 5",
              "LPV passes less measurement noise to the pump than PI (infusion variability)",
              "infusion_variability_ml_per_h", "lpv", "<", "pi"),
    ClaimSpec("paper_delay_underestimate", "Fig. 6", "PI has a higher MAP overshoot than LPV",
              "max_overshoot_pct", "pi", ">", "lpv"),
    ClaimSpec("paper_delay_underestimate", "Fig. 6",
              "PI oscillates more than LPV (MAP crossings of the reference, 1 mmHg hysteresis)",
              "oscillation_crossings", "pi", ">", "lpv"),
    ClaimSpec("paper_delay_underestimate", "Fig. 6", "PI infusion oscillates more than LPV (variability)",
              "infusion_variability_ml_per_h", "pi", ">", "lpv"),
    ClaimSpec("paper_delay_underestimate", "Fig. 6", "PI infusion has higher peaks than LPV",
              "max_infusion_ml_per_h", "pi", ">", "lpv"),
    ClaimSpec("paper_delay_underestimate", "Fig. 6", "LPV stays well-behaved: settles after every step",
              "steps_settled_fraction", "lpv", ">=", 1.0, higher_is_better=True),
)

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<": lambda a, b: a < b, ">": lambda a, b: a > b, "<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b}


@dataclass(frozen=True)
class ClaimResult:
    spec: ClaimSpec
    left_value: float
    right_value: float
    holds: bool | None  # None: not evaluable (the metric is undefined for both)
    text: str


def _side(side: str | float, values: Mapping[str, Mapping[str, float]], metric: str) -> tuple[float, str]:
    if isinstance(side, str):
        v = values[side].get(metric, math.nan)
        return v, f"{side.upper()} {sig(v, missing=NOT_REACHED)}"
    return float(side), f"{side:g}"


def evaluate_claim(spec: ClaimSpec, values: Mapping[str, Mapping[str, float]]) -> ClaimResult:
    """Evaluate ``spec`` on measured ``values[controller][metric]``."""
    if spec.op not in _OPS:
        raise ValueError(f"op={spec.op!r}: not one of {sorted(_OPS)}")
    a, ta = _side(spec.left, values, spec.metric)
    b, tb = _side(spec.right, values, spec.metric)
    worst = -math.inf if spec.higher_is_better else math.inf
    aw, bw = (worst if math.isnan(a) else a), (worst if math.isnan(b) else b)
    holds: bool | None = None if (math.isnan(a) and math.isnan(b)) else _OPS[spec.op](aw, bw)
    verdict = {True: "holds", False: "does not hold", None: "not evaluable"}[holds]
    return ClaimResult(spec, a, b, holds, f"{ta} {spec.op} {tb} -> {verdict}")


def design_claims(grid: GainGrid) -> list[tuple[str, str, str, str]]:
    """(quantity, Table II, ours, verdict) rows comparing the grid's design with Table II."""
    rows = []
    units = design_value(grid.design, "gamma_units")
    xe = design_value(grid.design, "xe_time_unit_s")
    unit_txt = (f"units: {units[0]}" if units else
                f"x_e time unit {xe[0]} s" if xe else "units not stated in the grid")
    g = design_value(grid.design, "gamma")
    if g is None or not isinstance(g[0], int | float):
        rows.append(("gamma", f"{TABLE_II['gamma']} (units not stated)", "absent from the grid's "
                     "`design` dict", "not evaluated"))
    else:
        ours = float(g[0])
        ok = ours <= TABLE_II["gamma"] * (1 + GAMMA_MATCH_TOLERANCE)
        rows.append(("gamma", f"{TABLE_II['gamma']} (units not stated)",
                     f"{ours:.4g} (`design.{g[1]}`, {unit_txt})",
                     f"ours {'<=' if ok else '>'} paper x {1 + GAMMA_MATCH_TOLERANCE:g} -> "
                     f"{'holds' if ok else 'does not hold'} (ratio {ours / TABLE_II['gamma']:.3g})"))
    for q in ("lambda2", "lambda3"):
        hit = design_value(grid.design, q)
        if hit is None or not isinstance(hit[0], int | float):
            rows.append((q, f"{TABLE_II[q]}", "absent from the grid's `design` dict", "not evaluated"))
        else:
            same = math.isclose(float(hit[0]), TABLE_II[q], rel_tol=0.01)
            rows.append((q, f"{TABLE_II[q]}", f"{float(hit[0]):.4g} (`design.{hit[1]}`)",
                         "same as Table II" if same else "differs from Table II"))
    return rows


def with_challenger(spec: ClaimSpec, challenger: str) -> ClaimSpec:
    """The same claim with ``challenger`` in the paper LPV's place."""
    def swap(side: str | float) -> str | float:
        return challenger if side == "lpv" else side
    return dataclasses.replace(spec, claim=spec.claim.replace("LPV", challenger),
                               left=swap(spec.left), right=swap(spec.right))


def with_baseline(spec: ClaimSpec, baseline: str) -> ClaimSpec:
    """The same claim with ``baseline`` in the PI's place (a stronger classical law)."""
    def swap(side: str | float) -> str | float:
        return baseline if side == "pi" else side
    return dataclasses.replace(spec, claim=re.sub(r"\bPI\b", display_name(baseline), spec.claim),
                               left=swap(spec.left), right=swap(spec.right))


def _plot_scheduling(runs: Sequence[tuple[str, Series]], title: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from scenarios.engine.plots import label_color

    fig, axes = plt.subplots(3, 1, figsize=(9, 5.5), sharex=True)
    for i, (label, s) in enumerate(runs):
        color = label_color(label, i)
        t = s["t_s"] / 60.0
        for ax, key, est in ((axes[0], "K_mmhg_h_per_ml", None), (axes[1], "T_s", None),
                             (axes[2], "tau_s", "tau_est_s")):
            ax.plot(t, s[key], color=color, lw=1.3, label=f"{label} true")
            if est and not np.allclose(s[est], s[key]):
                ax.plot(t, s[est], color=color, lw=1.0, ls="--", label=f"{label} estimate")
    for ax, ylabel in zip(axes, ("K [mmHg h/ml]", "T [s]", "tau [s]"), strict=True):
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[2].legend(fontsize=7)
    axes[2].set_xlabel("time [min]")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_series(records: Sequence[Any], series: Series) -> Series:
    """A run's series for the figures, plus the delay estimate."""
    return {**series, "tau_est_s": np.asarray([r.tau_est_s for r in records], dtype=float)}


@dataclass(frozen=True)
class ReproductionResult:
    markdown_path: Path
    figures: tuple[Path, ...]
    claims: tuple[ClaimResult, ...]
    design_rows: tuple[tuple[str, str, str, str], ...]


def reproduce(out_dir: str | Path, *, gain_grid_path: str | Path | None = None,
              duration_s: float | None = None, cohort_patients: int = 0, cohort_seed: int = 0,
              cohort_dir: str | Path = "results/reproduction_cohort", workers: int = 2,
              progress: bool = True,
              controllers: Sequence[str] = DEFAULT_CONTROLLERS) -> ReproductionResult:
    """Regenerate ``out_dir/reproduction.md`` and its figures (see the module docstring).

    ``duration_s`` shortens every run (tests only; the document then says so); ``cohort_patients``
    > 0 adds a cohort study of that size, cached (resumable) in ``cohort_dir``; ``controllers``
    must include ``lpv`` and ``pi`` (the paper's comparison).
    """
    if not {"lpv", "pi"} <= set(controllers):
        raise ValueError(f"controllers: must include lpv and pi, got {list(controllers)}")
    # the other LPV laws in the paper LPV's place; the scheduled classical laws in the PI's
    challengers = [c for c in controllers if c.startswith("lpv") and c != "lpv"]
    baselines = [c for c in controllers if c in STRONGER_BASELINES]
    from scenarios.engine.report import TABLE_METRICS
    from scenarios.engine.results import software_versions
    from scenarios.studies.cohort_summary import write_summary

    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    grid_file = Path(gain_grid_path) if gain_grid_path is not None else DEFAULT_GAIN_GRID_PATH
    grid = load_gain_grid(grid_file)
    figures: list[Path] = []
    claims: list[ClaimResult] = []
    challenger_claims: dict[str, list[ClaimResult]] = {}
    baseline_claims: dict[str, list[ClaimResult]] = {}
    md = ["# Reproduction of the paper's simulations", "",
          "Generated by `map-testbed reproduce --out docs` (module `scenarios.studies.reproduction`); do not "
          "edit by hand. Each claim of the paper (Section IV) is evaluated from the numbers measured "
          "here; thresholds the paper does not give are project defaults, named in the claim. "
          "MAP in the figures and metrics is the patient's noise-free MAP, MAP_b + x + d_o (eq. (22) "
          "without the measurement noise).", ""]
    if duration_s is not None:
        md += [f"**Shortened runs ({duration_s:g} s instead of the scenarios' durations): not a "
               "reproduction, a test of the generator.**", ""]
    note = grid.design.get("note", "")
    md += ["## Gain grid", "",
           f"- file: `{grid_file.name}`, sha256 `{file_sha256(grid_file)[:16]}`, certificate: "
           f"`{grid.certificate}`" + (f", note: {note}" if note else ""),
           f"- box: K {list(grid.box[0])} mmHg h/ml, T {list(grid.box[1])} s, tau {list(grid.box[2])} s",
           "- software: " + ", ".join(f"{k} {v}" for k, v in software_versions().items()
                                       if k in ("python", "map-testbed", "numpy", "scipy")), ""]
    if grid.certificate == "none":
        md += ["**Warning: this gain grid carries no certificate (`certificate: none`); the LPV "
               "results below are not those of a synthesized robust design.**", ""]
    design_rows = design_claims(grid)
    md += ["### Design parameters against Table II", "",
           *md_table(("quantity", "paper (Table II)", "ours", "verdict"), design_rows), ""]

    extra = [("post_disturbance_iae_mmhg_s", "IAE after 1st disturbance [mmHg s]"),
             ("oscillation_crossings", "reference crossings"), ("max_infusion_ml_per_h", "peak rate [ml/h]"),
             ("steps_settled_fraction", "steps settled")]
    for name in DEFAULT_SCENARIOS:
        scenario: Scenario = load_scenario(name)
        if duration_s is not None:
            scenario = scenario.with_overrides(duration_s=duration_s)
        runs: list[tuple[str, Series]] = []
        values: dict[str, dict[str, float]] = {}
        for kind in controllers:
            result = simulate(scenario, kind, gain_grid=grid if kind == "lpv" else None)
            series = series_of(result.records)
            values[kind] = run_values(series, scenario)
            runs.append((f"{display_name(kind)} (in-process)", _plot_series(result.records, series)))
        title = " vs ".join(display_name(k) for k in controllers)
        figures.append(plot_comparison(runs, f"{scenario.name}: {title}",
                                       fig_dir / f"reproduction_{name}.png"))
        figures.append(_plot_scheduling(runs, f"{scenario.name}: scheduling parameters",
                                        fig_dir / f"reproduction_{name}_scheduling.png"))
        md += [f"## {name}", "", scenario.description.strip(), "",
               f"![{name}: MAP and infusion, {title}](figures/{figures[-2].name})", "",
               f"![{name}: K, T, tau](figures/{figures[-1].name})", ""]
        if scenario.disturbances:
            t = runs[0][1]["t_s"]
            comps = [(d.label or d.shape, np.asarray([d.value_at(float(x)) for x in t]))
                     for d in scenario.disturbances]
            figures.append(plot_disturbance(t, comps, f"{name}: output disturbance d_o (like Fig. 4)",
                                            fig_dir / f"reproduction_{name}_disturbance.png"))
            md += [f"![{name}: disturbance profile](figures/{figures[-1].name})", ""]
        else:
            md += ["No output disturbance in this scenario (d_o = 0); noise intensity "
                   f"{scenario.noise.intensity_mmhg2_s:g} mmHg^2 s.", ""]
        rows = [*TABLE_METRICS, *extra]
        md += [*md_table(["metric", *(display_name(k) for k in controllers)], (
            [label, *(sig(values[c].get(k, math.nan), missing=NOT_REACHED) for c in controllers)]
            for k, label in rows)), ""]
        md += ["| paper's claim (paper's LPV vs PI) | measured | verdict |", "|---|---|---|"]
        for spec in CLAIMS:
            if spec.scenario == name:
                c = evaluate_claim(spec, values)
                claims.append(c)
                md.append(f"| {spec.claim} ({spec.figure}) | {c.text.rsplit(' -> ', 1)[0]} | "
                          f"**{c.text.rsplit(' -> ', 1)[1]}** |")
        md.append("")
        for ch in challengers:
            md += [f"| the same claim with {ch.upper()} in the LPV's place (not the paper's "
                   "controller) | measured | verdict |", "|---|---|---|"]
            for spec in CLAIMS:
                if spec.scenario == name:
                    c = evaluate_claim(with_challenger(spec, ch), values)
                    challenger_claims.setdefault(ch, []).append(c)
                    md.append(f"| {c.spec.claim} ({spec.figure}) | {c.text.rsplit(' -> ', 1)[0]} "
                              f"| **{c.text.rsplit(' -> ', 1)[1]}** |")
            md.append("")
        for b in baselines:
            md += [f"| the paper's claim with {display_name(b).upper()} in the PI's place (the "
                   "paper's LPV against a classical law scheduled on the same information: not the "
                   "paper's comparison) | measured | verdict |", "|---|---|---|"]
            for spec in CLAIMS:
                if spec.scenario == name:
                    c = evaluate_claim(with_baseline(spec, b), values)
                    baseline_claims.setdefault(b, []).append(c)
                    md.append(f"| {c.spec.claim} ({spec.figure}) | {c.text.rsplit(' -> ', 1)[0]} "
                              f"| **{c.text.rsplit(' -> ', 1)[1]}** |")
            md.append("")
    held = sum(1 for c in claims if c.holds)
    also = [f"With {ch.upper()} in the LPV's place (not the paper's controller): "
            f"{sum(1 for c in cs if c.holds)} of {len(cs)} hold." for ch, cs in challenger_claims.items()]
    also += [f"Against {display_name(b)} in the PI's place (the paper's LPV against a stronger "
             f"baseline, not the paper's comparison): {sum(1 for c in cs if c.holds)} of "
             f"{len(cs)} hold." for b, cs in baseline_claims.items()]
    md[md.index("## Gain grid"):md.index("## Gain grid")] = [
        "## Verdict", "", f"{held} of {len(claims)} of the paper's claims hold on the measured "
        "numbers, judged as the paper states them: the paper's LPV against the PI baseline.",
        "", *(" ".join(also) and [" ".join(also), ""]),
        "| scenario | claim | measured | verdict |", "|---|---|---|---|",
        *[f"| {c.spec.scenario} | {c.spec.claim} | {c.text.rsplit(' -> ', 1)[0]} | "
          f"{c.text.rsplit(' -> ', 1)[1]} |" for c in claims], ""]

    if cohort_patients > 0:
        cohort = CohortSpec(n_patients=cohort_patients, seed=cohort_seed, duration_s=duration_s,
                            controllers=tuple(controllers))
        run = run_cohort(cohort, cohort_dir, workers=workers, gain_grid=grid, progress=progress)
        if run.table is None:
            raise RuntimeError(f"cohort incomplete ({len(run.missing)} runs missing); re-run to resume")
        doc = write_summary(run.table, run.envelopes, Path(cohort_dir), figure_dir=fig_dir,
                            settings={"n_patients": cohort_patients, "seed": cohort_seed},
                            link_prefix="figures/", heading_level=2)
        figures += [fig_dir / n for n in doc["figures"].values()]
        md += list(doc["markdown"])
        md += [f"Compared metrics: {', '.join(m.name for m in COMPARED_METRICS)}. Per-patient tables: "
               f"`map-testbed cohort --patients {cohort_patients} --seed {cohort_seed} --out DIR`.", ""]
    path = out / "reproduction.md"
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return ReproductionResult(path, tuple(figures), tuple(claims), tuple(design_rows))
