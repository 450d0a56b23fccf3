"""The in-silico trial (issue 22): equal to the per-run engine, independent of the chunking,
resumable, per-patient fallback for laws without a batched step, rare events, the Python API."""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binom

from map_interfaces.errors import CohortError
from scenarios.api import simulate, trial
from scenarios.studies.rare_events import clopper_pearson_upper, rare_event_table
from scenarios.studies.trial import TRIAL_CONTROLLERS, TrialRun, TrialSpec, run_trial

pytestmark = pytest.mark.xdist_group("batch_kernels")  # compiled once (test_equivalence)

ROOT = Path(__file__).resolve().parents[3]
SHORT = 300.0
MINIMAL_BATCHED = f"{ROOT / 'examples' / 'batched_law.py'}:BatchedMinimalPI"


def _run(spec: TrialSpec, out: Path, **kwargs: object) -> TrialRun:
    """A trial in this process, no figures (the CLI test draws them)."""
    return run_trial(spec, out, **{"in_process": True, "progress": False, "figures": False,
                                   **kwargs})  # type: ignore[arg-type]


def _max_relative_difference(a: pd.DataFrame, b: pd.DataFrame) -> dict[str, float]:
    """Per numeric column, the largest |a - b| / max(|a|, |b|) (NaN equal to NaN)."""
    out = {}
    for c in a.columns:
        if not pd.api.types.is_numeric_dtype(a[c]) or pd.api.types.is_bool_dtype(a[c]):
            assert a[c].tolist() == b[c].tolist(), c
            continue
        x, y = a[c].to_numpy(dtype=float), b[c].to_numpy(dtype=float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), c
        ok = ~np.isnan(x)
        scale = np.maximum(np.abs(x[ok]), np.abs(y[ok]))
        diff = np.abs(x[ok] - y[ok])
        out[c] = float(np.max(np.where(scale > 0, diff / np.where(scale > 0, scale, 1), diff),
                              initial=0.0))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("source", ["oracle", "estimator"])
def test_trial_metrics_equal_the_per_run_engine(tmp_path: Path, source: str) -> None:
    """Every per-patient metric of every built-in law, 3 scenarios, to 1e-9 relative."""
    spec = dict(n_patients=2, duration_s=240.0, scheduling=source, series_patients=(1,))
    batched = _run(TrialSpec(**spec), tmp_path / "b")
    per_run = _run(TrialSpec(**spec, engine="per-run"), tmp_path / "r")
    a, b = batched.outputs.per_patient, per_run.outputs.per_patient
    assert len(a) == 2 * 3 * len(TRIAL_CONTROLLERS) and a["complete"].all()
    worst = _max_relative_difference(a, b)
    assert {"iae_mmhg_s", "time_below_hypotension_s", "fallback_samples"} <= set(worst)
    assert max(worst.values()) <= 1e-9, worst
    pd.testing.assert_frame_equal(batched.outputs.bands, per_run.outputs.bands)
    series = "series/paper_disturbance_noise/smith-pi/p000001.parquet"
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "b" / series),
                                  pd.read_parquet(tmp_path / "r" / series))


@pytest.mark.slow  # the batched kernels compile
def test_results_do_not_depend_on_the_chunk_size_and_resume(tmp_path: Path) -> None:
    spec = TrialSpec(n_patients=5, duration_s=SHORT, controllers=("pi", "lpv-2dof"),
                     scenarios=("paper_disturbance_noise",), series_patients=(1, 4))
    whole = _run(spec, tmp_path / "whole", chunk_size=5)
    part = _run(spec, tmp_path / "part", chunk_size=2, max_chunks=2)
    assert (part.n_executed, part.outputs) == (2, None) and part.missing == ("c000004-000005",)
    rest = _run(spec, tmp_path / "part", chunk_size=2)
    assert (rest.n_executed, rest.n_skipped) == (1, 2)
    for name in ("per_patient", "bands", "rare_events"):
        pd.testing.assert_frame_equal(getattr(whole.outputs, name), getattr(rest.outputs, name))
    again = _run(spec, tmp_path / "part", chunk_size=2)
    assert again.n_executed == 0
    (tmp_path / "part" / "chunks" / "c000002-000004" / "done.json").unlink()  # killed mid-write
    assert _run(spec, tmp_path / "part", chunk_size=2).n_executed == 1
    longer = TrialSpec(**{**spec.__dict__, "duration_s": SHORT + 60.0})
    assert _run(longer, tmp_path / "part", chunk_size=2).n_executed == 3  # a changed setting


@pytest.mark.slow
def test_two_dask_workers_equal_one_worker_with_another_chunk_size(tmp_path: Path) -> None:
    spec = TrialSpec(n_patients=7, duration_s=SHORT, controllers=("lpv", "smith-pi"),
                     series_patients=(5,), scheduling="estimator")
    one = run_trial(spec, tmp_path / "w1", workers=1, chunk_size=7, progress=False, figures=False)
    two = run_trial(spec, tmp_path / "w2", workers=2, chunk_size=2, progress=False, figures=False)
    assert one.complete and two.complete and two.n_chunks == 4
    for name in ("per_patient", "bands", "rare_events"):
        pd.testing.assert_frame_equal(getattr(one.outputs, name), getattr(two.outputs, name))


@pytest.mark.slow
def test_an_external_dask_scheduler_and_workers(tmp_path: Path) -> None:
    """`--scheduler ADDRESS` with a `dask scheduler` and `dask worker` started on their own."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        time.sleep(3.0)
        procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--nworkers",
                                       "2", "--no-dashboard"], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, cwd=ROOT))
        spec = TrialSpec(n_patients=5, duration_s=120.0, controllers=("pi", "lpv-2dof"),
                         scenarios=("paper_disturbance_noise",))
        external = run_trial(spec, tmp_path / "x", scheduler=address, chunk_size=2,
                             progress=False, figures=False)
        local = _run(spec, tmp_path / "l", chunk_size=5)
        assert external.complete and external.n_executed == 3
        pd.testing.assert_frame_equal(external.outputs.per_patient, local.outputs.per_patient)
        pd.testing.assert_frame_equal(external.outputs.bands, local.outputs.bands)
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.slow  # the batched kernels compile
def test_a_law_without_a_batched_step_runs_per_patient_said_once(tmp_path: Path) -> None:
    said: list[str] = []
    spec = TrialSpec(n_patients=4, duration_s=60.0, scenarios=("paper_tracking",),
                     controllers=("tests.fixtures.laws:ConstantRate", "pi"))
    run = _run(spec, tmp_path, chunk_size=2, say=said.append)
    assert run.per_patient_laws == ("tests.fixtures.laws:ConstantRate",)
    assert len([s for s in said if "no batched step" in s]) == 1
    table = run.outputs.per_patient
    constant = table[table["controller"] == "ConstantRate"]
    assert len(constant) == 4 and np.allclose(constant["total_drug_ml"], 10.0 * 60.0 / 3600.0)


@pytest.mark.slow  # the batched kernels compile
def test_a_user_law_with_a_batched_step_equals_its_per_patient_step(tmp_path: Path) -> None:
    spec = dict(n_patients=3, duration_s=SHORT, controllers=(MINIMAL_BATCHED,),
                law_params={MINIMAL_BATCHED: {"kp": 5.0}})
    batched = _run(TrialSpec(**spec), tmp_path / "b")
    per_run = _run(TrialSpec(**spec, engine="per-run"), tmp_path / "r")
    assert batched.per_patient_laws == ()
    pd.testing.assert_frame_equal(batched.outputs.per_patient, per_run.outputs.per_patient)


def test_fault_scenarios_and_bad_input_are_refused_with_the_field(tmp_path: Path) -> None:
    with pytest.raises(CohortError, match="faults"):
        run_trial(TrialSpec(n_patients=1, scenarios=("spike",)), tmp_path, in_process=True)
    for kwargs, field in (({"n_patients": 0}, "patients"), ({"n_patients": 2, "seed": -1}, "seed"),
                          ({"n_patients": 2, "engine": "fast"}, "engine"),
                          ({"n_patients": 2, "scheduling": "truth"}, "scheduling")):
        with pytest.raises(CohortError, match=field):
            TrialSpec(**kwargs)  # type: ignore[arg-type]


def test_clopper_pearson_bound_inverts_the_binomial_tail() -> None:
    for n in (10, 200, 10_000):
        assert clopper_pearson_upper(0, n) == pytest.approx(1.0 - 0.05 ** (1.0 / n), rel=1e-9)
        for k in (1, 3, n // 2):
            p = clopper_pearson_upper(k, n)
            assert binom.cdf(k, n, p) == pytest.approx(0.05, rel=1e-6)
    assert clopper_pearson_upper(0, 10_000) == pytest.approx(3.0 / 10_000, rel=0.01)
    assert clopper_pearson_upper(5, 5) == 1.0


def test_rare_event_table_counts_patients_over_each_threshold() -> None:
    df = pd.DataFrame({"scenario": "s", "controller": "pi", "complete": [True] * 4 + [False],
                       "time_below_hypotension_s": [0.0, 30.0, 61.0, 0.0, 500.0],
                       "map_max_mmhg": [90.0, 100.0, 100.5, 99.0, 120.0],
                       "time_at_max_rate_s": [0.0, 301.0, 0.0, 0.0, 0.0],
                       "fallback_samples": [0.0, 0.0, 0.0, 2.0, 9.0]})
    counts = dict(zip(*rare_event_table(df)[["event", "events"]].to_numpy().T, strict=True))
    assert counts == {"below_65": 2, "below_65_over_60s": 1, "peak_above_100": 1,
                      "saturated_over_5min": 1, "fallback": 1}
    assert rare_event_table(df)["patients"].eq(4).all()  # the incomplete run is left out


@pytest.mark.slow  # the batched kernels compile
def test_api_simulate_rows_equal_the_per_run_engine() -> None:
    batched = simulate("paper_tracking", "lpv-2dof", patients=[1, 4], duration_s=200.0)
    per_run = simulate("paper_tracking", "lpv-2dof", patients=[1, 4], duration_s=200.0,
                       engine="per-run")
    assert list(batched["patient"].unique()) == [1, 4] and len(batched) == 400
    pd.testing.assert_frame_equal(batched, per_run)


@pytest.mark.slow  # the batched kernels compile
def test_api_trial_returns_the_tables(tmp_path: Path) -> None:
    result = trial(2, scenarios=["paper_tracking"], controllers=["pi"], duration_s=120.0,
                   out=tmp_path, progress=False, series_patients=[1])
    assert set(result.metrics["patient"]) == {0, 1}
    assert set(result.rare_events["event"]) >= {"below_65", "fallback"}
    assert {"map_p5", "map_p50", "infusion_p95"} <= set(result.bands.columns)
    assert len(result.series("paper_tracking", "pi", 1)) == 120
    with pytest.raises(KeyError, match="series_patients"):
        result.series("paper_tracking", "pi", 0)


@pytest.mark.slow
def test_cli_trial_writes_tables_figures_and_summary(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "trial", "paper_tracking",
                           "--patients", "2", "--duration-s", "120", "--controllers", "pi,lpv",
                           "--out", str(tmp_path), "--in-process", "--quiet"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("per_patient.parquet", "bands.parquet", "bands_paper_tracking.png",
                 "rare_events.md", "trial_summary.md", "series/paper_tracking/lpv/p000000.parquet"):
        assert (tmp_path / name).exists(), name
    assert "patient-steps" in proc.stdout


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"<!-- api-example -->\s*```python\n(.*?)```", text, re.S)
    assert block is not None, "README: the Python example block is missing"
    code = block.group(1)
    assert len(code.strip().splitlines()) <= 5
    monkeypatch.chdir(tmp_path)
    scope: dict[str, object] = {}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102
    result = scope["result"]
    assert not math.isnan(float(result.metrics["iae_mmhg_s"].median()))  # type: ignore[attr-defined]
