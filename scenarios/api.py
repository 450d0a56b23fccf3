"""map-testbed from Python (notebooks): :func:`simulate` and :func:`trial`, returning DataFrames.

Example (README, "From Python")::

    from scenarios.api import simulate, trial

    rows = simulate("paper_tracking", "lpv-2dof", patients=20)   # one row per patient and step
    result = trial(1000, controllers=["lpv-2dof", "pi"], out="results/my_trial")
    result.rare_events      # events per scenario and law, exact 95 % upper bounds
    result.metrics          # one row per scenario, law and patient
    result.bands            # 5/25/50/75/95 % of the true MAP and the infusion per time step

Both run on the batched engine (:mod:`scenarios.engine.batch`) by default and on the per-run
engine (:func:`scenarios.engine.closed_loop.simulate`, the reference) with
``engine="per-run"``; a law without a batched step runs per patient either way (with a warning).
Patients are the Table-I cohort drawn from ``seed`` (patient ``i`` is the same in every
scenario, law and engine).
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.registry import canonical
from map_interfaces.scenario import Scenario, load_scenario
from scenarios.engine.batch import patient_kernel as pk
from scenarios.engine.batch.loop import BatchUnsupported, simulate_batch
from scenarios.engine.closed_loop import StepRecord
from scenarios.engine.closed_loop import simulate as simulate_one
from scenarios.engine.law_options import scheduling_override, with_law_params
from scenarios.studies.cohort import DEFAULT_SCENARIOS, patient_scenario
from scenarios.studies.trial import (
    DEFAULT_CHUNK_SIZE,
    TRIAL_CONTROLLERS,
    TrialRun,
    TrialSpec,
    run_trial,
)
from scenarios.studies.trial_outputs import series_path

__all__ = ["TrialResult", "simulate", "trial"]


def _scenario(scenario: str | Path | Scenario, duration_s: float | None, scheduling: str | None,
              law_params: Mapping[str, Mapping[str, Any]] | None) -> Scenario:
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    changes: dict[str, Any] = {}
    if duration_s is not None:
        changes["duration_s"] = duration_s
    sched = scheduling_override(sc, scheduling)
    if sched is not None:
        changes["scheduling"] = sched
    sc = sc.with_overrides(**changes) if changes else sc
    return with_law_params(sc, {k: dict(v) for k, v in (law_params or {}).items()})


def simulate(scenario: str | Path | Scenario = "paper_tracking", controller: str = "lpv-2dof", *,
             patients: int | Iterable[int] | None = None, seed: int = 0,
             duration_s: float | None = None, scheduling: str | None = None,
             law_params: Mapping[str, Mapping[str, Any]] | None = None,
             engine: str = "batched", gain_grid: GainGrid | None = None) -> pd.DataFrame:
    """Run ``scenario`` with ``controller``; return the rows of every patient.

    Parameters
    ----------
    scenario: a shipped name, a YAML path or a :class:`~map_interfaces.scenario.Scenario`.
    controller: a law spec (``lpv``, ``lpv-2dof``, ``pi``, ``smith-pi``, ``manual``, a
        registered name, ``module:Class`` or ``file.py:Class``).
    patients: None (the scenario's own patient), ``n`` (cohort patients ``0 .. n-1``) or the
        cohort indices to run; the cohort is drawn from ``seed``.
    duration_s, scheduling ("oracle" / "estimator"), law_params: override the scenario's.
    engine: "batched" (all patients at once) or "per-run" (one :func:`closed_loop.simulate` each).

    Returns
    -------
    One row per patient and control period: ``patient`` then the columns of
    :class:`~scenarios.engine.closed_loop.StepRecord` (``timeseries.csv``).
    """
    if engine not in ("batched", "per-run"):
        raise ValueError(f"engine: 'batched' or 'per-run', got {engine!r}")
    kind = canonical(controller)
    sc = _scenario(scenario, duration_s, scheduling, law_params)
    indices: list[int] | None
    if patients is None:
        indices = None
    elif isinstance(patients, int):
        indices = list(range(patients))
    else:
        indices = [int(i) for i in patients]
    grid = gain_grid if kind == "lpv" else None
    if engine == "batched":
        draws = pk.scenario_draws([sc]) if indices is None else pk.cohort_draws(sc, seed, indices)
        try:
            batch = simulate_batch(sc, draws, kind, gain_grid=grid)
            frames = [batch.frame(j) for j in range(batch.n_patients)]
            return _with_patient(frames, indices)
        except BatchUnsupported as exc:
            warnings.warn(f"{exc}: running per patient on the per-run engine (slower)",
                          stacklevel=2)
    runs = [sc] if indices is None else [patient_scenario(sc, i, seed) for i in indices]
    frames = []
    for run in runs:
        result = simulate_one(run, kind, gain_grid=grid)
        frames.append(pd.DataFrame([r.row() for r in result.records],
                                   columns=StepRecord.columns()))
    return _with_patient(frames, indices)


def _with_patient(frames: Sequence[pd.DataFrame], indices: list[int] | None) -> pd.DataFrame:
    labels = indices if indices is not None else [0]
    parts = [f.assign(patient=i)[["patient", *StepRecord.columns()]]
             for f, i in zip(frames, labels, strict=True)]
    return pd.concat(parts, ignore_index=True)


@dataclass
class TrialResult:
    """A finished trial: its tables as DataFrames and its folder.

    ``metrics``: one row per scenario, controller and patient (the cohort's per-patient metrics,
    rare-event quantities, design-envelope flags); ``bands``: per scenario, controller and step
    the 5/25/50/75/95 % of the true MAP (``map_p*``) and the infusion (``infusion_p*``);
    ``rare_events``: per scenario, controller and event the count and its exact 95 % upper bound.
    """

    out_dir: Path
    metrics: pd.DataFrame
    bands: pd.DataFrame
    rare_events: pd.DataFrame
    run: TrialRun

    def series(self, scenario: str, controller: str, patient: int) -> pd.DataFrame:
        """The full rows of one of the trial's ``series_patients``."""
        path = series_path(self.out_dir, scenario, controller, patient)
        if not path.exists():
            raise KeyError(f"no series for {scenario}/{controller}/patient {patient}: pass it "
                           "in series_patients")
        return pd.read_parquet(path)


def trial(n_patients: int, *, scenarios: Sequence[str] = DEFAULT_SCENARIOS,
          controllers: Sequence[str] = TRIAL_CONTROLLERS, seed: int = 0,
          duration_s: float | None = None, scheduling: str | None = None,
          law_params: Mapping[str, Mapping[str, Any]] | None = None,
          series_patients: Sequence[int] = (0,), engine: str = "batched",
          out: str | Path | None = None, workers: int = 1, scheduler: str | None = None,
          chunk_size: int = DEFAULT_CHUNK_SIZE, gain_grid: GainGrid | None = None,
          progress: bool = True) -> TrialResult:
    """Run (or resume) an in-silico trial; return its tables (see :class:`TrialResult`).

    ``out`` is the trial folder (resumable: the same call again skips finished chunks; default
    a new temporary folder); ``workers`` 1 runs here without Dask, more start a local Dask
    cluster, ``scheduler`` uses an existing one. The rest as ``map-testbed trial``
    (docs/trial.md).
    """
    spec = TrialSpec(n_patients=n_patients, scenarios=tuple(scenarios),
                     controllers=tuple(canonical(c) for c in controllers), seed=seed,
                     duration_s=duration_s, scheduling=scheduling,
                     law_params={k: dict(v) for k, v in (law_params or {}).items()},
                     series_patients=tuple(series_patients), engine=engine)
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="map_trial_"))
    run = run_trial(spec, folder, workers=workers, scheduler=scheduler, chunk_size=chunk_size,
                    gain_grid=gain_grid, in_process=workers == 1 and scheduler is None,
                    progress=progress, say=lambda text: warnings.warn(text, stacklevel=3))
    if run.outputs is None:
        raise RuntimeError(f"trial incomplete ({len(run.missing)} chunks missing: "
                           f"{'; '.join(run.errors) or 'interrupted'}); call again to resume")
    o = run.outputs
    return TrialResult(folder, o.per_patient, o.bands, o.rare_events, run)
