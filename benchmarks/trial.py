"""The batched engine against the per-run engine on the same patients: runs/s, us per patient-step.

    python benchmarks/trial.py [--patients 200] [--per-run-patients 6] [--scheduling estimator]
                               [--controllers pi-scheduled,lpv-imc]
    python benchmarks/trial.py --check [--patients 100] [--workers 2] [--controllers ...]
    python benchmarks/trial.py --scale 10000 [--scheduling estimator] --out DIR [--workers 2]

Timing (default): in this process, one core. For each paper scenario and built-in law (or
``--controllers``) the batched loop runs ``--patients`` patients at once and the per-run engine
(:func:`scenarios.engine.closed_loop.simulate`) the first ``--per-run-patients`` of them, one
after the other (the same patients: their rows are checked equal). Printed per engine, over all
laws and per law: runs/s, the core time per patient-step (process CPU time / patients / steps,
engine only) and the ratio; then a whole trial chunk in this process (batched loop, the cohort's
per-patient metrics, band rows: what one Dask task does) in us per patient-step. ``uptime`` is
printed first: the machine is shared, and a loaded machine inflates every figure.

``--check`` (issue 22, item 2, the full sample): a trial of ``--patients`` patients x the three
paper scenarios x every built-in law (or ``--controllers``) on both engines (Dask,
``--workers``), on the oracle and on the estimator; prints the largest relative difference of
every per-patient metric between the engines and whether the bands and the sampled series are
equal; exit status 0 when every metric agrees to 1e-9 relative.

``--scale N``: ``map-testbed trial --patients N`` (3 paper scenarios x every built-in law or
``--controllers``; issue 22's target is 5 laws: ``lpv,pi,manual,smith-pi,lpv-2dof``; Dask,
``--workers``) as a subprocess under ``/usr/bin/time -v``; prints its wall time, the peak RSS
of the whole process tree (driver, scheduler, nannies, workers; sampled every 0.5 s) and the
largest single process's (``/usr/bin/time``'s "Maximum resident set size").
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: no BLAS threads spinning
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lpv_controller_node.registry import BUILTIN  # noqa: E402
from map_interfaces.scenario import load_scenario  # noqa: E402
from scenarios.engine.batch import patient_kernel as pk  # noqa: E402
from scenarios.engine.batch.loop import simulate_batch  # noqa: E402
from scenarios.engine.closed_loop import simulate  # noqa: E402
from scenarios.studies.cohort import DEFAULT_SCENARIOS, patient_scenario  # noqa: E402
from scenarios.studies.trial import (  # noqa: E402
    TrialSpec,
    plan_chunks,
    run_chunk,
    run_trial,
    trial_grids,
    trial_scenarios,
)

LAWS = tuple(BUILTIN)
SEED = 0


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime: not available"


def timing(n: int, m: int, scheduling: str, duration_s: float | None,
           laws: tuple[str, ...]) -> None:
    print(_uptime())
    cpu = {law: np.zeros(2) for law in laws}  # process CPU time [s]: batched, per-run
    for name in DEFAULT_SCENARIOS:
        base = load_scenario(name).with_overrides(scheduling={"source": scheduling},
                                                  **({"duration_s": duration_s} if duration_s
                                                     else {}))
        steps = base.n_steps
        warm = base.with_overrides(duration_s=2.0 * base.control_period_s)
        for law in laws:  # load the compiled kernels before timing
            simulate_batch(warm, pk.cohort_draws(warm, SEED, range(2)), law)
        for law in laws:
            t = time.process_time()
            batch = simulate_batch(base, pk.cohort_draws(base, SEED, range(n)), law)
            cpu[law][0] += time.process_time() - t
            t = time.process_time()
            rows = [simulate(patient_scenario(base, i, SEED), law).records for i in range(m)]
            cpu[law][1] += time.process_time() - t
            for i, records in enumerate(rows):  # the same patients, the same rows
                want = np.array([r.map_true_mmhg for r in records])
                if not np.array_equal(want, batch.column("map_true_mmhg")[i]):
                    raise SystemExit(f"{name}/{law} patient {i}: rows differ")
    runs = len(DEFAULT_SCENARIOS) * len(laws)  # run sets per engine
    batch_cpu, per_cpu = sum(cpu.values())
    b_us, p_us = batch_cpu / (runs * n * steps) * 1e6, per_cpu / (runs * m * steps) * 1e6
    print(f"scheduling on the {scheduling}; {len(DEFAULT_SCENARIOS)} scenarios x {len(laws)} laws, "
          f"{steps} steps per run; core time of the engine alone (process CPU time)")
    print(f"  batched : {n:5d} patients per run set, {runs * n / batch_cpu:8.1f} runs/s, "
          f"{b_us:7.3f} us per patient-step")
    print(f"  per-run : {m:5d} patients per run set, {runs * m / per_cpu:8.2f} runs/s, "
          f"{p_us:7.2f} us per patient-step")
    print(f"  ratio   : the batched engine is {p_us / b_us:.0f}x faster per patient-step "
          f"(rows of the {m} common patients equal)")
    for law, (cb, cp) in cpu.items():
        b_law = cb / (len(DEFAULT_SCENARIOS) * n * steps) * 1e6
        p_law = cp / (len(DEFAULT_SCENARIOS) * m * steps) * 1e6
        print(f"  {law:14s}: batched {b_law:7.3f}, per-run {p_law:7.2f} us per patient-step "
              f"({p_law / b_law:.0f}x)")
    spec = TrialSpec(n_patients=n, scheduling=scheduling, duration_s=duration_s, seed=SEED,
                     controllers=laws)
    scenarios = trial_scenarios(spec)
    grids = trial_grids(spec)
    task = plan_chunks(spec, scenarios, grids, n)[0]
    t, w = time.process_time(), time.perf_counter()
    result = run_chunk(task, grids)
    chunk_cpu, wall = time.process_time() - t, time.perf_counter() - w
    print(f"  one trial chunk ({n} patients x {len(scenarios)} scenarios x {len(laws)} laws, with "
          f"metrics and band rows): {chunk_cpu / result.patient_steps * 1e6:.3f} us core time per "
          f"patient-step, {wall:.1f} s wall")
    print(_uptime())


def _worst(a: pd.DataFrame, b: pd.DataFrame) -> tuple[dict[str, float], list[str]]:
    """Largest relative difference per numeric column; names of other columns that differ."""
    worst, other = {}, []
    for c in a.columns:
        if pd.api.types.is_numeric_dtype(a[c]) and not pd.api.types.is_bool_dtype(a[c]):
            x, y = a[c].to_numpy(dtype=float), b[c].to_numpy(dtype=float)
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                other.append(f"{c} (NaN pattern)")
                continue
            ok = ~np.isnan(x)
            scale = np.maximum(np.abs(x[ok]), np.abs(y[ok]))
            rel = np.abs(x[ok] - y[ok]) / np.where(scale > 0, scale, 1.0)
            worst[c] = float(rel.max(initial=0.0))
        elif a[c].tolist() != b[c].tolist():
            other.append(c)
    return worst, other


def check(n: int, workers: int, laws: tuple[str, ...]) -> int:
    print(_uptime())
    chunk = max(1, n // (4 * workers))  # enough tasks to keep every worker busy
    passed = True
    for source in ("oracle", "estimator"):
        spec = dict(n_patients=n, scheduling=source, series_patients=(0, n - 1), seed=SEED,
                    controllers=laws)
        with tempfile.TemporaryDirectory(prefix="trial_check_") as tmp:
            w = time.perf_counter()
            batched = run_trial(TrialSpec(**spec), Path(tmp) / "b", workers=workers,
                                chunk_size=chunk, progress=False, figures=False)
            tb = time.perf_counter() - w
            w = time.perf_counter()
            per_run = run_trial(TrialSpec(**spec, engine="per-run"), Path(tmp) / "r",
                                workers=workers, chunk_size=chunk, progress=False,
                                figures=False)
            tr = time.perf_counter() - w
            a, b = batched.outputs.per_patient, per_run.outputs.per_patient
            worst, other = _worst(a, b)
            bands = batched.outputs.bands.equals(per_run.outputs.bands)
            series = all(pd.read_parquet(p).equals(pd.read_parquet(Path(tmp) / "r" /
                                                                   p.relative_to(Path(tmp) / "b")))
                         for p in sorted((Path(tmp) / "b" / "series").rglob("*.parquet")))
        ok = bool(max(worst.values()) <= 1e-9 and not other and bands and series)
        passed &= ok
        print(f"{source}: {n} patients x {len(DEFAULT_SCENARIOS)} scenarios x {len(laws)} laws = "
              f"{len(a)} runs per engine (batched {tb:.0f} s, per-run {tr:.0f} s wall on "
              f"{workers} workers); incomplete: {int((~a['complete']).sum())}")
        nonzero = {k: v for k, v in worst.items() if v > 0}
        print(f"  {len(worst)} numeric metrics, largest relative difference "
              f"{max(worst.values()):.3g}; {len(nonzero)} metrics differ at all"
              + (f": {nonzero}" if nonzero else "") + f"; other columns differing: {other or 'none'}")
        print(f"  bands equal: {bands}; series of patients 0 and {n - 1} equal: {series}; "
              f"{'PASS' if ok else 'FAIL'}")
    print(_uptime())
    return 0 if passed else 1


def scale(n: int, scheduling: str, out: str, workers: int, laws: tuple[str, ...]) -> int:
    import psutil

    print(_uptime())
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "scenarios.cli", "trial", "--patients",
           str(n), "--scheduling", scheduling, "--out", out, "--workers", str(workers), "--quiet",
           "--controllers", ",".join(laws)]
    w = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    peak = 0
    root = psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            tree = [root, *root.children(recursive=True)]
            peak = max(peak, sum(p.memory_info().rss for p in tree if p.is_running()))
        except psutil.Error:
            pass
        time.sleep(0.5)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - w
    print(stdout.strip())
    max_rss = [line.split(":")[1].strip() for line in stderr.splitlines()
               if "Maximum resident set size" in line]
    elapsed = [line.split("):")[1].strip() for line in stderr.splitlines()
               if "Elapsed (wall clock)" in line]
    cpu = sum(float(line.split(":")[1]) for line in stderr.splitlines()
              if line.strip().startswith(("User time (seconds)", "System time (seconds)")))
    runs = len(DEFAULT_SCENARIOS) * len(laws)
    steps = n * runs * 3600
    print(f"trial of {n} patients on the {scheduling}, {workers} workers: exit {proc.returncode}, "
          f"{wall:.0f} s wall ({elapsed[0] if elapsed else '?'}), peak RSS of the process tree "
          f"{peak / 2**30:.2f} GiB, largest process {int(max_rss[0]) / 2**20 if max_rss else 0:.2f}"
          f" GiB (/usr/bin/time -v); core time {cpu:.0f} s (user + system, every process), "
          f"{cpu / steps * 1e6:.2f} us per patient-step over {steps:,} ({len(DEFAULT_SCENARIOS)} x "
          f"{len(laws)} runs of 3600 s)")
    if proc.returncode:
        print(stderr[-3000:], file=sys.stderr)
    print(_uptime())
    return proc.returncode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patients", type=int, default=None,
                        help="batched patients (timing, default 200) or the sample (check, "
                             "default 100)")
    parser.add_argument("--per-run-patients", type=int, default=6,
                        help="patients of the per-run engine (the first of the batched ones)")
    parser.add_argument("--scheduling", choices=("oracle", "estimator"), default="oracle")
    parser.add_argument("--duration-s", type=float, default=None, help="shorten every run [s]")
    parser.add_argument("--check", action="store_true",
                        help="the equivalence check on the full sample (both sources)")
    parser.add_argument("--workers", type=int, default=2, help="Dask workers (check, scale)")
    parser.add_argument("--controllers", default=",".join(LAWS),
                        help="comma-separated laws (timing, check; default every built-in law)")
    parser.add_argument("--scale", type=int, metavar="N", help="time a trial of N patients")
    parser.add_argument("--out", default="results/trial_scale", help="trial folder of --scale")
    args = parser.parse_args(argv)
    laws = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    if args.scale:
        return scale(args.scale, args.scheduling, args.out, args.workers, laws)
    if args.check:
        return check(args.patients or 100, args.workers, laws)
    n = args.patients or 200
    timing(n, min(args.per_run_patients, n), args.scheduling, args.duration_s, laws)
    return 0


if __name__ == "__main__":
    sys.exit(main())
