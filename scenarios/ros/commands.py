"""ROS 2 subcommands of ``map-testbed``: ``run``, ``foxglove``, ``topics``, ``echo``, ``demo``.

``scenarios.cli`` calls :func:`add_subcommands`; every handler returns an exit code.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from lpv_controller_node.registry import DEFAULT_CONTROLLERS, canonical, display_name, slug
from map_interfaces.scenario import load_scenario
from scenarios.engine.law_options import (
    add_law_arguments,
    add_scheduling_argument,
    law_params,
    scheduling_override,
    with_law_params,
)

DEMO_SCENARIOS = ("paper_tracking", "paper_disturbance_noise", "paper_delay_underestimate")


def _overrides(scenario_name: str, controller: str | None, args: argparse.Namespace,
               **fields: Any) -> tuple[str, dict[str, Any]]:
    """The law to run and the scenario overrides (fields, the law's parameters)."""
    scenario = load_scenario(scenario_name)
    kind = canonical(controller or scenario.controllers[0])
    with_params = with_law_params(scenario, law_params(args, [kind]))
    overrides = {k: v for k, v in fields.items() if v is not None}
    if with_params is not scenario:
        overrides["controller"] = with_params.controller.model_dump(mode="json")
    return kind, overrides


def _cmd_run(args: argparse.Namespace) -> int:
    from scenarios.ros.harness import run_scenario

    kind, overrides = _overrides(args.scenario, args.controller, args, duration_s=args.duration_s,
                                 seed=args.seed, scheduling=scheduling_override(
                                     load_scenario(args.scenario), args.scheduling))
    external = {}
    if args.external_controller:
        external = {"external_controller": args.external_controller,
                    "external_command": shlex.split(args.external_command or "")}
    live = _live_params(args)
    source = args.scheduling or load_scenario(args.scenario).scheduling.source
    print(f"map-testbed run: {args.scenario} in {4 if source == 'estimator' else 3} processes -> "
          f"{args.out}", file=sys.stderr)
    result = run_scenario(args.scenario, args.out, controller=kind,
                          scenario_overrides=overrides or None, namespace=args.namespace,
                          real_time_factor=args.real_time_factor,
                          watchdog_timeout_s=args.watchdog_timeout_s, record=not args.no_record,
                          timeout_s=args.timeout_s, node_params=live, **external)
    if result.ok:
        print(f"map-testbed run: complete in {result.wall_s:.1f} s wall (ROS domain "
              f"{result.domain_id}) -> {result.out_dir}")
        return 0
    print(f"map-testbed run: FAILED: {result.message}", file=sys.stderr)
    return result.returncode if result.returncode not in (0, None) else 1


def _live_params(args: argparse.Namespace) -> dict[str, dict[str, Any]] | None:
    """The runner's live-view parameters from ``--live*`` (checked), and where to connect."""
    if not args.live:
        return None
    from map_interfaces.errors import MapTestbedConfigError, check_number
    from map_interfaces.names import RUNNER_NODE
    from scenarios.ros.live import VIEWER_HINT
    from scenarios.ros.live_channels import LAYOUT_PATH

    check_number("--live-port", args.live_port, lo=0, hi=65535)
    check_number("--live-max-rate-hz", args.live_max_rate_hz, lo=0.0)
    if not args.live_host.strip():
        raise MapTestbedConfigError("--live-host: must be an address to bind, got ''")
    where = (f"ws://{args.live_host}:{args.live_port}" if args.live_port else
             f"ws://{args.live_host}:<port in {Path(args.out) / 'logs'}/{RUNNER_NODE}.log>")
    print(f"map-testbed run: live view (view only) at {where}; Foxglove: Open connection > "
          f"Foxglove WebSocket, layout {LAYOUT_PATH}", file=sys.stderr)
    print(f"map-testbed run: live view: {VIEWER_HINT}", file=sys.stderr)
    return {RUNNER_NODE: {"live": True, "live_host": args.live_host, "live_port": args.live_port,
                          "live_max_rate_hz": float(args.live_max_rate_hz)}}


def _cmd_foxglove(args: argparse.Namespace) -> int:
    from scenarios.ros.live_channels import LAYOUT_PATH, write_view_file

    print(write_view_file(args.run_dir, args.out))
    print(f"open it in Foxglove or Lichtblick with the layout {LAYOUT_PATH}", file=sys.stderr)
    return 0


def _cmd_topics(args: argparse.Namespace) -> int:
    from scenarios.ros.inspection import list_topics

    return list_topics(wait_s=args.wait_s, verbose=args.verbose)


def _cmd_echo(args: argparse.Namespace) -> int:
    from scenarios.ros.inspection import echo

    return echo(args.topic, once=args.once, count=args.count, timeout_s=args.timeout_s,
                type_wait_s=args.wait_s)


def _cmd_demo(args: argparse.Namespace) -> int:
    from scenarios.engine.report import write_comparison
    from scenarios.ros.harness import run_scenario

    out = Path(args.out)
    failures = 0
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    for name in DEMO_SCENARIOS:
        dirs = []
        for spec in controllers:
            kind, overrides = _overrides(name, spec, args, duration_s=args.duration_s)
            run_dir = out / name / slug(kind)
            print(f"map-testbed demo: {name} / {kind} (3 processes) ...", file=sys.stderr,
                  flush=True)
            result = run_scenario(name, run_dir, controller=kind,
                                  scenario_overrides=overrides or None, timeout_s=args.timeout_s)
            if result.returncode > 128:  # a stop signal: the demo stops with it
                print(f"map-testbed demo: {name} / {kind}: {result.message}", file=sys.stderr)
                return result.returncode
            if not result.ok:
                print(f"map-testbed demo: {name} / {kind} FAILED: {result.message}",
                      file=sys.stderr)
                failures += 1
                continue
            print(f"  done in {result.wall_s:.1f} s -> {run_dir}", file=sys.stderr)
            dirs.append(run_dir)
        if dirs:
            title = f"{name}: {' vs '.join(display_name(c) for c in controllers)} (ROS 2)"
            for p in write_comparison(dirs, out / name, title=title):
                print(p)
    return 1 if failures else 0


def add_subcommands(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "run", help="run a scenario across three ROS 2 processes (four with the estimator)",
        description="Start map_patient_node, lpv_controller_node and scenario_runner_node (and "
                    "scheduling_estimator_node when the controller is scheduled on the "
                    "estimator) as separate processes in an isolated ROS domain, run SCENARIO "
                    "in lockstep on simulated time and write DIR (manifest, CSV, metrics, plots, "
                    "summary, recording.mcap, logs/). Exits non-zero with a message if a node "
                    "dies.")
    p.add_argument("scenario", help="scenario YAML file or shipped name (e.g. paper_tracking)")
    p.add_argument("--out", required=True, help="result folder")
    p.add_argument("--controller", metavar="SPEC",
                   help="control law the controller node hosts: lpv, pi, manual, smith-pi, ... "
                        "(map-testbed controllers), package.module:Class or file.py:Class "
                        "(default: the scenario's first controller)")
    add_law_arguments(p)
    add_scheduling_argument(p)
    p.add_argument("--external-controller", metavar="NODE",
                   help="an outside controller node (the minimal contract, docs/controllers.md) "
                        "commands the pump instead of lpv_controller_node; NODE is its node name")
    p.add_argument("--external-command", metavar="CMD",
                   help="with --external-controller: the command that starts it (run in the "
                        "bed's ROS domain, stopped with the run); without: start it yourself")
    p.add_argument("--duration-s", type=float, help="override the scenario duration [s]")
    p.add_argument("--seed", type=int, help="override the scenario seed")
    p.add_argument("--namespace", default="", help="ROS namespace of the bed, e.g. /bed2")
    p.add_argument("--real-time-factor", type=float, default=0.0, metavar="X",
                   help="pace the run at X times real time (1 = hardware in the loop); "
                        "default 0 = as fast as possible")
    p.add_argument("--watchdog-timeout-s", type=float, default=10.0,
                   help="wall time a node may take to answer a step before the run fails "
                        "(default 10)")
    p.add_argument("--timeout-s", type=float, default=None, help="overall wall-time limit")
    p.add_argument("--no-record", action="store_true", help="do not write recording.mcap")
    p.add_argument("--live", action="store_true",
                   help="serve the bed live over the Foxglove WebSocket protocol (view only; "
                        "open it in Foxglove or Lichtblick, docs/ros.md#live-view)")
    p.add_argument("--live-host", default="127.0.0.1", metavar="HOST",
                   help="address the live view binds to (default 127.0.0.1, this machine only)")
    p.add_argument("--live-port", type=int, default=8765, metavar="N",
                   help="TCP port of the live view (default 8765; 0 = any free port)")
    p.add_argument("--live-max-rate-hz", type=float, default=100.0, metavar="HZ",
                   help="most steps per wall second the live view shows; the recording keeps "
                        "every step (default 100; 0 = every step)")
    p.set_defaults(func=_cmd_run)

    p = subparsers.add_parser(
        "foxglove", help="a finished run's recording plus the live view's channels, for Foxglove",
        description="Write RUN_DIR/foxglove.mcap: the run's recording.mcap (copied byte for byte) "
                    "plus the live view's derived channels rebuilt from timeseries.csv, so the "
                    "shipped layout (scenarios/ros/foxglove_layout.json) shows it as it showed "
                    "the live bed.")
    p.add_argument("run_dir", help="result folder of a ROS run (with recording.mcap)")
    p.add_argument("--out", default=None, help="output file (default RUN_DIR/foxglove.mcap)")
    p.set_defaults(func=_cmd_foxglove)

    p = subparsers.add_parser("topics", help="list the ROS 2 topics of a running bed",
                              description="List topics seen in this ROS_DOMAIN_ID (like "
                                          "'ros2 topic list -t').")
    p.add_argument("-v", "--verbose", action="store_true", help="show publishers/subscribers")
    p.add_argument("--wait-s", type=float, default=2.0, help="discovery time [s] (default 2)")
    p.set_defaults(func=_cmd_topics)

    p = subparsers.add_parser("echo", help="print a topic's messages as YAML",
                              description="Print messages of TOPIC as YAML like 'ros2 topic "
                                          "echo'; MAP (FluidPressure, Pa) is also shown in mmHg.")
    p.add_argument("topic", help="topic name, e.g. map, /bed2/map, patient/truth")
    p.add_argument("--once", action="store_true", help="print one message and exit")
    p.add_argument("--count", type=int, default=0, help="exit after N messages")
    p.add_argument("--timeout-s", type=float, default=0.0, help="give up after S seconds")
    p.add_argument("--wait-s", type=float, default=30.0,
                   help="how long to wait for a publisher of TOPIC [s] (default 30)")
    p.set_defaults(func=_cmd_echo)

    p = subparsers.add_parser("demo", help="the paper's three scenarios, each controller, over ROS 2",
                              description="Run paper_tracking, paper_disturbance_noise and "
                                          "paper_delay_underestimate with each controller, each "
                                          "in three processes, and write comparison figures.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS),
                   help=f"comma list of control laws (default: {','.join(DEFAULT_CONTROLLERS)})")
    p.add_argument("--law-params", metavar="FILE",
                   help="YAML mapping controller spec -> {parameter: value}")
    p.add_argument("--duration-s", type=float, help="shorten every scenario [s]")
    p.add_argument("--timeout-s", type=float, default=None, help="wall-time limit per run")
    p.set_defaults(func=_cmd_demo)
