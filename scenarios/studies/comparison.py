"""The comparison study: every law family along its tuning knob, at equal robustness
(``map-testbed compare``; the report is :mod:`scenarios.studies.comparison_report`).

A claim that a law is better holds only against the strongest baseline given the same
information and tuned to the same robustness requirement (STYLE.md 21). So:

1. **Families and knobs** (:data:`FAMILIES`): the scheduled classical laws ``pi-scheduled``
   (its SIMC closed-loop time-constant factor and setpoint weight) and ``smith-pi`` (its lambda),
   and the LPV laws ``lpv-imc`` (its small-gain margin kappa and reference time constant) and
   ``lpv-2dof`` (its reference path, the integrator reference's delay factor, and its band margin:
   the shipped design, certified for 1.25 x the estimate, and one certified for 2 x, synthesized
   by the study). The fixed PI is the reference of R's last two clauses.
2. **The requirement R** (:class:`Requirement`), judged on the training seed for every setting:
   the 90th-percentile overshoot (unreachable steps left out) with the delay under-estimated by
   2x (``paper_delay_underestimate``) at most 10 %; no sustained oscillation (no patient with 2
   or more reference crossings, 1 mmHg hysteresis, in the last 600 s of any scenario); time below
   65 mmHg no worse than the fixed PI's (cohort total, within 1 %); total drug within +10 % of
   the fixed PI's (cohort total), on each of the three scenarios.
3. **Selection** on the training seed (:data:`TRAINING_SEED`): in each family, the setting that
   meets R with the best nominal IAE, J = median IAE on paper_tracking / the fixed PI's + the
   same on paper_disturbance_noise (exact scheduling).
4. **Reporting** on seeds never used for tuning (:data:`REPORTING_SEEDS`): the selected settings
   (and the fixed PI, the paper-structure LPV and the shipped lpv-2dof) on the nominal scenarios
   with exact scheduling and on the estimator, and under each robustness condition: the delay
   under-estimated 2x, K mis-scaled by 0.7 and 1.4 (``oracle_error.K_scale``), scheduling on the
   estimator. Paired win fractions with Wilson intervals.

Every setting is a trial of its own (:func:`scenarios.studies.trial.run_trial`: Dask, resumable,
an interrupted study continues where it stopped) on the batched engine, whose every metric is
bit-identical to the per-run engine's (``benchmarks/trial.py --check``; ``engine="per-run"``
runs the reference engine instead); a setting with an incomplete run does not meet R. Every
number of the report comes from the per-patient tables.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from map_interfaces.errors import CohortError
from map_interfaces.scenario import load_scenario
from scenarios.studies.cohort_summary import wilson_interval
from scenarios.studies.trial import TrialSpec, run_trial

TRAINING_SEED = 5000
REPORTING_SEEDS = (5101, 5102)
#: The laws the comparison judges (item 5): the LPV against the two scheduled classical laws.
CHALLENGER = "lpv-imc"
CLASSICAL = ("pi-scheduled", "smith-pi")
#: Reported beside the selected settings (as shipped, not tuned here).
REFERENCE_LAWS: tuple[tuple[str, Mapping[str, Any]], ...] = (("pi", {}), ("lpv", {}),
                                                            ("lpv-2dof", {}))
WIN_TARGET = 0.60

#: Scenario variants: name -> (shipped scenario, changes merged into its document).
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "tracking": ("paper_tracking", {}),
    "disturbance": ("paper_disturbance_noise", {}),
    "underestimate": ("paper_delay_underestimate", {}),
    "K0.7": ("paper_tracking", {"oracle_error": {"K_scale": 0.7}}),
    "K1.4": ("paper_tracking", {"oracle_error": {"K_scale": 1.4}}),
    "tracking-estimator": ("paper_tracking", {"scheduling": {"source": "estimator"}}),
    "disturbance-estimator": ("paper_disturbance_noise", {"scheduling": {"source": "estimator"}}),
}
TRAINING_VARIANTS = ("tracking", "disturbance", "underestimate")
#: a patient whose scheduled K was off by more than this in 10 % of the run (``est_K_err_p90_pct``)
#: was scheduled on a wrong estimate (the report counts them on the estimator variants)
K_ESTIMATE_OFF_PCT = 40.0
NOMINAL = ("tracking", "disturbance")
ROBUSTNESS = ("underestimate", "K0.7", "K1.4", "tracking-estimator")


@dataclass(frozen=True)
class Requirement:
    """R: the robustness every family is tuned to (module docstring, step 2)."""

    overshoot_p90_pct: float = 10.0        # with the delay under-estimated 2x
    tail_window_s: float = 600.0           # sustained oscillation: crossings in the last window
    tail_crossings_max: int = 1
    hypotension_vs_pi: float = 1.01        # cohort time below 65 mmHg <= this x the fixed PI's
    drug_vs_pi: float = 1.10               # cohort drug <= this x the fixed PI's

    def text(self) -> str:
        return (f"90th-percentile overshoot <= {self.overshoot_p90_pct:g} % with the delay "
                f"under-estimated 2x (unreachable steps left out); no patient with "
                f"{self.tail_crossings_max + 1} or more reference crossings (1 mmHg hysteresis) "
                f"in the last {self.tail_window_s:g} s of any scenario; cohort time below "
                f"65 mmHg at most {self.hypotension_vs_pi:g} x the fixed PI's and total drug "
                f"at most {self.drug_vs_pi:g} x the fixed PI's, on each scenario")


@dataclass(frozen=True)
class Family:
    """A law family and the settings of its knobs the study sweeps (``main``: the front's axis)."""

    law: str
    main: str
    settings: tuple[Mapping[str, Any], ...]
    knobs_doc: str


def _grid(**axes: Sequence[Any]) -> tuple[dict[str, Any], ...]:
    names = list(axes)
    return tuple(dict(zip(names, values, strict=True))
                 for values in itertools.product(*(axes[n] for n in names)))


#: ``lpv-2dof``'s band margin: the file of a design certified for a true delay up to 2 x the
#: estimate, synthesized by the study into its output folder (``design_2x``).
DESIGN_2X = "@design_2x"

FAMILIES: tuple[Family, ...] = (
    Family("pi-scheduled", "tau_c_factor",
           _grid(tau_c_factor=(0.75, 1.0, 1.5, 2.0, 3.0),
                 setpoint_weight=(0.0, 0.25, 0.5, 0.75, 1.0)),
           "tau_c = max(c theta, 10 s), c = tau_c_factor; setpoint weight b"),
    Family("smith-pi", "closed_loop_time_constant_s",
           _grid(closed_loop_time_constant_s=(35.0, 50.0, 60.0, 70.0, 75.0, 80.0, 85.0, 100.0,
                                              140.0)),
           "lambda, the delay-free closed-loop time constant [s]"),
    Family("lpv-imc", "small_gain_margin",
           _grid(small_gain_margin=(1.0, 1.25, 1.5, 2.0, 3.0), reference_time_constant_s=(10.0, 20.0)),
           "kappa, the small-gain margin (>= 1, certified for 2 x the estimate); reference time "
           "constant T_r [s]"),
    Family("lpv-2dof", "ref_delay_factor",
           (*_grid(ref_delay_factor=(1.0, 1.5, 2.0, 3.0)),
            *_grid(ref_delay_factor=(1.0, 2.0), design_path=(DESIGN_2X,))),
           "c_ref, the integrator reference's delay factor; the band margin (the shipped "
           "design, 1.25 x; design_path = a design certified for 2 x)"),
)


@dataclass(frozen=True)
class ComparisonSpec:
    """Sizes and seeds of a study (defaults: those of docs/comparison.md)."""

    train_patients: int = 60
    report_patients: int = 100
    training_seed: int = TRAINING_SEED
    reporting_seeds: tuple[int, ...] = REPORTING_SEEDS
    duration_s: float | None = None
    requirement: Requirement = field(default_factory=Requirement)
    families: tuple[Family, ...] = FAMILIES

    def __post_init__(self) -> None:
        if self.training_seed in self.reporting_seeds:
            raise CohortError(f"reporting_seeds: must not contain the training seed "
                              f"{self.training_seed}, got {list(self.reporting_seeds)}")
        for name in ("train_patients", "report_patients"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise CohortError(f"{name}: must be a positive integer, got {v!r}")


def setting_label(law: str, params: Mapping[str, Any]) -> str:
    """A short, file-name-safe label of a setting (``pi-scheduled_tau_c_factor=1_...``)."""
    parts = [law] + [f"{k}={'2x' if v == DESIGN_2X else (f'{v:g}' if isinstance(v, float) else v)}"
                     for k, v in sorted(params.items())]
    return "_".join(parts)


def write_variants(folder: Path, duration_s: float | None) -> dict[str, str]:
    """The scenario file of every variant in ``folder`` (name -> path)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, (base, changes) in VARIANTS.items():
        data = load_scenario(base).model_dump(mode="json")
        data["name"] = f"{base}--{name}"
        for key, value in changes.items():
            data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
        if duration_s is not None:
            data["duration_s"] = duration_s
        path = folder / f"{data['name']}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        out[name] = str(path)
    return out


@dataclass
class StudyContext:
    """Where a study writes, how it runs its cohorts, and its resolved design files."""

    out: Path
    spec: ComparisonSpec
    workers: int = 1
    scheduler: str | None = None
    progress: bool = True
    engine: str = "batched"
    design_2x: str | None = None
    variants: dict[str, str] = field(default_factory=dict)
    log: Callable[[str], None] = print

    def params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """``params`` with the study's design-file placeholders resolved."""
        out = dict(params)
        if out.get("design_path") == DESIGN_2X:
            if self.design_2x is None:
                raise CohortError("design_path: the 2x lpv-2dof design was not synthesized")
            out["design_path"] = self.design_2x
        return out

    def table(self, law: str, params: Mapping[str, Any], seed: int, n: int,
              variants: Sequence[str]) -> pd.DataFrame:
        """Per-patient table of one setting on ``variants`` (a resumable trial of its own)."""
        folder = self.out / "runs" / f"seed{seed}" / setting_label(law, params)
        run = run_trial(TrialSpec(n_patients=n, scenarios=tuple(self.variants[v] for v in variants),
                                  controllers=(law,), seed=seed,
                                  law_params={law: self.params(params)}, series_patients=(),
                                  engine=self.engine),
                        folder, workers=self.workers, scheduler=self.scheduler,
                        in_process=self.scheduler is None and self.workers == 1,
                        progress=self.progress, figures=False, say=self.log)
        if run.outputs is None:
            raise CohortError(f"{folder}: {len(run.missing)} chunks missing ({run.errors[:1]}); "
                              "re-run to resume")
        df = run.outputs.per_patient.copy()
        failed = df[~df["complete"].astype(bool)]
        if len(failed):  # kept: such a setting does not meet R (meets, "complete")
            self.log(f"{folder.name}: {len(failed)} runs incomplete, first "
                     f"{failed.iloc[0]['scenario']} patient {failed.iloc[0]['patient']}: "
                     f"{failed.iloc[0]['error']}")
        df["variant"] = df["scenario"].str.split("--").str[-1]
        return df


def quantiles(df: pd.DataFrame) -> dict[str, float]:
    """The numbers R and the selection read from one setting's training table."""
    out: dict[str, float] = {}
    for v, g in df.groupby("variant"):
        out[f"{v}_iae_median"] = float(g["iae_mmhg_s"].median())
        ov = g["max_overshoot_pct"].to_numpy(dtype=float)
        ov = ov[np.isfinite(ov)]
        out[f"{v}_overshoot_p90"] = float(np.percentile(ov, 90)) if ov.size else math.nan
        out[f"{v}_tail_crossings_max"] = float(g["tail_oscillation_crossings"].max())
        out[f"{v}_hypotension_total_s"] = float(g["time_below_hypotension_s"].sum())
        out[f"{v}_drug_total_ml"] = float(g["total_drug_ml"].sum())
        out[f"{v}_unreachable_patients"] = float((g["unreachable_steps"] > 0).sum())
        out[f"{v}_incomplete_runs"] = float((~g["complete"].astype(bool)).sum())
        if "est_K_err_p90_pct" in g:
            out[f"{v}_K_estimate_off_patients"] = float((g["est_K_err_p90_pct"]
                                                         > K_ESTIMATE_OFF_PCT).sum())
    return out


def meets(q: Mapping[str, float], pi: Mapping[str, float], req: Requirement,
          variants: Sequence[str] = TRAINING_VARIANTS) -> dict[str, bool]:
    """Each clause of R for a setting's :func:`quantiles` ``q``, the fixed PI's ``pi``."""
    return {
        "complete": all(q[f"{v}_incomplete_runs"] == 0 for v in variants),
        "overshoot": q["underestimate_overshoot_p90"] <= req.overshoot_p90_pct,
        "oscillation": all(q[f"{v}_tail_crossings_max"] <= req.tail_crossings_max
                           for v in variants),
        "hypotension": all(q[f"{v}_hypotension_total_s"]
                           <= req.hypotension_vs_pi * pi[f"{v}_hypotension_total_s"] + 1e-9
                           for v in variants),
        "drug": all(q[f"{v}_drug_total_ml"] <= req.drug_vs_pi * pi[f"{v}_drug_total_ml"]
                    for v in variants),
    }


def objective(q: Mapping[str, float], pi: Mapping[str, float]) -> float:
    """J: nominal median IAE relative to the fixed PI, tracking plus disturbance."""
    return sum(q[f"{v}_iae_median"] / pi[f"{v}_iae_median"] for v in NOMINAL)


def paired_win(a: pd.DataFrame, b: pd.DataFrame, variant: str, metric: str = "iae_mmhg_s"
               ) -> dict[str, Any]:
    """Share of patients where ``a`` has the lower ``metric`` than ``b`` on ``variant``."""
    x = a[a.variant == variant].set_index("patient")[metric]
    y = b[b.variant == variant].set_index("patient")[metric]
    common = x.index.intersection(y.index)
    wins, n = int((x[common] < y[common]).sum()), len(common)
    lo, hi = wilson_interval(wins, n)
    return {"variant": variant, "n": n, "wins": wins, "fraction": wins / n if n else math.nan,
            "ci": [lo, hi], "median_a": float(x[common].median()),
            "median_b": float(y[common].median())}


@dataclass
class StudyResult:
    """What the report needs: the training sweep, the selection, the reporting tables."""

    spec: ComparisonSpec
    training: pd.DataFrame                  # one row per setting (quantiles, R clauses, J)
    selected: dict[str, dict[str, Any]]     # law -> its selected setting's params
    reporting: dict[int, dict[str, pd.DataFrame]]   # seed -> label -> per-patient table
    verdicts: list[dict[str, Any]]
    labels: dict[str, tuple[str, dict[str, Any]]]   # label -> (law, params)


def _train(ctx: StudyContext) -> tuple[pd.DataFrame, dict[str, float]]:
    spec = ctx.spec
    pi = quantiles(ctx.table("pi", {}, spec.training_seed, spec.train_patients, TRAINING_VARIANTS))
    rows = []
    for fam in spec.families:
        for params in fam.settings:
            q = quantiles(ctx.table(fam.law, params, spec.training_seed, spec.train_patients,
                                    TRAINING_VARIANTS))
            ok = meets(q, pi, spec.requirement)
            rows.append({"law": fam.law, "label": setting_label(fam.law, params),
                         "params": json.dumps(dict(params), sort_keys=True), **q,
                         **{f"R_{k}": v for k, v in ok.items()}, "meets_R": all(ok.values()),
                         "J": objective(q, pi)})
    return pd.DataFrame(rows), pi


def select(training: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """The family's setting with the lowest J among those that meet R (none: the family has no
    setting under R and is reported as such)."""
    out = {}
    for law, g in training.groupby("law", sort=False):
        ok = g[g["meets_R"]]
        if len(ok):
            out[str(law)] = json.loads(ok.sort_values("J").iloc[0]["params"])
    return out


def run_study(spec: ComparisonSpec, out: str | Path, *, workers: int = 1,
              scheduler: str | None = None, progress: bool = True, engine: str = "batched",
              log: Callable[[str], None] = print) -> StudyResult:
    """Steps 1-4 of the module docstring into ``out`` (resumable). Without ``scheduler`` one
    local Dask cluster of ``workers`` processes serves every cohort of the study."""
    if scheduler is None and workers > 1:
        from distributed import LocalCluster

        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0", scheduler_kwargs={"dashboard": False}) as cluster:
            return run_study(spec, out, workers=workers, scheduler=cluster.scheduler_address,
                             progress=progress, engine=engine, log=log)
    ctx = StudyContext(Path(out), spec, workers, scheduler, progress, engine, log=log)
    ctx.variants = write_variants(ctx.out / "scenarios", spec.duration_s)
    if any(p.get("design_path") == DESIGN_2X for f in spec.families for p in f.settings):
        ctx.design_2x = str(two_dof_design_2x(ctx.out / "designs", log))
    training, _ = _train(ctx)
    selected = select(training)
    labels: dict[str, tuple[str, dict[str, Any]]] = {
        f"{law} (selected)": (law, params) for law, params in selected.items()}
    labels.update({f"{law} (as shipped)": (law, dict(params)) for law, params in REFERENCE_LAWS})
    reporting: dict[int, dict[str, pd.DataFrame]] = {}
    verdicts = []
    for seed in spec.reporting_seeds:
        tables = {label: ctx.table(law, params, seed, spec.report_patients, tuple(VARIANTS))
                  for label, (law, params) in labels.items()}
        reporting[seed] = tables
        lpv = tables.get(f"{CHALLENGER} (selected)")
        for rival in CLASSICAL:
            other = tables.get(f"{rival} (selected)")
            if lpv is None or other is None:
                continue
            for variant in ("tracking", "disturbance", "tracking-estimator",
                            "disturbance-estimator"):
                w = paired_win(lpv, other, variant)
                w.update(seed=seed, rival=rival,
                         holds=bool(w["fraction"] >= WIN_TARGET and w["median_a"] < w["median_b"]))
                verdicts.append(w)
    return StudyResult(spec, training, selected, reporting, verdicts, labels)


def two_dof_design_2x(folder: Path, log: Callable[[str], None]) -> Path:
    """lpv-2dof's band margin knob: a design certified for a true delay up to 2 x the estimate
    (the shipped settings with c_hi = 2), synthesized once into ``folder`` (about 5 min)."""
    from dataclasses import replace

    from gain_synthesis.two_dof_synthesis import TwoDofSettings, run_two_dof_synthesis
    from lpv_controller_node.two_dof_design import TwoDofDesign, save_two_dof_design

    path = folder / "lpv_2dof_design_2x.json"
    if path.is_file():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    log("lpv-2dof: synthesizing the design certified for 2 x the estimate (c_hi = 2) ...")
    run = run_two_dof_synthesis(replace(TwoDofSettings(), c_hi=2.0), margins=False)
    if not run.ok:
        raise CohortError("design_2x: the c_hi = 2 lpv-2dof synthesis failed its checks")
    tmp = path.with_suffix(".tmp")
    save_two_dof_design(TwoDofDesign.from_dict(run.document), tmp)
    tmp.replace(path)
    return path
