"""The estimation study: the scheduling estimator's accuracy, and what scheduling on it costs the
closed loop, on seeded cohorts (``map-testbed estimation``; the report is
:mod:`scenarios.studies.estimation_report`).

For each cohort seed, each paper scenario runs with each controller and patient twice: scheduled
on the oracle (the scenario as shipped) and on the estimator (the same scenario with
``scheduling.source: estimator``); a scenario whose oracle carries a deliberate error (the
``estimation`` section: paper_delay_underestimate reports half the true delay) runs a third time
on the exact oracle (the patient's true K, T, tau), the reference for the cost of estimation
proper. On Dask through :func:`scenarios.studies.cohort.run_cohort`
(resumable). Then a delay-jump cohort (the shipped ``delay_jump``, delay doubled at 2400 s, and
its reverse) on the first seed, and, on the tuning seed 3000, the shipped estimator against a
law-agnostic one (without the drift priors taken from the parameter laws (24a-c)). Every table
is computed from the per-patient tables; nothing is typed by hand.

Definitions (per run, :func:`scenarios.engine.metrics.estimation_metrics`): errors after the
first 10 minutes of infusion, cohort median and 90th percentile of the per-run medians;
convergence time after the infusion start; +-2 sd coverage. Closed loop: per patient the IAE of
the estimate run over the oracle run, the overshoot, and whether the estimate run spends longer
below 65 mmHg than the oracle run.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from lpv_controller_node.registry import DEFAULT_CONTROLLERS
from map_interfaces.errors import CohortError
from map_interfaces.scenario import Scenario, load_scenario
from scenarios.studies.cohort import DEFAULT_SCENARIOS, CohortSpec, run_cohort

#: The seed the estimator was tuned on (its first 6-30 patients); report seeds are others.
TUNING_SEED = 3000
JUMP_SCENARIO = "delay_jump"
#: The LPV laws of the criterion (those present in the registry take part).
LPV_LAWS = ("lpv", "lpv-2dof")
#: The issue's criterion: median IAE on estimates within 15 % of the oracle's.
IAE_RATIO_LIMIT = 1.15
#: The estimator without the drift priors of laws (24a-c): no K, T or delay law drift, a wider
#: delay diffusion and larger K, T random walks instead (the research's law-agnostic variant).
LAW_AGNOSTIC = {"K_rate_sensitivity_h_per_ml": 0.0, "T_rise_s_per_ml": 0.0,
                "delay_rise_s_per_ml": 0.0, "delay_diffusion_s2_per_s": 0.5,
                "K_drift_per_sqrt_s": 2e-3, "T_drift_per_sqrt_s": 1e-3}
ESTIMATOR_SUFFIX = "-estimator"
#: The oracle without the scenario's deliberate scheduling error (``estimation`` section reset):
#: the patient's true K, T, tau. Run for the scenarios whose oracle has such an error (the paper's
#: paper_delay_underestimate reports half the true delay), so that the cost of estimation proper
#: (estimate against truth) is told apart from the effect of the scenario's error.
EXACT_SUFFIX = "-exact"




@dataclass(frozen=True)
class EstimationStudySpec:
    """What the study runs (see the module docstring); ``duration_s`` shortens runs (tests)."""

    n_patients: int
    seeds: tuple[int, ...]
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    jump_patients: int = 30
    jump_controllers: tuple[str, ...] = ("lpv", "pi")
    ablation_patients: int = 30
    ablation_controllers: tuple[str, ...] = ("lpv", "pi")
    duration_s: float | None = None

    def __post_init__(self) -> None:
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise CohortError(f"seeds: at least one, no duplicates, got {list(self.seeds)}")
        for name in ("jump_patients", "ablation_patients"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise CohortError(f"{name}: must be a non-negative integer, got {value!r}")


@dataclass
class StudyResult:
    """The per-patient tables of the study, by seed and part, and the wall times [s]."""

    spec: EstimationStudySpec
    cohorts: dict[int, pd.DataFrame]
    jump: pd.DataFrame | None
    ablation: pd.DataFrame | None
    cost_us: dict[str, float]
    wall_s: dict[str, float]


def has_oracle_error(scenario: Scenario) -> bool:
    """The scenario's oracle is not the truth (its ``oracle_error`` scales or biases it)."""
    return scenario.oracle_error != type(scenario.oracle_error)()


def variant(base: Scenario, folder: Path, suffix: str, source: str,
            overrides: Mapping[str, Any] | None = None, *, exact: bool = False,
            **patient: Any) -> str:
    """Write ``base`` scheduled on ``source`` (estimator ``overrides``, patient fields; ``exact``:
    without the scenario's ``oracle_error``) as ``folder/<name><suffix>.yaml``; return its path
    (a scenario spec for the cohort)."""
    data = base.model_dump(mode="json")
    data["name"] = f"{base.name}{suffix}"
    data["scheduling"] = {"source": source, "estimator": dict(overrides or {})}
    data["patient"].update(patient)
    if exact:
        data["oracle_error"] = {}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


def _cohort(scenarios: Sequence[str], n: int, controllers: Sequence[str], seed: int, out: Path,
            spec: EstimationStudySpec, workers: int, scheduler: str | None,
            progress: bool) -> pd.DataFrame:
    run = run_cohort(CohortSpec(scenarios=tuple(scenarios), n_patients=n,
                                controllers=tuple(controllers), seed=seed,
                                duration_s=spec.duration_s), out, workers=workers,
                     scheduler=scheduler, progress=progress)
    if run.table is None:
        raise CohortError(f"{out}: {len(run.missing)} runs missing; re-run to resume "
                          f"({'; '.join(run.errors[:3])})")
    failed = run.table[~run.table["complete"]]
    if len(failed):
        raise CohortError(f"{out}: {len(failed)} runs failed, e.g. {failed.iloc[0]['error']}")
    return run.table


def run_study(spec: EstimationStudySpec, cohort_dir: str | Path, *, workers: int = 2,
              scheduler: str | None = None, progress: bool = True,
              cost_repeats: int = 5) -> StudyResult:
    """Run (or resume) every cohort of the study into ``cohort_dir``; return the tables."""
    out = Path(cohort_dir)
    folder = out / "scenarios"
    bases = [load_scenario(s) for s in spec.scenarios]
    paired = [variant(b, folder, "", "oracle") for b in bases] + \
        [variant(b, folder, ESTIMATOR_SUFFIX, "estimator") for b in bases] + \
        [variant(b, folder, EXACT_SUFFIX, "oracle", exact=True) for b in bases
         if has_oracle_error(b)]
    cohorts, wall = {}, {}
    for seed in spec.seeds:
        t0 = time.perf_counter()
        cohorts[seed] = _cohort(paired, spec.n_patients, spec.controllers, seed,
                                out / f"seed{seed}", spec, workers, scheduler, progress)
        wall[f"seed {seed}"] = time.perf_counter() - t0
    jump = None
    if spec.jump_patients:
        t0 = time.perf_counter()
        up = load_scenario(JUMP_SCENARIO)
        cases = [variant(up, folder, "_up", "estimator"),
                 variant(up, folder, "_down", "estimator", delay_scale=2.0,
                         delay_scale_changes=[{"t_s": up.patient.delay_scale_changes[0].t_s,
                                               "delay_scale": 1.0}])]
        jump = _cohort(cases, spec.jump_patients, spec.jump_controllers, spec.seeds[0],
                       out / "jump", spec, workers, scheduler, progress)
        wall["delay jump"] = time.perf_counter() - t0
    ablation = None
    if spec.ablation_patients:
        t0 = time.perf_counter()
        variants = [variant(b, folder, ESTIMATOR_SUFFIX, "estimator") for b in bases] + \
            [variant(b, folder, "-law-agnostic", "estimator", LAW_AGNOSTIC) for b in bases]
        ablation = _cohort(variants, spec.ablation_patients, spec.ablation_controllers,
                           TUNING_SEED, out / f"ablation_seed{TUNING_SEED}", spec, workers,
                           scheduler, progress)
        wall["ablation"] = time.perf_counter() - t0
    cost = step_cost_us(("pi", "lpv"), cost_repeats) if cost_repeats else {}
    return StudyResult(spec, cohorts, jump, ablation, cost, wall)


# --- cost per step ------------------------------------------------------------------------------

def step_cost_us(controllers: Sequence[str], repeats: int,
                 scenario: str = "paper_tracking") -> dict[str, float]:
    """Median wall time per in-process step [us] of ``scenario`` for each controller, on the
    oracle and on the estimator (runs interleaved, so load changes hit both alike), and their
    ratio: ``{"pi oracle": ..., "pi estimator": ..., "pi ratio": ...}``."""
    from scenarios.engine.closed_loop import simulate

    base = load_scenario(scenario)
    est = base.with_overrides(scheduling={"source": "estimator"})
    simulate(est.with_overrides(duration_s=10.0), controllers[0])  # load the compiled kernel
    out: dict[str, float] = {}
    for kind in controllers:
        times: dict[str, list[float]] = {"oracle": [], "estimator": []}
        for _ in range(repeats):
            for source, sc in (("oracle", base), ("estimator", est)):
                t0 = time.perf_counter()
                simulate(sc, kind)
                times[source].append((time.perf_counter() - t0) / sc.n_steps * 1e6)
        for source, values in times.items():
            out[f"{kind} {source}"] = statistics.median(values)
        out[f"{kind} ratio"] = out[f"{kind} estimator"] / out[f"{kind} oracle"]
    return out


# --- tables -------------------------------------------------------------------------------------

def _q(values: pd.Series, p: float) -> float:
    v = values.dropna().to_numpy(dtype=float)
    return float(np.percentile(v, p)) if v.size else math.nan


def base_name(scenario: str) -> str:
    """The paper scenario a variant belongs to."""
    for suffix in (ESTIMATOR_SUFFIX, EXACT_SUFFIX):
        if scenario.endswith(suffix):
            return scenario[:-len(suffix)]
    return scenario


def source_of(df: pd.DataFrame) -> np.ndarray:
    """Per run: 'est' (scheduled on the estimator), 'exact' (the oracle without the scenario's
    error) or 'oracle' (the scenario's oracle as shipped)."""
    return np.where(df["scheduled_on_estimator"] == 1.0, "est",
                    np.where(df["scenario"].str.endswith(EXACT_SUFFIX), "exact", "oracle"))


def accuracy_rows(df: pd.DataFrame) -> list[dict[str, Any]]:
    """Per (scenario, controller) of the estimator runs: medians and p90 of the per-run errors,
    coverage medians, convergence medians (over the runs that converge) and shares."""
    rows = []
    est = df[df["scheduled_on_estimator"] == 1.0]
    for (scenario, controller), g in est.groupby(["scenario", "controller"], sort=False):
        row: dict[str, Any] = {"scenario": scenario, "controller": controller, "n": len(g)}
        for name, col in (("K", "est_K_err_median_pct"), ("T", "est_T_err_median_pct"),
                          ("tau", "est_tau_err_median_s")):
            row[f"{name}_med"], row[f"{name}_p90"] = _q(g[col], 50), _q(g[col], 90)
            row[f"{name}_cov"] = _q(g[f"est_{name}_coverage_fraction"], 50)
            conv = g[f"est_{name}_converge_s"]
            row[f"{name}_conv_s"], row[f"{name}_conv_share"] = _q(conv, 50), float(conv.notna().mean())
        rows.append(row)
    return rows


def cost_rows(df: pd.DataFrame) -> list[dict[str, Any]]:
    """Per (scenario, controller): the estimate runs against the oracle runs, patient by patient,
    and against the truth: the exact-oracle runs where the scenario's oracle has an error
    (``exact``: True), else the oracle runs themselves (they are the truth)."""
    keys = ["scenario", "controller", "patient"]
    cols = ["iae_mmhg_s", "max_overshoot_pct", "time_below_hypotension_s"]
    d = df.assign(scenario=df["scenario"].map(base_name), source=source_of(df))
    wide = d.pivot_table(index=keys, columns="source", values=cols, aggfunc="first")
    rows = []
    for (scenario, controller), g in wide.groupby(level=[0, 1], sort=False):
        exact = ("iae_mmhg_s", "exact") in g.columns and bool(g[("iae_mmhg_s", "exact")].notna().all())
        truth = "exact" if exact else "oracle"
        row: dict[str, Any] = {"scenario": scenario, "controller": controller, "n": len(g),
                               "exact": exact}
        for ref, tag in (("oracle", ""), (truth, "_truth")):
            ratio = g[("iae_mmhg_s", "est")] / g[("iae_mmhg_s", ref)]
            below_r, below_e = g[("time_below_hypotension_s", ref)], g[("time_below_hypotension_s", "est")]
            row.update({
                f"iae_oracle{tag}": _q(g[("iae_mmhg_s", ref)], 50),
                f"ratio_med{tag}": _q(ratio, 50), f"ratio_p90{tag}": _q(ratio, 90),
                f"ratio_max{tag}": _q(ratio, 100),
                f"overshoot_oracle{tag}": _q(g[("max_overshoot_pct", ref)], 50),
                f"below_oracle_s{tag}": float(below_r.sum()),
                f"runs_longer_below{tag}": int((below_e > below_r).sum()),
                f"max_longer_below_s{tag}": float(max((below_e - below_r).max(), 0.0)),
            })
        row["iae_est"] = _q(g[("iae_mmhg_s", "est")], 50)
        row["overshoot_est"] = _q(g[("max_overshoot_pct", "est")], 50)
        row["below_est_s"] = float(g[("time_below_hypotension_s", "est")].sum())
        row["truth_over_oracle_med"] = _q(g[("iae_mmhg_s", truth)] / g[("iae_mmhg_s", "oracle")], 50)
        rows.append(row)
    return rows


@dataclass(frozen=True)
class Verdict:
    """The issue's criterion for the best LPV law (lowest median IAE on estimates)."""

    controller: str
    holds: bool
    failures: tuple[str, ...]
    judged: tuple[str, ...]


def criterion(cost: Mapping[int, Sequence[Mapping[str, Any]]], *,
              against: str = "oracle") -> Verdict | None:
    """The best LPV (lowest mean over seeds and scenarios of the median estimate-run IAE) keeps
    its median IAE ratio within :data:`IAE_RATIO_LIMIT` and no run longer below 65 mmHg than
    its reference run, in every seed and scenario. ``against``: 'oracle' (the scenario's oracle,
    the issue's wording) or 'truth' (the exact oracle, see :data:`EXACT_SUFFIX`)."""
    if against not in ("oracle", "truth"):
        raise CohortError(f"against: 'oracle' or 'truth', got {against!r}")
    tag = "_truth" if against == "truth" else ""
    lpvs = sorted({r["controller"] for rows in cost.values() for r in rows} & set(LPV_LAWS))
    if not lpvs:
        return None
    score = {c: float(np.mean([r["iae_est"] for rows in cost.values() for r in rows
                               if r["controller"] == c])) for c in lpvs}
    best = min(lpvs, key=lambda c: score[c])
    failures, judged = [], []
    for seed, rows in cost.items():
        for r in (r for r in rows if r["controller"] == best):
            where = f"seed {seed}, {r['scenario']}"
            judged.append(where)
            if not r[f"ratio_med{tag}"] <= IAE_RATIO_LIMIT:
                failures.append(f"{where}: median IAE ratio {r[f'ratio_med{tag}']:.3f}")
            if r[f"runs_longer_below{tag}"]:
                failures.append(f"{where}: {r[f'runs_longer_below{tag}']} runs longer below "
                                f"65 mmHg (at most {r[f'max_longer_below_s{tag}']:.0f} s)")
    return Verdict(best, not failures, tuple(failures), tuple(judged))


def jump_rows(df: pd.DataFrame) -> list[dict[str, Any]]:
    """Per (case, controller): the true delay before and after, the median |error| before, over
    the first 600 s after and later, and the share and median time of re-convergence."""
    rows = []
    for (scenario, controller), g in df.groupby(["scenario", "controller"], sort=False):
        re = g["jump_reconverge_s"]
        rows.append({"case": scenario, "controller": controller, "n": len(g),
                     "tau_before": _q(g["jump_tau_before_s"], 50),
                     "tau_after": _q(g["jump_tau_after_s"], 50),
                     "err_before": _q(g["jump_err_before_median_s"], 50),
                     "err_first": _q(g["jump_err_first_window_median_s"], 50),
                     "err_later": _q(g["jump_err_later_median_s"], 50),
                     "reconverged": int(re.notna().sum()), "reconverge_s": _q(re, 50)})
    return rows
