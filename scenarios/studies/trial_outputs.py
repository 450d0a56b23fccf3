"""A trial's files: finished chunks, the per-patient table, percentile bands, rare events, figures.

Layout of a trial folder ``DIR``::

    DIR/trial.json                     the spec, the scenarios as run, gain grids, chunk size
    DIR/chunks/c<start>-<stop>/        one finished chunk: metrics.parquet, bands.npz, done.json
    DIR/series/<scenario>/<law>/p<i>.parquet   full rows of the requested patients (StepRecord)
    DIR/per_patient.parquet            one row per scenario, law, patient (sorted)
    DIR/bands.parquet                  per scenario, law and step: 5/25/50/75/95 % of the true
                                       MAP and of the infusion over all patients
    DIR/bands_<scenario>.png           those bands, one panel pair per law
    DIR/rare_events.csv / .md          events per scenario and law, exact upper bounds
    DIR/trial_summary.md / .json       the above in one page, with medians

Bands are exact percentiles (numpy's linear interpolation between order statistics) of the
float32 values of all patients at each step: a percentile depends only on the set of values, so
the bands are the same for any chunk size, worker count or completion order. float32 keeps
7 significant digits (1e-5 mmHg at 100 mmHg). A ``done.json`` is written last, so a chunk
folder without it is ignored and re-run.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.registry import display_name, slug
from map_interfaces.scenario import Scenario
from scenarios.engine.batch.jit import FINGERPRINT as KERNELS_FINGERPRINT
from scenarios.studies.cohort import grid_fingerprint, write_json_atomic
from scenarios.studies.rare_events import RARE_EVENTS, rare_event_markdown, rare_event_table

PERCENTILES = (5, 25, 50, 75, 95)
BAND_VARIABLES = {"map": ("map_true_mmhg", "true MAP [mmHg]"),
                  "infusion": ("infusion_ml_per_h", "infusion [ml/h]")}
#: medians shown in the summary
SUMMARY_METRICS = (("iae_mmhg_s", "IAE [mmHg s]"), ("time_in_band_fraction", "in band [-]"),
                   ("time_below_hypotension_s", "< 65 mmHg [s]"),
                   ("max_overshoot_pct", "overshoot [%]"), ("total_drug_ml", "drug [ml]"))
_STEP_BLOCK = 400  # time steps per percentile block (bounds the memory of the band pass)


def chunk_dir(out: Path, task: Any) -> Path:
    return out / "chunks" / task.name


def chunk_done(out: Path, task: Any) -> bool:
    """The chunk's files are complete and for this task (its hash)."""
    try:
        doc = json.loads((chunk_dir(out, task) / "done.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("task_hash") == task.task_hash


def write_manifest(out: Path, spec: Any, scenarios: Sequence[Scenario],
                   grids: Mapping[str, GainGrid | None], chunk_size: int) -> None:
    write_json_atomic(out / "trial.json", {
        "kind": "map-testbed/trial", "n_patients": spec.n_patients, "seed": spec.seed,
        "controllers": list(spec.controllers), "engine": spec.engine,
        "scheduling": spec.scheduling, "duration_s": spec.duration_s, "chunk_size": chunk_size,
        "series_patients": list(spec.series_patients), "kernels": KERNELS_FINGERPRINT,
        "scenarios": [sc.model_dump(mode="json") for sc in scenarios],
        "gain_grids": {k: grid_fingerprint(g) if g else None for k, g in grids.items()}})


def _atomic(path: Path, write: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def series_path(out: Path, scenario: str, controller: str, patient: int) -> Path:
    return out / "series" / scenario / slug(controller) / f"p{patient:06d}.parquet"


def write_chunk(out: Path, result: Any) -> None:
    """Write one chunk's metrics, band rows and sampled series; ``done.json`` last."""
    d = chunk_dir(out, result.task)
    d.mkdir(parents=True, exist_ok=True)
    _atomic(d / "metrics.parquet", lambda p: result.metrics.to_parquet(p, index=False))
    keys = sorted(result.bands)
    arrays = {f"b{j}": result.bands[k] for j, k in enumerate(keys)}

    def savez(path: Path) -> None:
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    _atomic(d / "bands.npz", savez)
    for (scenario, controller, patient), frame in result.series.items():
        path = series_path(out, scenario, controller, patient)
        path.parent.mkdir(parents=True, exist_ok=True)
        _atomic(path, lambda p, f=frame: f.to_parquet(p, index=False))
    write_json_atomic(d / "done.json", {
        "task_hash": result.task.task_hash, "start": result.task.start, "stop": result.task.stop,
        "bands": {k: f"b{j}" for j, k in enumerate(keys)},
        "per_patient": list(result.per_patient), "notes": list(result.notes),
        "patient_steps": result.patient_steps, "elapsed_s": result.elapsed_s})


# --- assembly ------------------------------------------------------------------------------------

@dataclass
class TrialOutputs:
    """The assembled results (DataFrames) and the files they were written to."""

    per_patient: pd.DataFrame
    bands: pd.DataFrame
    rare_events: pd.DataFrame
    files: dict[str, Path]


def per_patient_table(out: Path, tasks: Sequence[Any]) -> pd.DataFrame:
    """The chunks' metric rows, sorted by scenario, controller, patient."""
    df = pd.concat([pd.read_parquet(chunk_dir(out, t) / "metrics.parquet") for t in tasks],
                   ignore_index=True)
    return df.sort_values(["scenario", "controller", "patient"], kind="stable").reset_index(
        drop=True)


def _percentiles(values: np.ndarray) -> np.ndarray:
    """:data:`PERCENTILES` of ``values`` (patients, steps) at every step, a block at a time."""
    pct = np.empty((len(PERCENTILES), values.shape[1]))
    for start in range(0, values.shape[1], _STEP_BLOCK):
        block = values[:, start:start + _STEP_BLOCK]
        f = np.nanpercentile if np.isnan(block).any() else np.percentile  # NaN: incomplete runs
        pct[:, start:start + _STEP_BLOCK] = f(block, PERCENTILES, axis=0)
    return pct


def band_table(out: Path, tasks: Sequence[Any], scenarios: Sequence[Scenario],
               controllers: Sequence[str], threads: int = 2) -> pd.DataFrame:
    """Percentiles of the true MAP and the infusion over all patients, per step.

    One (scenario, controller) at a time per thread (numpy's partition releases the GIL); each
    holds one variable of all patients (float32) while it works.
    """
    from concurrent.futures import ThreadPoolExecutor

    manifests = [json.loads((chunk_dir(out, t) / "done.json").read_text(encoding="utf-8"))
                 for t in tasks]
    n = sum(t.stop - t.start for t in tasks)

    def one(job: tuple[Scenario, str]) -> pd.DataFrame:
        sc, c = job
        frame: dict[str, Any] = {"scenario": sc.name, "controller": slug(c),
                                 "t_s": np.arange(sc.n_steps) * sc.control_period_s}
        values = np.empty((n, sc.n_steps), dtype=np.float32)
        for var in BAND_VARIABLES:
            key = f"{sc.name}|{slug(c)}|{var}"
            row = 0
            for t, m in zip(tasks, manifests, strict=True):
                with np.load(chunk_dir(out, t) / "bands.npz") as archive:
                    values[row:row + t.stop - t.start] = archive[m["bands"][key]]
                row += t.stop - t.start
            for q, p in zip(PERCENTILES, _percentiles(values), strict=True):
                frame[f"{var}_p{q}"] = p
        return pd.DataFrame(frame)

    jobs = [(sc, c) for sc in scenarios for c in controllers]
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        return pd.concat(list(pool.map(one, jobs)), ignore_index=True)


def plot_bands(bands: pd.DataFrame, scenario: Scenario, n_patients: int, path: Path) -> Path:
    """Median and 25-75 / 5-95 % bands of the true MAP and the infusion, one column per law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenarios.engine.plots import COLORS

    sub = bands[bands["scenario"] == scenario.name]
    laws = list(dict.fromkeys(sub["controller"]))
    fig, axes = plt.subplots(2, len(laws), figsize=(3.2 * len(laws) + 1, 5.6), sharex=True,
                             sharey="row", squeeze=False)
    ref = np.array([scenario.reference_at(t) for t in sub["t_s"].unique()])
    for j, law in enumerate(laws):
        g = sub[sub["controller"] == law]
        t_min = g["t_s"].to_numpy() / 60.0
        color = COLORS.get(law, f"C{j}")
        for row, (var, (_, label)) in enumerate(BAND_VARIABLES.items()):
            ax = axes[row, j]
            ax.fill_between(t_min, g[f"{var}_p5"], g[f"{var}_p95"], color=color, alpha=0.18,
                            lw=0, label="5-95 %")
            ax.fill_between(t_min, g[f"{var}_p25"], g[f"{var}_p75"], color=color, alpha=0.4,
                            lw=0, label="25-75 %")
            ax.plot(t_min, g[f"{var}_p50"], color=color, lw=1.2, label="median")
            if var == "map":
                ax.plot(t_min, ref[:len(t_min)], "k--", lw=0.8, label="reference")
                ax.axhline(scenario.hypotension_threshold_mmhg, color="0.4", lw=0.6, ls=":")
                ax.set_title(display_name(law), fontsize=10)
            if j == 0:
                ax.set_ylabel(label)
            if row == 1:
                ax.set_xlabel("time [min]")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{scenario.name}: {n_patients} patients, percentiles per time step",
                 fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def medians_markdown(per_patient: pd.DataFrame) -> str:
    lines = ["| scenario | controller | " + " | ".join(label for _, label in SUMMARY_METRICS)
             + " |", "|" + "---|" * (2 + len(SUMMARY_METRICS))]
    for (scenario, controller), g in per_patient.groupby(["scenario", "controller"], sort=True):
        cells = [f"{g[m].median():.4g}" for m, _ in SUMMARY_METRICS]
        lines.append(f"| {scenario} | {controller} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def assemble(out: Path, spec: Any, scenarios: Sequence[Scenario], tasks: Sequence[Any],
             grids: Mapping[str, GainGrid | None], *, figures: bool = True) -> TrialOutputs:
    """Read every finished chunk and write the trial's tables, bands, figures (unless
    ``figures`` is false) and summary."""
    files: dict[str, Path] = {}
    per_patient = per_patient_table(out, tasks)
    files["per_patient"] = out / "per_patient.parquet"
    _atomic(files["per_patient"], lambda p: per_patient.to_parquet(p, index=False))
    bands = band_table(out, tasks, scenarios, spec.controllers)
    files["bands"] = out / "bands.parquet"
    _atomic(files["bands"], lambda p: bands.to_parquet(p, index=False))
    rare = rare_event_table(per_patient)
    files["rare_events_csv"] = out / "rare_events.csv"
    rare.to_csv(files["rare_events_csv"], index=False)
    files["rare_events_md"] = out / "rare_events.md"
    files["rare_events_md"].write_text(rare_event_markdown(rare), encoding="utf-8")
    for sc in scenarios if figures else ():
        files[f"bands_{sc.name}"] = plot_bands(bands, sc, spec.n_patients,
                                               out / f"bands_{sc.name}.png")
    manifests = [json.loads((chunk_dir(out, t) / "done.json").read_text(encoding="utf-8"))
                 for t in tasks]
    per_patient_laws = sorted({c for m in manifests for c in m["per_patient"]})
    summary = {
        "spec": {**{k: v for k, v in asdict(spec).items() if k != "law_params"},
                 "law_params": {k: dict(v) for k, v in spec.law_params.items()}},
        "runs": len(per_patient), "incomplete": int((~per_patient["complete"]).sum()),
        "patient_steps": int(sum(m["patient_steps"] for m in manifests)),
        "chunk_compute_s": float(sum(m["elapsed_s"] for m in manifests)),
        "per_patient_laws": per_patient_laws,
        "rare_events": rare.to_dict("records"),
        "events": [asdict(e) for e in RARE_EVENTS],
        "files": {k: str(p.relative_to(out)) for k, p in files.items()},
    }
    files["summary_json"] = out / "trial_summary.json"
    write_json_atomic(files["summary_json"], summary)
    md = [f"# Trial: {spec.n_patients} patients x {len(scenarios)} scenarios x "
          f"{len(spec.controllers)} laws ({spec.engine} engine"
          + (f", scheduled on the {spec.scheduling}" if spec.scheduling else "") + ")", "",
          f"Seed {spec.seed}; {summary['runs']} runs, {summary['incomplete']} incomplete; "
          f"{summary['patient_steps']:,} patient-steps."]
    if per_patient_laws:
        md += ["", "Run per patient on the per-run engine (no batched step): "
               + ", ".join(per_patient_laws) + "."]
    md += ["", "## Rare events", "", "Patients with each event; in brackets the exact "
           "(Clopper-Pearson) one-sided 95 % upper bound on its rate.", "",
           rare_event_markdown(rare), "## Medians", "", medians_markdown(per_patient),
           "## Percentile bands", ""]
    md += [f"![{sc.name}](bands_{sc.name}.png)" for sc in scenarios if figures]
    files["summary_md"] = out / "trial_summary.md"
    files["summary_md"].write_text("\n".join(md) + "\n", encoding="utf-8")
    return TrialOutputs(per_patient, bands, rare, files)
