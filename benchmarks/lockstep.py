"""Wall time of a one-hour scenario (1 s control period, 3600 lockstep steps): three processes
over ROS 2 / DDS versus in-process, and their ratio.

    python benchmarks/lockstep.py [--scenario paper_tracking] [--controller pi] [--repeat 1]
    python benchmarks/lockstep.py --outside      # examples/outside_controller.py commands the pump
    python benchmarks/lockstep.py --live --repeat 5   # the same, without and with the live view

The three-process figure is the runner's stepping loop (first step published to last row
written), printed separately from the total including process start-up and discovery. The
target is >= 300x real time across processes (one hour in under 12 s).

``--live``: each repeat runs the hour twice, without and with the live view (in alternating
order; ``live``, a free port, the default ``live_max_rate_hz``) while a Foxglove-protocol client
(:mod:`scenarios.ros.live_client`) is subscribed to every channel; it prints the median stepping
loop of each and their ratio (target <= 1.1: the view must not slow the lockstep by more than 10 %).
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

from lpv_controller_node.gain_grid import DEFAULT_GAIN_GRID_PATH
from map_interfaces.names import RUNNER_NODE
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.ros.harness import Harness, run_scenario

OUTSIDE = Path(__file__).resolve().parents[1] / "examples" / "outside_controller.py"
HOUR = {"duration_s": 3600.0, "control_period_s": 1.0}


def _loop_s(log_path: Path, fallback: float) -> float:
    m = re.search(r"sim in ([0-9.]+) s wall", log_path.read_text())
    return float(m.group(1)) if m else fallback


def _live_run(scenario: str, out: Path, kind: str, record: bool) -> tuple[float, int]:
    """One hour with the live view on and a client subscribed to every channel:
    (stepping loop [s], messages the client received)."""
    from scenarios.ros.live_client import LiveClient, live_url_from_log

    with Harness(scenario, out, controller=kind, plots=False, record=record,
                 scenario_overrides=HOUR,
                 node_params={RUNNER_NODE: {"live": True, "live_port": 0}}) as h:
        client = LiveClient(live_url_from_log(h.logs[RUNNER_NODE])).start()
        t0 = time.perf_counter()
        result = h.wait(600)
        client.close()
    if not result.ok:
        raise RuntimeError(f"live run FAILED: {result.message}")
    return _loop_s(result.logs[RUNNER_NODE], time.perf_counter() - t0), sum(
        len(v) for v in client.messages.values())


def compare_live(args: argparse.Namespace, kind: str, sim_s: float) -> int:
    """Median stepping loop without and with the live view, and their ratio."""
    off: list[float] = []
    on: list[float] = []
    received: list[int] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for live in (False, True) if i % 2 == 0 else (True, False):  # alternate the order
                if live:
                    loop, n = _live_run(args.scenario, Path(tmp) / f"on{i}", kind,
                                        not args.no_record)
                    on.append(loop)
                    received.append(n)
                    continue
                result = run_scenario(args.scenario, Path(tmp) / f"off{i}", controller=kind,
                                      plots=False, record=not args.no_record,
                                      scenario_overrides=HOUR, timeout_s=600)
                if not result.ok:
                    print(f"three-process run FAILED: {result.message}", file=sys.stderr)
                    return 1
                off.append(_loop_s(result.logs[RUNNER_NODE], result.wall_s))
            print(f"  repeat {i + 1}: without {off[-1]:6.2f} s, with live view {on[-1]:6.2f} s "
                  f"({n} messages to the client)", flush=True)
    m_off, m_on = statistics.median(off), statistics.median(on)
    print(f"without live view: {m_off:7.2f} s wall  ({sim_s / m_off:5.0f}x real time) stepping "
          f"loop, median of {args.repeat}")
    print(f"with live view:    {m_on:7.2f} s wall  ({sim_s / m_on:5.0f}x real time), a client "
          f"subscribed to every channel (median {statistics.median(received):.0f} messages)")
    ratio = m_on / m_off
    print(f"ratio with / without: {ratio:.3f} (target <= 1.1: {'meets' if ratio <= 1.1 else 'MISSES'})")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_tracking")
    ap.add_argument("--controller", default=None,
                    help="lpv (default when the shipped gain grid exists) or pi")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--no-record", action="store_true", help="skip the MCAP recording")
    ap.add_argument("--outside", action="store_true",
                    help="an outside controller node (examples/outside_controller.py, the "
                         "minimal contract) instead of lpv_controller_node; in-process: its law")
    ap.add_argument("--live", action="store_true",
                    help="compare the stepping loop without and with the live view (medians)")
    args = ap.parse_args(argv)
    kind = args.controller or ("lpv" if DEFAULT_GAIN_GRID_PATH.exists() else "pi")
    external: dict[str, object] = {}
    if args.outside:
        kind = str(OUTSIDE.with_name("minimal_law.py")) + ":MinimalPI"
        external = {"external_controller": "my_controller",
                    "external_command": [sys.executable, str(OUTSIDE)]}
    scenario = load_scenario(args.scenario)
    if scenario.duration_s != 3600.0 or scenario.control_period_s != 1.0:
        scenario = scenario.with_overrides(duration_s=3600.0, control_period_s=1.0)
    sim_s = scenario.duration_s
    print(f"scenario {scenario.name}, controller {kind}, {scenario.n_steps} steps of "
          f"{scenario.control_period_s:g} s ({sim_s:g} s simulated)")

    best_inproc = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = simulate(scenario, kind)
        best_inproc = min(best_inproc, time.perf_counter() - t0)
        assert res.complete
    print(f"in-process:      {best_inproc:7.2f} s wall  ({sim_s / best_inproc:7.0f}x real time)")
    if args.live:
        return compare_live(args, kind, sim_s)

    best_loop = best_total = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            out = Path(tmp) / f"run{i}"
            t0 = time.perf_counter()
            result = run_scenario(args.scenario, out, controller=kind, plots=False,
                                  record=not args.no_record,
                                  scenario_overrides={"duration_s": 3600.0,
                                                      "control_period_s": 1.0},
                                  timeout_s=600, **external)  # type: ignore[arg-type]
            total = time.perf_counter() - t0
            if not result.ok:
                print(f"three-process run FAILED: {result.message}", file=sys.stderr)
                return 1
            log = result.logs[RUNNER_NODE].read_text()
            m = re.search(r"sim in ([0-9.]+) s wall", log)
            loop = float(m.group(1)) if m else total
            best_loop, best_total = min(best_loop, loop), min(best_total, total)
    print(f"three processes: {best_loop:7.2f} s wall  ({sim_s / best_loop:7.0f}x real time) "
          f"stepping loop{'' if args.no_record else ', with MCAP recording'}")
    print(f"                 {best_total:7.2f} s wall  including start-up, discovery, plots off, "
          "shutdown")
    print(f"ratio three-process / in-process: {best_loop / best_inproc:.1f}x "
          f"(stepping loop), {best_total / best_inproc:.1f}x (total)")
    target = sim_s / 300.0
    verdict = "meets" if best_loop <= target else "MISSES"
    print(f"target >= 300x real time (<= {target:.0f} s): {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
