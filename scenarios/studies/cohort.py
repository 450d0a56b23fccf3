"""Virtual-cohort studies: every (scenario, controller, patient) run, in parallel on Dask, resumable.

Patient ``i`` of a cohort is ``cohort_index = i`` of the Table-I cohort drawn from the cohort seed
(:func:`map_patient_node.patient.draw_cohort`), so patient ``i`` is the same whatever the cohort
size, the scenario or the worker that runs it, and its noise stream is its own. The cohort seed
replaces each scenario's seed, so patient ``i`` is the same patient in every scenario.

Runs use the in-process closed loop (:func:`scenarios.engine.closed_loop.simulate`). Each finished run is
one small JSON file ``DIR/runs/<scenario>/<controller>/p<index>.json`` written atomically by the
driver (workers need no shared file system); a re-run skips every file whose ``task_hash`` matches
the task (scenario as run, controller, gain-grid fingerprint), so an interrupted study resumes and a
changed setting re-runs. The tables ``DIR/per_patient.csv`` / ``.parquet`` are assembled from those
files in sorted order, so they do not depend on the number of workers or the completion order.

Exposure: each run records the range and the largest rates of the true scheduling parameters
(finite differences over the control period); the tables flag runs that leave the design box (the
gain grid's axes) or exceed the design rate bounds (:func:`design_envelope`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from lpv_controller_node.gain_grid import GainGrid, load_gain_grid
from lpv_controller_node.registry import DEFAULT_CONTROLLERS, fingerprint, resolve, slug
from lpv_controller_node.step import gain_grid_path
from map_interfaces.errors import CohortError, ControlLawError, ControllerConfigError, GainGridError
from map_interfaces.scenario import Scenario, load_scenario, parse_scenario
from map_patient_node.step import patient_coefficients
from scenarios.engine.closed_loop import simulate
from scenarios.engine.formatting import jsonable
from scenarios.engine.law_options import with_law_params
from scenarios.engine.metrics import compute_metrics, delay_jump_metrics, estimation_metrics
from scenarios.engine.running_metrics import RunningMetrics
from scenarios.studies.envelope import DesignEnvelope, design_envelope, exposure_flags
from scenarios.studies.rare_events import harm_values
from scheduling_estimator.estimator import source_fingerprint

RECORD_SCHEMA = 1
DEFAULT_SCENARIOS = ("paper_tracking", "paper_disturbance_noise", "paper_delay_underestimate")


@dataclass(frozen=True)
class MetricSpec:
    """A metric compared between controllers (``name`` carries the unit)."""

    name: str
    label: str
    higher_is_better: bool = False


COMPARED_METRICS = (
    MetricSpec("mean_rise_time_s", "rise time [s]"),
    MetricSpec("mean_settling_time_s", "settling time [s]"),
    MetricSpec("max_overshoot_pct", "overshoot [%]"),
    MetricSpec("mean_steady_state_error_mmhg", "steady-state error [mmHg]"),
    MetricSpec("iae_mmhg_s", "IAE [mmHg s]"),
    MetricSpec("post_disturbance_iae_mmhg_s", "IAE after first disturbance [mmHg s]"),
    MetricSpec("time_in_band_fraction", "time in target band [-]", higher_is_better=True),
    MetricSpec("time_below_hypotension_s", "time < 65 mmHg [s]"),
    MetricSpec("oscillation_crossings", "reference crossings [-]"),
    MetricSpec("total_drug_ml", "total drug [ml]"),
    MetricSpec("infusion_variability_ml_per_h", "infusion variability [ml/h]"),
)


@dataclass(frozen=True)
class CohortSpec:
    """What a cohort study runs: ``n_patients`` x ``scenarios`` x ``controllers``.

    ``scenarios`` are shipped scenario names or YAML paths; ``controllers`` control-law specs
    (lpv_controller_node.registry); ``seed`` is the cohort seed (it replaces each scenario's
    seed); ``duration_s`` optionally shortens every run [s]; ``law_params`` are merged into each
    scenario's ``controller.law_params``.
    """

    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    n_patients: int = 10
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    seed: int = 0
    duration_s: float | None = None
    law_params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_study(self.n_patients, self.seed, self.scenarios, self.controllers, self.duration_s)


def check_study(n_patients: int, seed: int, scenarios: Sequence[str], controllers: Sequence[str],
                duration_s: float | None) -> None:
    """The fields a cohort and a trial share; :class:`CohortError` naming the field."""
    if isinstance(n_patients, bool) or not isinstance(n_patients, int) or n_patients < 1:
        raise CohortError(f"patients: must be a positive integer, got {n_patients!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CohortError(f"seed: must be a non-negative integer, got {seed!r}")
    if not scenarios:
        raise CohortError("scenarios: at least one scenario is required")
    if not controllers:
        raise CohortError("controllers: at least one controller is required")
    for c in controllers:
        try:
            resolve(c)
        except ControllerConfigError as exc:
            raise CohortError(f"controllers: {exc}") from None
    if len(set(controllers)) != len(controllers):
        raise CohortError(f"controllers: duplicate entries in {list(controllers)}")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise CohortError(f"duration_s: must be a positive number, got {duration_s!r}")


def patient_scenario(scenario: Scenario | str | Path, patient_index: int, seed: int, *,
                     duration_s: float | None = None) -> Scenario:
    """The scenario for patient ``patient_index`` of the cohort drawn from ``seed``.

    All other patient settings of ``scenario`` (delay scale, T0, ...) are kept. The result is an
    ordinary :class:`Scenario`, so it runs in-process or through the ROS 2 nodes alike.
    """
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if isinstance(patient_index, bool) or not isinstance(patient_index, int) or patient_index < 0:
        raise CohortError(f"patient_index: must be a non-negative integer, got {patient_index!r}")
    data = base.model_dump()
    data["patient"] = {**data["patient"], "kind": "cohort", "cohort_index": patient_index}
    data["seed"] = seed
    if duration_s is not None:
        data["duration_s"] = duration_s
    return parse_scenario(data, source=f"{base.name}[patient {patient_index}]")


def grid_fingerprint(grid: GainGrid) -> str:
    """SHA-256 of the grid's canonical JSON (identifies the gains a run used)."""
    text = json.dumps(grid.to_dict(), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def task_hash(scenario: Scenario, controller: str, grid_sha: str | None, law_sha: str,
              estimator_sha: str) -> str:
    """What a cached run depends on: the scenario, the law and its code (``law_sha``,
    :func:`lpv_controller_node.registry.fingerprint`), the LPV's grid and, when the scenario
    schedules on it, the estimator's code (``estimator_sha``, :func:`source_fingerprint`)."""
    doc = {"schema": RECORD_SCHEMA, "scenario": scenario.model_dump(mode="json"),
           "controller": controller, "gain_grid": grid_sha if controller == "lpv" else None,
           "law_source": law_sha}
    if scenario.scheduling.source == "estimator":
        doc["estimator_source"] = estimator_sha
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


# --- one run ---------------------------------------------------------------------------------------

#: The window in which reference crossings count as a sustained oscillation [s].
TAIL_WINDOW_S = 600.0


def oscillation_crossings(t_s: np.ndarray, y: np.ndarray, r: np.ndarray, band_mmhg: float = 1.0) -> int:
    """Reference crossings of ``y - r`` with hysteresis ``band_mmhg``, after each reference change.

    A crossing counts when the error goes from above ``+band`` to below ``-band`` or back, and
    only after the first time the response reached the new reference; 0 for a monotone response,
    one per overshoot, more when the loop oscillates.
    """
    e = np.asarray(y, dtype=float) - np.asarray(r, dtype=float)
    side = np.where(e > band_mmhg, 1, np.where(e < -band_mmhg, -1, 0))
    segment = np.zeros(e.size, dtype=np.int64)
    segment[np.flatnonzero(np.diff(r) != 0) + 1] = 1
    segment = np.cumsum(segment)  # the reference segment of each sample
    outside = np.flatnonzero(side)  # samples outside the band: a crossing is a change of side
    s, g = side[outside], segment[outside]  # between consecutive ones of the same segment
    return int(np.count_nonzero((s[1:] != s[:-1]) & (g[1:] == g[:-1])))


def _max_abs_rate(x: np.ndarray, t: np.ndarray) -> float:
    return float(np.max(np.abs(np.diff(x) / np.diff(t)))) if x.size > 1 else 0.0


def run_values(series: Mapping[str, np.ndarray], scenario: Scenario) -> dict[str, float]:
    """Flat scalar metrics (on the true MAP, ``MAP_b + x + d_o``) and exposure values of one run."""
    t, y, r = series["t_s"], np.asarray(series["map_true_mmhg"], float), series["reference_mmhg"]
    h = scenario.control_period_s
    m = compute_metrics(t, y, r, series["infusion_ml_per_h"], list(series["mode"]), period_s=h,
                        target_band_mmhg=scenario.target_band_mmhg,
                        hypotension_threshold_mmhg=scenario.hypotension_threshold_mmhg,
                        max_rate_ml_per_h=scenario.controller.limits.max_rate_ml_per_h)
    out: dict[str, float] = {f.name: float(getattr(m, f.name)) for f in fields(m)
                             if f.name != "steps"}  # the scalar fields (NaN: not reached)
    if scenario.disturbances:
        after = t >= min(d.start_s for d in scenario.disturbances)
        window = RunningMetrics(h)  # the IAE from the first disturbance on
        window.add_many(t[after], y[after], np.asarray(r)[after],
                        np.asarray(series["infusion_ml_per_h"])[after])
        out["post_disturbance_iae_mmhg_s"] = window.snapshot().iae_mmhg_s
    else:
        out["post_disturbance_iae_mmhg_s"] = math.nan
    out["oscillation_crossings"] = float(oscillation_crossings(t, y, r))
    # sustained oscillation: the crossings in the run's last TAIL_WINDOW_S
    tail = t >= t[-1] - TAIL_WINDOW_S if t.size else np.zeros(0, bool)
    out["tail_oscillation_crossings"] = float(oscillation_crossings(t[tail], y[tail], r[tail]))
    out["steps_settled_fraction"] = (float(np.mean([math.isfinite(s.settling_time_s) for s in m.steps]))
                                     if m.steps else math.nan)
    K, T, tau = series["K_mmhg_h_per_ml"], series["T_s"], series["tau_s"]
    out.update(
        K_min_mmhg_h_per_ml=float(np.min(K)), K_max_mmhg_h_per_ml=float(np.max(K)),
        T_min_s=float(np.min(T)), T_max_s=float(np.max(T)),
        tau_min_s=float(np.min(tau)), tau_max_s=float(np.max(tau)),
        max_abs_dK_dt_mmhg_h_per_ml_per_s=_max_abs_rate(K, t),
        max_abs_dT_dt_s_per_s=_max_abs_rate(T, t),
        max_abs_dtau_dt_s_per_s=_max_abs_rate(tau, t),
        scheduling_clamped_samples=float(np.sum(series["scheduling_clamped"])),
    )
    out.update(harm_values(series, scenario))  # the rare-event quantities (scenarios.studies.rare_events)
    out["scheduled_on_estimator"] = float(scenario.scheduling.source == "estimator")
    if scenario.scheduling.source == "estimator":  # the estimates' accuracy, prefixed est_
        out.update({f"est_{k}": float(v) if isinstance(v, int | float) else math.nan
                    for k, v in estimation_metrics(dict(series)).to_dict().items()})
        if scenario.patient.delay_scale_changes:  # the delay estimate around the first jump
            jump = delay_jump_metrics(t, tau, series["tau_est_s"],
                                      scenario.patient.delay_scale_changes[0].t_s)
            out.update({f"jump_{k}": float(v) for k, v in asdict(jump).items()})
    return out


def series_of(records: Sequence[Any]) -> dict[str, np.ndarray]:
    """Column arrays of a list of :class:`~scenarios.engine.closed_loop.StepRecord`."""
    cols = ("t_s", "map_true_mmhg", "map_mmhg", "reference_mmhg", "infusion_ml_per_h",
            "output_disturbance_mmhg", "K_mmhg_h_per_ml", "T_s", "tau_s", "scheduling_clamped",
            "delivered_ml_per_h", "K_est_mmhg_h_per_ml", "T_est_s", "tau_est_s",
            "K_sd_mmhg_h_per_ml", "T_sd_s", "tau_sd_s")
    out = {c: np.asarray([getattr(rec, c) for rec in records], dtype=float) for c in cols}
    out["mode"] = np.asarray([rec.mode for rec in records], dtype=object)
    return out


def run_task(scenario: Scenario, controller: str, grid: GainGrid | None, thash: str) -> dict[str, Any]:
    """Run one (patient scenario, controller) and return its record (executed on a Dask worker)."""
    t0 = time.perf_counter()
    spec = scenario.patient
    record: dict[str, Any] = {
        "schema": RECORD_SCHEMA, "task_hash": thash, "scenario": scenario.name,
        "controller": slug(controller), "controller_spec": controller,
        "patient": spec.cohort_index, "seed": scenario.seed,
        "coefficients": asdict(patient_coefficients(scenario)),
    }
    try:
        result = simulate(scenario, controller, gain_grid=grid if controller == "lpv" else None)
        record["complete"] = bool(result.complete and len(result.records) == scenario.n_steps)
        record["error"] = "" if record["complete"] else (result.reason or "incomplete")
        values = run_values(series_of(result.records), scenario) if result.records else {}
    except (ValueError, ArithmeticError, ControlLawError) as exc:  # recorded, not fatal
        record.update(complete=False, error=f"{type(exc).__name__}: {exc}")
        values = {}
    record["values"] = jsonable(values)  # NaN (not reached) as null
    record["elapsed_s"] = time.perf_counter() - t0
    return record


# --- files -----------------------------------------------------------------------------------------

def task_path(out_dir: Path, scenario_name: str, controller: str, patient: int) -> Path:
    return out_dir / "runs" / scenario_name / slug(controller) / f"p{patient:06d}.json"


def write_json_atomic(path: Path, doc: Any) -> None:
    """Write ``doc`` as JSON through a temporary file and an atomic rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def load_record(path: Path, expected_hash: str | None = None) -> dict[str, Any] | None:
    """The record at ``path``, or None if missing, unreadable or for a different task."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("schema") != RECORD_SCHEMA:
        return None
    if expected_hash is not None and doc.get("task_hash") != expected_hash:
        return None
    return doc


# --- the study -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CohortTask:
    scenario: Scenario
    controller: str
    patient: int
    task_hash: str
    path: Path


@dataclass(frozen=True)
class CohortRun:
    """Outcome of :func:`run_cohort` (times are wall-clock seconds)."""

    out_dir: Path
    n_tasks: int
    n_executed: int
    n_skipped: int
    n_failed: int
    missing: tuple[str, ...]
    errors: tuple[str, ...]
    compute_time_s: float
    wall_time_s: float
    table: pd.DataFrame | None
    envelopes: Mapping[str, DesignEnvelope]

    @property
    def complete(self) -> bool:
        return not self.missing


def load_scenarios(names: Sequence[str]) -> list[Scenario]:
    """Load the scenarios of a study; their names must be distinct (they name result folders)."""
    bases = [load_scenario(n) for n in names]
    seen: dict[str, str] = {}
    for n, b in zip(names, bases, strict=True):
        if b.name in seen:
            raise CohortError(f"scenarios: {n!r} and {seen[b.name]!r} have the same name {b.name!r}")
        seen[b.name] = n
    return bases


def plan_tasks(spec: CohortSpec, out_dir: Path, grids: Mapping[str, GainGrid | None]) -> list[CohortTask]:
    """All tasks of ``spec`` in a fixed order (scenario, patient, controller)."""
    tasks = []
    shas = {k: grid_fingerprint(g) if g is not None else None for k, g in grids.items()}
    params = {k: dict(v) for k, v in spec.law_params.items()}
    law_shas = {c: fingerprint(c) for c in spec.controllers}  # read once per plan, not per task
    estimator_sha = source_fingerprint()
    for base in load_scenarios(spec.scenarios):
        base = with_law_params(base, params)
        for i in range(spec.n_patients):
            sc = patient_scenario(base, i, spec.seed, duration_s=spec.duration_s)
            for c in spec.controllers:
                thash = task_hash(sc, c, shas[base.name], law_shas[c], estimator_sha)
                tasks.append(CohortTask(sc, c, i, thash, task_path(out_dir, sc.name, c, i)))
    return tasks


def resolve_grids(spec: CohortSpec, gain_grid: GainGrid | None) -> dict[str, GainGrid | None]:
    """The gain grid of each scenario (``gain_grid`` for all, else each scenario's file)."""
    grids: dict[str, GainGrid | None] = {}
    cache: dict[Path, GainGrid] = {}
    for base in load_scenarios(spec.scenarios):
        if gain_grid is not None:
            grids[base.name] = gain_grid
            continue
        p = gain_grid_path(base)
        try:
            grids[base.name] = cache[p] if p in cache else cache.setdefault(p, load_gain_grid(p))
        except GainGridError:
            if "lpv" in spec.controllers:
                raise
            grids[base.name] = None
    return grids


@contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A client on ``scheduler``, or on a LocalCluster of ``workers`` single-thread processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CohortError(f"workers: must be a positive integer, got {workers!r}")
    # No dashboard; the scheduler's small HTTP server (health routes) takes a free port, so
    # several clusters on one machine do not compete for 8787.
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      scheduler_kwargs={"dashboard": False}) as cluster, Client(cluster) as client:
        yield client


def run_cohort(spec: CohortSpec, out_dir: str | Path, *, workers: int = 1, scheduler: str | None = None,
               gain_grid: GainGrid | None = None, in_process: bool = False,
               progress: bool = True, max_tasks: int | None = None) -> CohortRun:
    """Run (or resume) a cohort study into ``out_dir`` and assemble its tables.

    Parameters
    ----------
    workers: LocalCluster size (processes, one thread each) when ``scheduler`` is None.
    scheduler: address of an existing Dask scheduler (``tcp://host:8786``).
    gain_grid: LPV gains for every scenario (default: each scenario's grid, the shipped one).
    in_process: run the tasks sequentially in this process, without Dask (debugging).
    max_tasks: execute at most this many pending tasks, then stop (a partial, resumable study).
    """
    from tqdm import tqdm

    t_wall = time.perf_counter()
    out = Path(out_dir)
    grids = resolve_grids(spec, gain_grid)
    envelopes = {k: design_envelope(g) for k, g in grids.items()}
    tasks = plan_tasks(spec, out, grids)
    pending = [t for t in tasks if load_record(t.path, t.task_hash) is None]
    n_skipped = len(tasks) - len(pending)
    if max_tasks is not None:
        pending = pending[:max_tasks]
    write_json_atomic(out / "cohort.json", {
        "kind": "map-testbed/cohort", "scenarios": list(spec.scenarios), "n_patients": spec.n_patients,
        "controllers": list(spec.controllers), "seed": spec.seed, "duration_s": spec.duration_s,
        "gain_grids": {k: grid_fingerprint(g) if g else None for k, g in grids.items()}})
    bar = tqdm(total=len(pending), desc="cohort runs", unit="run", disable=not progress,
               file=sys.stderr, smoothing=0.05)
    executed = failed = 0
    errors: list[str] = []

    def done(task: CohortTask, record: dict[str, Any]) -> None:
        nonlocal executed, failed
        write_json_atomic(task.path, record)
        executed += 1
        failed += 0 if record["complete"] else 1
        bar.update(1)

    t0 = time.perf_counter()
    try:
        if in_process or not pending:
            for task in pending:
                done(task, run_task(task.scenario, task.controller, grids[task.scenario.name],
                                    task.task_hash))
        else:
            from distributed import as_completed

            with dask_client(workers, scheduler) as client:
                t0 = time.perf_counter()  # the cluster's start-up is not compute time
                refs = {k: client.scatter(g, broadcast=True) if g is not None else None
                        for k, g in grids.items()}
                futures = {client.submit(run_task, t.scenario, t.controller, refs[t.scenario.name],
                                         t.task_hash, pure=False): t for t in pending}
                for fut in as_completed(futures):
                    task = futures[fut]
                    try:
                        done(task, fut.result())
                    except Exception as exc:  # a lost worker etc.: left for the next run
                        errors.append(f"{task.path.relative_to(out)}: {type(exc).__name__}: {exc}")
                    fut.release()
    finally:
        bar.close()
    compute_s = time.perf_counter() - t0
    missing = [str(t.path.relative_to(out)) for t in tasks if load_record(t.path, t.task_hash) is None]
    table = None
    if not missing:
        table = assemble_table(tasks, envelopes)
        write_tables(table, out)
    return CohortRun(out, len(tasks), executed, n_skipped, failed, tuple(missing), tuple(errors),
                     compute_s, time.perf_counter() - t_wall, table, envelopes)


# --- tables ----------------------------------------------------------------------------------------

def assemble_table(tasks: Sequence[CohortTask], envelopes: Mapping[str, DesignEnvelope]) -> pd.DataFrame:
    """One row per (scenario, controller, patient), sorted, from the per-task files."""
    rows = []
    for t in sorted(tasks, key=lambda t: (t.scenario.name, t.controller, t.patient)):
        rec = load_record(t.path, t.task_hash)
        if rec is None:
            raise CohortError(f"{t.path}: missing or stale result file")
        values = {k: (math.nan if v is None else float(v)) for k, v in rec["values"].items()}
        row: dict[str, Any] = {"scenario": rec["scenario"], "controller": rec["controller"],
                               "patient": int(rec["patient"]), "complete": bool(rec["complete"]),
                               "error": str(rec["error"])}
        row.update({f"coef_{k}": float(v) for k, v in rec["coefficients"].items()})
        row.update(values)
        row.update(exposure_flags(values, envelopes[t.scenario.name]))
        rows.append(row)
    df = pd.DataFrame(rows)
    return df.reset_index(drop=True)


def write_tables(df: pd.DataFrame, out_dir: Path) -> tuple[Path, Path]:
    csv_path, pq_path = out_dir / "per_patient.csv", out_dir / "per_patient.parquet"
    tmp = out_dir / ".per_patient.csv.tmp"
    df.to_csv(tmp, index=False)
    os.replace(tmp, csv_path)
    tmp = out_dir / ".per_patient.parquet.tmp"
    df.to_parquet(tmp, index=False)
    os.replace(tmp, pq_path)
    return csv_path, pq_path

