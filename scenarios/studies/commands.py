"""The studies' commands: ``cohort``, ``reproduce``, ``faults``, ``synthesis-report``,
``estimation`` (plugin of ``map-testbed``: ``add_subcommands(subparsers)``).

``cohort``: N Table-I patients x scenarios x controllers on Dask (LocalCluster or ``--scheduler``),
resumable, writing per-patient tables (CSV, Parquet), distribution plots and a summary (MD, JSON).
``reproduce``: regenerate ``docs/reproduction.md`` and its figures (``scenarios.studies.reproduction``).
``estimation``: regenerate ``docs/estimation.md`` (``scenarios.studies.estimation``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from lpv_controller_node.gain_grid import load_gain_grid
from lpv_controller_node.registry import available, canonical
from scenarios.engine.law_options import add_law_arguments, law_params
from scenarios.studies.cohort import DEFAULT_CONTROLLERS, DEFAULT_SCENARIOS, CohortSpec, run_cohort


def _int_at_least(minimum: int, what: str) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``, with a message naming the value."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be a {what} integer, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "positive")
_non_negative_int = _int_at_least(0, "non-negative")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def split_list(values: list[str] | None) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]`` (repeated options and comma lists both work)."""
    return [v.strip() for item in values or [] for v in item.split(",") if v.strip()]


def cmd_cohort(args: argparse.Namespace) -> int:
    from scenarios.studies.cohort_summary import write_summary

    controllers = tuple(canonical(c) for c in split_list([args.controllers]))
    spec = CohortSpec(scenarios=tuple(split_list(args.scenario) or DEFAULT_SCENARIOS),
                      n_patients=args.patients, controllers=controllers,
                      seed=args.seed, duration_s=args.duration_s,
                      law_params=law_params(args, controllers))
    grid = load_gain_grid(args.gain_grid) if args.gain_grid else None
    run = run_cohort(spec, args.out, workers=args.workers, scheduler=args.scheduler, gain_grid=grid,
                     in_process=args.in_process, progress=not args.quiet)
    where = "in-process" if args.in_process else (args.scheduler or f"LocalCluster({args.workers})")
    rate = run.n_executed / len(spec.scenarios) / len(spec.controllers) / run.compute_time_s \
        if run.n_executed and run.compute_time_s > 0 else 0.0
    print(f"cohort: {run.n_tasks} runs ({run.n_executed} executed, {run.n_skipped} already done, "
          f"{run.n_failed} failed) on {where}: {run.wall_time_s:.1f} s wall, "
          f"{rate:.2f} patients/s over the executed runs")
    for e in run.errors:
        print(f"  lost: {e}", file=sys.stderr)
    if run.table is None:
        print(f"cohort: incomplete, {len(run.missing)} runs missing; re-run the same command to resume",
              file=sys.stderr)
        return 1
    out = Path(args.out)
    write_summary(run.table, run.envelopes, out, settings={
        "scenarios": list(spec.scenarios), "n_patients": spec.n_patients, "seed": spec.seed,
        "controllers": list(spec.controllers), "duration_s": spec.duration_s,
        "gain_grid": args.gain_grid or "scenario default (shipped grid)"})
    for name in ("per_patient.csv", "per_patient.parquet", "cohort_summary.md", "cohort_summary.json"):
        print(out / name)
    return 0


def cmd_trial(args: argparse.Namespace) -> int:
    from scenarios.studies.trial import TrialSpec, run_trial

    controllers = tuple(canonical(c) for c in split_list([args.controllers]))
    spec = TrialSpec(n_patients=args.patients, scenarios=tuple(split_list(args.scenario)
                                                               or DEFAULT_SCENARIOS),
                     controllers=controllers, seed=args.seed, duration_s=args.duration_s,
                     scheduling=args.scheduling, law_params=law_params(args, controllers),
                     series_patients=tuple(int(p) for p in split_list([args.series_patients])),
                     engine=args.engine)
    grid = load_gain_grid(args.gain_grid) if args.gain_grid else None
    run = run_trial(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                    chunk_size=args.chunk_size, gain_grid=grid, in_process=args.in_process,
                    progress=not args.quiet)
    where = "in-process" if args.in_process else (args.scheduler or f"LocalCluster({args.workers})")
    rate = run.patient_steps / run.compute_time_s if run.compute_time_s > 0 else 0.0
    print(f"trial: {run.n_chunks} chunks ({run.n_executed} executed, {run.n_skipped} already "
          f"done) on {where}, {spec.engine} engine: {run.wall_time_s:.1f} s wall, "
          f"{run.patient_steps:,} patient-steps executed ({rate / 1e6:.2f} M/s)")
    for e in run.errors:
        print(f"  lost: {e}", file=sys.stderr)
    if run.outputs is None:
        print(f"trial: incomplete, {len(run.missing)} chunks missing; re-run the same command to "
              "resume", file=sys.stderr)
        return 1
    for key in ("per_patient", "bands", "rare_events_md", "summary_md"):
        print(run.outputs.files[key])
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from scenarios.studies.reproduction import reproduce

    result = reproduce(args.out, gain_grid_path=args.gain_grid, duration_s=args.duration_s,
                       cohort_patients=args.cohort_patients, cohort_seed=args.cohort_seed,
                       cohort_dir=args.cohort_dir, workers=args.workers, progress=not args.quiet,
                       controllers=[canonical(c) for c in split_list([args.controllers])])
    held = sum(1 for c in result.claims if c.holds)
    print(f"reproduce: {held} of {len(result.claims)} claims hold -> {result.markdown_path} "
          f"({len(result.figures)} figures)")
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    from scenarios.studies.fault_table import run_fault_table

    controllers = [canonical(c) for c in split_list([args.controllers])] or None
    outcomes = run_fault_table(args.out, ros=args.ros, controllers=controllers,
                               law_params=law_params(args, controllers or []),
                               progress=lambda what: print(f"... {what}", file=sys.stderr,
                                                           flush=True))
    for o in outcomes:
        print(f"{'PASS' if o.passed else 'FAIL'}  {o.scenario:<26} {o.controller:<4} "
              f"{o.path:<10} "
              f"detect {o.time_to_detect_s:6.1f} s  fallback {o.time_to_fallback_s:6.1f} s  "
              f"MAP {o.map_true_min_mmhg:5.1f}-{o.map_true_max_mmhg:5.1f} mmHg")
    print(f"{Path(args.out) / 'fault_table.md'}")
    return 0 if all(o.passed for o in outcomes) else 1


def cmd_synthesis_report(args: argparse.Namespace) -> int:
    from scenarios.studies.synthesis_report import write_report

    path = write_report(Path(args.docs), args.gains, workers=args.workers,
                        whole_box=args.whole_box, n_patients=args.patients,
                        two_dof_cohorts=[Path(c) for c in args.two_dof_cohort],
                        two_dof_patients=args.two_dof_patients)
    print(f"wrote {path}")
    return 0


def cmd_estimation(args: argparse.Namespace) -> int:
    from scenarios.studies.estimation import EstimationStudySpec, run_study
    from scenarios.studies.estimation_report import write_report

    controllers = tuple(canonical(c) for c in split_list([args.controllers])) or \
        DEFAULT_CONTROLLERS
    seeds = tuple(int(s) for s in split_list([args.seeds]))
    spec = EstimationStudySpec(n_patients=args.patients, seeds=seeds, controllers=controllers,
                               jump_patients=args.jump_patients,
                               ablation_patients=args.ablation_patients,
                               duration_s=args.duration_s)
    command = (f"map-testbed estimation --out {args.out} --patients {args.patients} --seeds "
               f"{','.join(map(str, seeds))} --controllers {','.join(controllers)} "
               f"--jump-patients {args.jump_patients} --ablation-patients "
               f"{args.ablation_patients} --workers {args.workers}"
               + (f" --duration-s {args.duration_s:g}" if args.duration_s else ""))
    result = run_study(spec, args.cohort_dir, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.quiet, cost_repeats=args.cost_repeats)
    page = write_report(result, args.out, command)
    print(f"estimation: {sum(len(t) for t in result.cohorts.values())} cohort runs, "
          f"{', '.join(f'{k} {v:.0f} s' for k, v in result.wall_s.items())} -> {page}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from scenarios.studies.comparison import FAMILIES, ComparisonSpec, run_study
    from scenarios.studies.comparison_report import write_report

    seeds = tuple(int(s) for s in split_list([args.reporting_seeds]))
    families = FAMILIES
    if args.quick:  # two settings per family: a test of the pipeline, not a study
        families = tuple(replace(f, settings=f.settings[:2]) for f in FAMILIES
                         if f.law != "lpv-2dof")
    spec = ComparisonSpec(train_patients=args.train_patients, report_patients=args.report_patients,
                          training_seed=args.training_seed, reporting_seeds=seeds,
                          duration_s=args.duration_s, families=families)
    command = (f"map-testbed compare --out {args.out} --train-patients {args.train_patients} "
               f"--report-patients {args.report_patients} --training-seed {args.training_seed} "
               f"--reporting-seeds {','.join(map(str, seeds))}"
               + (" --quick" if args.quick else "")
               + (f" --duration-s {args.duration_s:g}" if args.duration_s else "")
               + (f" --engine {args.engine}" if args.engine != "batched" else ""))
    result = run_study(spec, args.cohort_dir, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.quiet, engine=args.engine)
    page = write_report(result, args.out, command)
    held = sum(w["holds"] for w in result.verdicts)
    print(f"compare: selected {', '.join(f'{k} {v}' for k, v in result.selected.items())}; "
          f"{held} of {len(result.verdicts)} item-5 pairings hold -> {page}")
    return 0


def _add_study_arguments(p: argparse.ArgumentParser, controllers: str, what: str, *,
                         scenario_note: str = "") -> None:
    """The options a cohort and a trial share (scenarios, patients, laws, seed, Dask, output)."""
    p.add_argument("scenario", nargs="*", metavar="SCENARIO",
                   help="scenario file or shipped name; repeat or comma-separate "
                        f"(default: {','.join(DEFAULT_SCENARIOS)}){scenario_note}")
    p.add_argument("--patients", type=_positive_int, required=True, help=f"{what} size N (>= 1)")
    p.add_argument("--controllers", default=controllers,
                   help=f"comma list of laws: {','.join(available())} or "
                        f"package.module:Class / file.py:Class (default: {controllers})")
    add_law_arguments(p)
    p.add_argument("--seed", type=_non_negative_int, default=0, help="cohort seed (default: 0)")
    p.add_argument("--out", required=True, help="output folder (resumable)")
    p.add_argument("--workers", type=_positive_int, default=2,
                   help="LocalCluster worker processes, one thread each (default: 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask scheduler instead")
    p.add_argument("--in-process", action="store_true", help="no Dask: run sequentially here")
    p.add_argument("--gain-grid", metavar="PATH", help="LPV gain grid (default: the shipped grid)")
    p.add_argument("--duration-s", type=_positive_float, help="shorten every run [s] (quick looks)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_subcommands(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``cohort`` and ``reproduce`` on the ``map-testbed`` parser."""
    p = subparsers.add_parser(
        "cohort", help="run a seeded virtual cohort (LPV vs PI) on Dask, one task per run "
                       "(per-run engine; `trial` is the batched path)",
        description="Draw N patients from Table I (patient i = cohort_index i of the cohort drawn "
                    "from --seed), run every SCENARIO with every controller in parallel on Dask, and "
                    "write DIR/per_patient.{csv,parquet}, DIR/cohort_*.png, DIR/cohort_summary.{md,json}. "
                    "Re-running the same command resumes: finished runs (DIR/runs/...) are skipped.")
    _add_study_arguments(p, ",".join(DEFAULT_CONTROLLERS), "cohort")
    p.set_defaults(func=cmd_cohort)

    t = subparsers.add_parser(
        "trial", help="an in-silico trial on the batched engine: thousands of patients, rare-event "
                      "bounds, percentile bands (Dask, resumable)",
        description="Run patients 0..N-1 of the Table-I cohort drawn from --seed through every "
                    "SCENARIO with every law, a chunk of patients per Dask task, on the batched "
                    "engine (a law without a batched step runs per patient, said once). Write "
                    "DIR/per_patient.parquet, DIR/bands.parquet and DIR/bands_<scenario>.png "
                    "(5/25/50/75/95 %% of MAP and infusion per step), DIR/rare_events.{csv,md} "
                    "(exact 95 %% upper bounds), DIR/trial_summary.{md,json}, and the full series "
                    "of --series-patients. Re-running the same command resumes (finished chunks "
                    "are skipped). `cohort` is the per-run path with per-run files; docs/trial.md.")
    _add_study_arguments(t, "lpv,pi,manual,smith-pi,lpv-2dof", "trial",
                         scenario_note="; fault scenarios are refused")
    t.add_argument("--scheduling", choices=("oracle", "estimator"),
                   help="schedule every law on the oracle or on the scheduling estimator "
                        "(default: each scenario's scheduling.source)")
    t.add_argument("--chunk-size", type=_positive_int, default=100,
                   help="patients per task (results do not depend on it; default: 100)")
    t.add_argument("--series-patients", default="0",
                   help="comma list of patients whose full series are written (default: 0)")
    t.add_argument("--engine", choices=("batched", "per-run"), default="batched",
                   help="batched (default) or per-run (every run on the reference engine)")
    t.set_defaults(func=cmd_trial)

    p = subparsers.add_parser(
        "reproduce", help="regenerate docs/reproduction.md and its figures",
        description="Run the paper's three scenarios (LPV vs PI), evaluate the paper's claims from "
                    "the measured numbers, compare the gain grid with Table II, add a cohort study, "
                    "and write OUT/reproduction.md and OUT/figures/{reproduction,cohort}_*.png.")
    p.add_argument("--out", default="docs", help="output folder (default: docs)")
    p.add_argument("--gain-grid", metavar="PATH", help="LPV gain grid (default: the shipped grid)")
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS),
                   help="comma list of laws; lpv and pi are the paper's comparison, the others "
                        f"further columns (default: {','.join(DEFAULT_CONTROLLERS)})")
    p.add_argument("--cohort-patients", type=_non_negative_int, default=50,
                   help="cohort size for the distributions section, 0 to skip (default: 50)")
    p.add_argument("--cohort-seed", type=_non_negative_int, default=0, help="cohort seed (default: 0)")
    p.add_argument("--cohort-dir", default="results/reproduction_cohort",
                   help="where the cohort's per-run files are kept (resumable; default: %(default)s)")
    p.add_argument("--workers", type=_positive_int, default=2, help="Dask workers (default: 2)")
    p.add_argument("--duration-s", type=_positive_float, help="shorten every run [s] (tests only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)

    p = subparsers.add_parser("faults", help="run every fault scenario and write the fault table",
                       description="Run scenarios/faults/*.yaml with each of their controllers "
                                   "(in-process; process-level faults across three ROS 2 "
                                   "processes), judge each against its expect block, and write "
                                   "OUT/fault_table.md and OUT/fault_table.json.")
    p.add_argument("--out", default="fault_results", help="output folder (default: fault_results)")
    p.add_argument("--ros", action="store_true",
                   help="run every fault scenario across three ROS 2 processes (process-level "
                        "faults always run that way)")
    p.add_argument("--controllers", default="",
                   help="comma list of control laws to run instead of each scenario's own")
    add_law_arguments(p)
    p.set_defaults(func=cmd_faults)

    r = subparsers.add_parser("synthesis-report", help="regenerate docs/synthesis.md and figures",
                              description="Write DOCS/synthesis.md and its figures from the gain-grid "
                                          "files' recorded results, a closed-loop comparison and the "
                                          "cohort's parameter rates against the design bounds.")
    r.add_argument("--docs", default="docs", help="docs directory")
    r.add_argument("--gains", default=None, help="gain grid to report (default: shipped)")
    r.add_argument("--workers", type=int, default=None)
    r.add_argument("--whole-box", default="lpv_controller_node/data/whole_box_gain_grid.json",
                   help="whole-box (polytopic) grid reported next to the default grid")
    r.add_argument("--patients", type=int, default=50, help="cohort size of the rate table")
    r.add_argument("--two-dof-cohort", action="append", default=[], metavar="DIR",
                   help="a `map-testbed cohort` folder with lpv-2dof, pi (and lpv) runs: its "
                        "bounds check and issue-10 criteria are reported (repeatable)")
    r.add_argument("--two-dof-patients", type=int, default=6,
                   help="patients of the lpv-2dof certificate-coverage sample (simulated now)")
    r.set_defaults(func=cmd_synthesis_report)

    e = subparsers.add_parser(
        "estimation", help="regenerate docs/estimation.md: the scheduling estimator's accuracy "
                           "and closed-loop cost",
        description="For each seed, run the paper's three scenarios with every controller "
                    "scheduled on the oracle and on the estimator over a seeded cohort (Dask, "
                    "resumable), a delay-jump cohort and a law-agnostic ablation on the tuning "
                    "seed 3000; write OUT/estimation.md and OUT/figures/estimation_*.png.")
    e.add_argument("--out", default="docs", help="output folder (default: docs)")
    e.add_argument("--patients", type=_positive_int, default=200, help="cohort size (default: 200)")
    e.add_argument("--seeds", default="3001,3002",
                   help="comma list of cohort seeds (default: 3001,3002, never tuned on)")
    e.add_argument("--controllers", default="",
                   help=f"comma list of laws (default: {','.join(DEFAULT_CONTROLLERS)})")
    e.add_argument("--jump-patients", type=_non_negative_int, default=30,
                   help="patients of the delay-jump cohort, 0 to skip (default: 30)")
    e.add_argument("--ablation-patients", type=_non_negative_int, default=30,
                   help="patients of the law-agnostic ablation on seed 3000, 0 to skip "
                        "(default: 30)")
    e.add_argument("--cohort-dir", default="results/estimation_cohort",
                   help="where the per-run files are kept (resumable; default: %(default)s)")
    e.add_argument("--workers", type=_positive_int, default=2, help="Dask workers (default: 2)")
    e.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask scheduler instead")
    e.add_argument("--cost-repeats", type=_non_negative_int, default=5,
                   help="repeats of the per-step cost measurement, 0 to skip (default: 5)")
    e.add_argument("--duration-s", type=_positive_float, help="shorten every run [s] (tests only)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_estimation)
    c = subparsers.add_parser(
        "compare", help="regenerate docs/comparison.md: every law family along its tuning knob, "
                        "at equal robustness",
        description="Sweep every family's knobs on the training seed, judge each setting against "
                    "the robustness requirement R, select each family's best nominal IAE under "
                    "R, report the selected laws on seeds never used for tuning (Dask, "
                    "resumable); write OUT/comparison.md and OUT/figures/comparison_fronts.png.")
    c.add_argument("--out", default="docs", help="output folder (default: docs)")
    c.add_argument("--train-patients", type=_positive_int, default=60,
                   help="training cohort size (default: 60)")
    c.add_argument("--report-patients", type=_positive_int, default=100,
                   help="cohort size per reporting seed (default: 100)")
    c.add_argument("--training-seed", type=_non_negative_int, default=5000,
                   help="the only seed tuned on (default: 5000)")
    c.add_argument("--reporting-seeds", default="5101,5102",
                   help="comma list of seeds never tuned on (default: 5101,5102)")
    c.add_argument("--cohort-dir", default="results/comparison",
                   help="where the per-run files are kept (resumable; default: %(default)s)")
    c.add_argument("--workers", type=_positive_int, default=2, help="Dask workers (default: 2)")
    c.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask scheduler instead")
    c.add_argument("--duration-s", type=_positive_float, help="shorten every run [s] (tests only)")
    c.add_argument("--engine", choices=("batched", "per-run"), default="batched",
                   help="batched (default; every metric bit-identical to the per-run engine's) "
                        "or per-run (the reference, about 60x slower)")
    c.add_argument("--quick", action="store_true",
                   help="two settings per family and no 2x lpv-2dof synthesis (tests only)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_compare)
