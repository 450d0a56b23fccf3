"""``map-testbed``: the user command line.

Subcommands: ``simulate`` and ``report`` (in-process), plus those the other floors register:
``synthesize``, ``analyze`` (:mod:`gain_synthesis.cli`); ``run``, ``topics``, ``echo``, ``demo``
(:mod:`scenarios.ros.commands`, multi-process); ``cohort``, ``reproduce``, ``faults``,
``synthesis-report`` (:mod:`scenarios.studies.commands`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from tqdm import tqdm

from lpv_controller_node.registry import canonical
from map_interfaces.errors import MapTestbedConfigError
from map_interfaces.scenario import Scenario, load_scenario
from map_interfaces.stopping import Stopped, stop_signals_raise
from scenarios.engine.law_options import (
    add_law_arguments,
    add_scheduling_argument,
    law_params,
    scheduling_override,
    with_law_params,
)

# Modules that add subcommands through ``add_subcommands(subparsers)``.
_PLUGINS = ("gain_synthesis.cli", "scenarios.ros.commands", "scenarios.studies.commands")


def simulate_to_folder(scenario: Scenario, controller_kind: str, out_dir: Path, *,
                       show_progress: bool = True) -> int:
    """Run one scenario in-process and write its result folder; return an exit code."""
    from lpv_controller_node.step import build_controller
    from scenarios.engine.closed_loop import simulate
    from scenarios.engine.results import ResultWriter

    build_controller(scenario, controller_kind)  # a bad law or parameter: one line, no folder
    writer = ResultWriter(out_dir, scenario, controller_kind)
    bar = tqdm(total=scenario.n_steps, desc=f"{scenario.name}/{controller_kind}", unit="step",
               disable=not show_progress, file=sys.stderr, leave=False)

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    result = None
    try:
        result = simulate(scenario, controller_kind, on_record=writer.add, progress=progress)
    finally:
        bar.close()
        if result is None:
            writer.finalize(False, "crashed (exception during simulation)")
    metrics = writer.finalize(result.complete, result.reason)
    status = "complete" if result.complete else f"INCOMPLETE ({result.reason})"
    print(f"{scenario.name} / {controller_kind}: {status}, {writer.rows} steps -> {out_dir}",
          file=sys.stdout if result.complete else sys.stderr)
    if metrics is not None:
        print(f"  IAE {metrics.iae_mmhg_s:.0f} mmHg s, in band {metrics.time_in_band_fraction:.1%}, "
              f"mean settling {metrics.mean_settling_time_s:.0f} s, drug {metrics.total_drug_ml:.1f} ml")
    return 0 if result.complete else result.exit_code


def _cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    overrides = {k: v for k, v in (("duration_s", args.duration_s), ("seed", args.seed),
                                   ("scheduling", scheduling_override(scenario, args.scheduling)))
                 if v is not None}
    if overrides:
        scenario = scenario.with_overrides(**overrides)
    kind = canonical(args.controller or scenario.controllers[0])
    scenario = with_law_params(scenario, law_params(args, [kind]))
    return simulate_to_folder(scenario, kind, Path(args.out), show_progress=not args.quiet)


#: Where the laws configured by their own scenario sections take their settings.
_SECTION_SETTINGS = {"lpv": "controller.gain_grid (gain-grid file; default the shipped grid)",
                     "pi": "controller.pi (kp_ml_per_h_per_mmhg, ti_s, or the SIMC plant)",
                     "manual": "controller.manual (start_s, rate_ml_per_h)"}


def _cmd_controllers(args: argparse.Namespace) -> int:
    from lpv_controller_node.registry import available, describe

    for spec in [*available(), *args.spec]:
        info = describe(spec)
        print(f"{info.name}  [{info.origin}: {info.target}]")
        if info.summary:
            print(f"    {info.summary}")
        if spec in _SECTION_SETTINGS:
            print(f"    settings: {_SECTION_SETTINGS[spec]}")
        for name, annotation, default in ([] if spec in _SECTION_SETTINGS else info.parameters):
            print(f"    --law-param {name}=...  ({annotation or 'any'}"
                  + (f", default {default})" if default else ", required)"))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from scenarios.engine.report import write_comparison

    for d in args.run_dirs:
        if not (Path(d) / "manifest.json").exists():
            print(f"map-testbed report: {d}: not a run folder (no manifest.json)", file=sys.stderr)
            return 2
    paths = write_comparison(args.run_dirs, args.out, title=args.title)
    for p in paths:
        print(p)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="map-testbed",
        description="Closed-loop MAP control testbed: virtual patients, LPV and PI controllers, "
                    "gain synthesis, ROS 2 runs.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="run a scenario in-process and write a result folder",
                       description="Run SCENARIO in one process (no ROS) and write DIR with "
                                   "manifest.json, timeseries.csv, metrics.json, plots, summary.md.")
    p.add_argument("scenario", help="scenario YAML file, or a shipped scenario name "
                                    "(e.g. paper_tracking)")
    p.add_argument("--controller", metavar="SPEC",
                   help="control law: lpv, pi, manual, smith-pi, ... (map-testbed controllers), "
                        "package.module:Class or file.py:Class (default: the scenario's first)")
    add_law_arguments(p)
    add_scheduling_argument(p)
    p.add_argument("--out", required=True, help="result folder to write")
    p.add_argument("--duration-s", type=float, help="override the scenario duration [s]")
    p.add_argument("--seed", type=int, help="override the scenario seed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("controllers", help="list the available control laws and their parameters",
                       description="List the built-in laws and those installed packages register "
                                   "(entry-point group map_testbed.controllers), with their "
                                   "parameters; SPEC adds a package.module:Class or file.py:Class.")
    p.add_argument("spec", nargs="*", help="more laws to describe")
    p.set_defaults(func=_cmd_controllers)

    p = sub.add_parser("report", help="overlay several runs in one figure and one table",
                       description="Overlay result folders (e.g. LPV vs PI) in OUT/comparison.png "
                                   "and OUT/comparison.md.")
    p.add_argument("run_dirs", nargs="+", help="result folders written by simulate or run")
    p.add_argument("--out", default="report", help="output folder (default: report)")
    p.add_argument("--title", help="figure title")
    p.set_defaults(func=_cmd_report)


    for name in _PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.add_subcommands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with stop_signals_raise():
            code: int = args.func(args)
    except MapTestbedConfigError as exc:
        print(f"map-testbed {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Stopped as stop:
        print(f"map-testbed {args.command}: {stop.reason}", file=sys.stderr)
        return stop.exit_code
    return code


if __name__ == "__main__":
    sys.exit(main())
