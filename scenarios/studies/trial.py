"""In-silico trials: N patients x scenarios x laws on the batched engine, chunked, on Dask, resumable.

A trial runs patients ``0 .. N-1`` of the Table-I cohort drawn from the trial seed (patient ``i``
is the cohort's patient ``i``, as in :mod:`scenarios.studies.cohort`) through every scenario with
every law. The unit of work is a *chunk* of consecutive patients: one Dask task runs the chunk
through every scenario and law (the patients' draws and discretisations are made once per chunk)
on the batched loop (:func:`scenarios.engine.batch.loop.simulate_batch`), or per patient on the
per-run engine (:func:`scenarios.engine.closed_loop.simulate`) for a law without a batched step
(said once in the output) or with ``engine="per-run"``.

Per patient the metrics are those of the cohort (:func:`scenarios.studies.cohort.run_values`,
which calls :func:`scenarios.engine.metrics.compute_metrics`), so the two engines' tables are
equal by construction when their rows are. Full series are kept only for the requested
``series_patients``; every other row is reduced at once to the patient's metrics and to its true
MAP and infusion for the cohort percentile bands (:mod:`scenarios.studies.trial_outputs`).

Results do not depend on the chunk size or the number of workers: every output is computed
per patient or from all patients together (tables sorted by scenario, controller, patient; bands
from exact percentiles of all patients' values). A finished chunk is a folder
``DIR/chunks/c<start>-<stop>/`` whose ``done.json`` carries the chunk's task hash (scenarios,
laws and their code, gain grids, the estimator's and the kernels' code, seed, patients); a re-run
skips every finished chunk of the same hash, so an interrupted trial resumes.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.registry import BUILTIN, fingerprint, slug
from map_interfaces.errors import CohortError, ControlLawError
from map_interfaces.scenario import Scenario
from map_patient_node.coefficients import cohort_member
from scenarios.engine.batch import patient_kernel as pk
from scenarios.engine.batch.jit import FINGERPRINT as KERNELS_FINGERPRINT
from scenarios.engine.batch.loop import BatchUnsupported, simulate_batch, unsupported
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.engine.law_options import scheduling_override, with_law_params
from scenarios.studies.cohort import (
    DEFAULT_SCENARIOS,
    CohortSpec,
    check_study,
    dask_client,
    grid_fingerprint,
    load_scenarios,
    patient_scenario,
    resolve_grids,
    run_values,
    series_of,
)
from scenarios.studies.envelope import design_envelope, exposure_flags
from scheduling_estimator.estimator import source_fingerprint

TRIAL_SCHEMA = 1
#: every built-in law
TRIAL_CONTROLLERS = tuple(BUILTIN)
DEFAULT_CHUNK_SIZE = 100
ENGINES = ("batched", "per-run")


@dataclass(frozen=True)
class TrialSpec:
    """What a trial runs: patients ``0 .. n_patients-1`` x ``scenarios`` x ``controllers``.

    ``scenarios`` are shipped names or YAML paths, ``controllers`` law specs; ``seed`` is the
    cohort seed; ``duration_s`` optionally shortens every run [s]; ``scheduling`` ("oracle" or
    "estimator") overrides every scenario's ``scheduling.source``; ``law_params`` are merged into
    each scenario's ``controller.law_params``; ``series_patients`` are the patients whose full
    series are written; ``engine`` is "batched" (default) or "per-run" (every run on
    :func:`~scenarios.engine.closed_loop.simulate`, the reference).
    """

    n_patients: int
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    controllers: tuple[str, ...] = TRIAL_CONTROLLERS
    seed: int = 0
    duration_s: float | None = None
    scheduling: str | None = None
    law_params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    series_patients: tuple[int, ...] = (0,)
    engine: str = "batched"

    def __post_init__(self) -> None:
        check_study(self.n_patients, self.seed, self.scenarios, self.controllers,
                    self.duration_s)
        if self.scheduling not in (None, "oracle", "estimator"):
            raise CohortError(f"scheduling: 'oracle' or 'estimator', got {self.scheduling!r}")
        if self.engine not in ENGINES:
            raise CohortError(f"engine: one of {', '.join(ENGINES)}, got {self.engine!r}")
        for p in self.series_patients:
            if isinstance(p, bool) or not isinstance(p, int) or p < 0:
                raise CohortError(f"series_patients: non-negative integers, got {p!r}")


def trial_scenarios(spec: TrialSpec) -> list[Scenario]:
    """The scenarios as the trial runs them (duration, scheduling source, law parameters)."""
    params = {k: dict(v) for k, v in spec.law_params.items()}
    out = []
    for base in load_scenarios(spec.scenarios):
        changes: dict[str, Any] = {}
        if spec.duration_s is not None:
            changes["duration_s"] = spec.duration_s
        sched = scheduling_override(base, spec.scheduling)
        if sched is not None:
            changes["scheduling"] = sched
        sc = base.with_overrides(**changes) if changes else base
        reason = unsupported(sc)
        if reason is not None:
            raise CohortError(f"scenarios: {sc.name}: {reason} (run it with map-testbed cohort)")
        out.append(with_law_params(sc, params))
    return out


@dataclass(frozen=True)
class ChunkTask:
    """Patients ``start .. stop-1`` through every scenario and law (one Dask task)."""

    start: int
    stop: int
    scenarios: tuple[Scenario, ...]
    controllers: tuple[str, ...]
    seed: int
    engine: str
    series_patients: tuple[int, ...]
    task_hash: str

    @property
    def name(self) -> str:
        return f"c{self.start:06d}-{self.stop:06d}"


def plan_chunks(spec: TrialSpec, scenarios: list[Scenario], grids: Mapping[str, GainGrid | None],
                chunk_size: int) -> list[ChunkTask]:
    """The trial's chunks in patient order, each with the hash of what it depends on."""
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise CohortError(f"chunk_size: must be a positive integer, got {chunk_size!r}")
    common = {
        "schema": TRIAL_SCHEMA, "engine": spec.engine, "seed": spec.seed,
        "kernels": KERNELS_FINGERPRINT if spec.engine == "batched" else None,
        "scenarios": [sc.model_dump(mode="json") for sc in scenarios],
        "controllers": list(spec.controllers),
        "law_sources": [fingerprint(c) for c in spec.controllers],
        "gain_grids": {k: grid_fingerprint(g) if g is not None else None for k, g in grids.items()},
        "estimator": source_fingerprint() if any(sc.scheduling.source == "estimator"
                                                 for sc in scenarios) else None,
    }
    tasks = []
    for start in range(0, spec.n_patients, chunk_size):
        stop = min(start + chunk_size, spec.n_patients)
        series = tuple(p for p in sorted(set(spec.series_patients)) if start <= p < stop)
        doc = {**common, "start": start, "stop": stop, "series": list(series)}
        thash = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
        tasks.append(ChunkTask(start, stop, tuple(scenarios), tuple(spec.controllers), spec.seed,
                               spec.engine, series, thash))
    return tasks


# --- one chunk (a Dask task) ---------------------------------------------------------------------

@dataclass
class ChunkResult:
    """What a chunk returns: per-patient metric rows, band rows, sampled series, notes."""

    task: ChunkTask
    metrics: pd.DataFrame
    bands: dict[str, np.ndarray]  # "<scenario>|<controller>|map" / "|infusion": float32 (n, steps)
    series: dict[tuple[str, str, int], pd.DataFrame]
    per_patient: tuple[str, ...]  # controllers this chunk ran on the per-run engine
    notes: tuple[str, ...]
    patient_steps: int
    elapsed_s: float


def band_key(scenario: str, controller: str, variable: str) -> str:
    return f"{scenario}|{slug(controller)}|{variable}"


def _per_run(base: Scenario, controller: str, patients: range, seed: int,
             grid: GainGrid | None) -> list[tuple[dict[str, np.ndarray], bool, str,
                                                  list[StepRecord]]]:
    """Each patient on the per-run engine: (series, complete, error, rows)."""
    out = []
    for i in patients:
        sc = patient_scenario(base, i, seed)
        try:
            res = simulate(sc, controller, gain_grid=grid if controller == "lpv" else None)
            ok = res.complete and len(res.records) == sc.n_steps
            error, records = "" if ok else (res.reason or "incomplete"), res.records
        except (ValueError, ArithmeticError, ControlLawError) as exc:
            ok, error, records = False, f"{type(exc).__name__}: {exc}", []
        out.append((series_of(records) if records else {}, ok, error, records))
    return out


def run_chunk(task: ChunkTask, grids: Mapping[str, GainGrid | None]) -> ChunkResult:
    """Run one chunk through every scenario and law (executed on a Dask worker)."""
    t0 = time.perf_counter()
    patients = range(task.start, task.stop)
    coefficients = [asdict(cohort_member(task.seed, i)[0]) for i in patients]
    rows: list[dict[str, Any]] = []
    bands: dict[str, np.ndarray] = {}
    series: dict[tuple[str, str, int], pd.DataFrame] = {}
    per_patient: list[str] = []
    notes: list[str] = []
    steps = 0
    for base in task.scenarios:
        grid = grids.get(base.name)
        envelope = design_envelope(grid)
        n_steps = base.n_steps
        draws = pk.cohort_draws(base, task.seed, patients)
        packed = pk.pack(draws, base.control_period_s, n_steps) if task.engine == "batched" \
            else None
        for controller in task.controllers:
            map_rows = np.full((len(patients), n_steps), np.nan, dtype=np.float32)
            inf_rows = np.full((len(patients), n_steps), np.nan, dtype=np.float32)
            batch = None
            if task.engine == "batched":
                try:
                    batch = simulate_batch(base, draws, controller,
                                           gain_grid=grid if controller == "lpv" else None,
                                           packed=packed)
                except BatchUnsupported:
                    per_patient.append(controller)
                except Exception as exc:  # a (user's) batched step failed: run per patient
                    notes.append(f"{base.name}/{controller} patients {task.start}-"
                                 f"{task.stop - 1}: batched step failed ({type(exc).__name__}: "
                                 f"{exc}); ran per patient")
            if batch is not None:
                map_rows[:] = batch.column("map_true_mmhg")
                inf_rows[:] = batch.column("infusion_ml_per_h")
                runs = [(batch.series(j), True, "") for j in range(len(patients))]
                records: list[list[StepRecord]] = []
            else:
                per_run = _per_run(base, controller, patients, task.seed, grid)
                runs = [(s, ok, error) for s, ok, error, _ in per_run]
                records = [r for _, _, _, r in per_run]
                for j, (s, _, _) in enumerate(runs):
                    m = len(s["t_s"]) if s else 0
                    map_rows[j, :m] = s["map_true_mmhg"] if m else []
                    inf_rows[j, :m] = s["infusion_ml_per_h"] if m else []
            for j, (s, ok, error) in enumerate(runs):
                i = patients[j]
                row: dict[str, Any] = {"scenario": base.name, "controller": slug(controller),
                                       "patient": i, "complete": ok, "error": error}
                row.update({f"coef_{k}": v for k, v in coefficients[j].items()})
                values = run_values(s, base) if s else {}
                row.update(values)
                row.update(exposure_flags(values, envelope))
                rows.append(row)
                steps += len(s["t_s"]) if s else 0
                if i in task.series_patients:
                    series[(base.name, slug(controller), i)] = (
                        batch.frame(j) if batch is not None else pd.DataFrame(
                            [r.row() for r in records[j]], columns=StepRecord.columns()))
            bands[band_key(base.name, controller, "map")] = map_rows
            bands[band_key(base.name, controller, "infusion")] = inf_rows
            del batch, runs, records  # this law's rows: free before the next law allocates its own
    return ChunkResult(task, pd.DataFrame(rows), bands, series, tuple(dict.fromkeys(per_patient)),
                       tuple(notes), steps, time.perf_counter() - t0)


# --- the driver ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class TrialRun:
    """Outcome of :func:`run_trial` (times are wall-clock seconds)."""

    out_dir: Path
    n_chunks: int
    n_executed: int
    n_skipped: int
    missing: tuple[str, ...]
    per_patient_laws: tuple[str, ...]
    notes: tuple[str, ...]
    errors: tuple[str, ...]
    patient_steps: int
    compute_time_s: float
    wall_time_s: float
    outputs: Any  # scenarios.studies.trial_outputs.TrialOutputs, or None when incomplete

    @property
    def complete(self) -> bool:
        return not self.missing


def run_trial(spec: TrialSpec, out_dir: str | Path, *, workers: int = 2,
              scheduler: str | None = None, chunk_size: int = DEFAULT_CHUNK_SIZE,
              gain_grid: GainGrid | None = None, in_process: bool = False,
              progress: bool = True, max_chunks: int | None = None,
              figures: bool = True, say: Any = None) -> TrialRun:
    """Run (or resume) a trial into ``out_dir`` and write its tables, bands, figures and summary.

    Parameters
    ----------
    workers: LocalCluster size (processes, one thread each) when ``scheduler`` is None.
    scheduler: address of an existing Dask scheduler (``tcp://host:8786``).
    chunk_size: patients per task (results do not depend on it).
    gain_grid: LPV gains for every scenario (default: each scenario's grid, the shipped one).
    in_process: run the chunks here, one after the other, without Dask.
    max_chunks: execute at most this many pending chunks, then stop (a partial, resumable trial).
    figures: draw the band figures (the tables are written either way).
    say: where the one-line notes go (default: print to stderr).
    """
    from tqdm import tqdm

    from scenarios.studies import trial_outputs as outputs

    tell = say or (lambda text: print(text, file=sys.stderr, flush=True))
    t_wall = time.perf_counter()
    out = Path(out_dir)
    scenarios = trial_scenarios(spec)
    grids = trial_grids(spec, gain_grid)
    tasks = plan_chunks(spec, scenarios, grids, chunk_size)
    pending = [t for t in tasks if not outputs.chunk_done(out, t)]
    n_skipped = len(tasks) - len(pending)
    if max_chunks is not None:
        pending = pending[:max_chunks]
    outputs.write_manifest(out, spec, scenarios, grids, chunk_size)
    bar = tqdm(total=sum(t.stop - t.start for t in pending), desc="trial", unit="patient",
               disable=not progress, file=sys.stderr, smoothing=0.05)
    per_patient: dict[str, None] = {}
    notes: list[str] = []
    errors: list[str] = []
    executed = steps = 0

    def done(result: ChunkResult) -> None:
        nonlocal executed, steps
        new = [c for c in result.per_patient if c not in per_patient]
        for c in new:
            per_patient[c] = None
            tell(f"trial: {c!r} has no batched step: its runs use the per-run engine (correct, "
                 "slower)")
        for note in result.notes:
            tell(f"trial: {note}")
        notes.extend(result.notes)
        outputs.write_chunk(out, result)
        executed += 1
        steps += result.patient_steps
        bar.update(result.task.stop - result.task.start)

    t0 = time.perf_counter()
    try:
        if in_process or not pending:
            for task in pending:
                done(run_chunk(task, grids))
        else:
            from distributed import as_completed

            with dask_client(workers, scheduler) as client:
                t0 = time.perf_counter()  # the cluster's start-up is not compute time
                ref = client.scatter(dict(grids), broadcast=True)
                futures = {client.submit(run_chunk, t, ref, pure=False, key=f"trial-{t.name}-"
                                         f"{t.task_hash[:12]}"): t for t in pending}
                for fut in as_completed(futures):
                    task = futures[fut]
                    try:
                        done(fut.result())
                    except Exception as exc:  # a lost worker etc.: left for the next run
                        errors.append(f"{task.name}: {type(exc).__name__}: {exc}")
                    fut.release()
    finally:
        bar.close()
    compute_s = time.perf_counter() - t0
    missing = tuple(t.name for t in tasks if not outputs.chunk_done(out, t))
    result = None
    if not missing:
        result = outputs.assemble(out, spec, scenarios, tasks, grids, figures=figures)
    return TrialRun(out, len(tasks), executed, n_skipped, missing, tuple(per_patient),
                    tuple(notes), tuple(errors), steps, compute_s, time.perf_counter() - t_wall,
                    result)


def trial_grids(spec: TrialSpec, gain_grid: GainGrid | None = None) -> dict[str, GainGrid | None]:
    """The LPV gain grid of each scenario (``gain_grid`` for all, else each scenario's file)."""
    view = CohortSpec(scenarios=spec.scenarios, n_patients=spec.n_patients,
                      controllers=spec.controllers, seed=spec.seed)
    return resolve_grids(view, gain_grid)
