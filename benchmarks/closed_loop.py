"""Wall time of a one-hour scenario in-process (issue 2 target: < 0.5 s, > 7000x real time), and
what the scheduling estimator adds per step (issue 12 target: at most +50 %).

Usage: python benchmarks/closed_loop.py [--repeats N] [--no-estimator]

Prints the median over N repeats for the PI, the paper-structure LPV and lpv-2dof on
paper_tracking (3600 steps of 1 s), and the ratio to real time. The LPV run uses the shipped
gain grid when it exists, otherwise a test-only PI-equivalent grid (said in the output). Then,
for each law, the median time per step scheduled on the oracle and on the estimator (the two
runs alternate within each repeat, so a change of the machine's load hits both alike) and their
ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lpv_controller_node.gain_grid import DEFAULT_GAIN_GRID_PATH, GainGrid, load_gain_grid  # noqa: E402
from map_interfaces.scenario import load_scenario  # noqa: E402
from scenarios.engine.closed_loop import simulate  # noqa: E402

LAWS = ("pi", "lpv", "lpv-2dof")


def _grid() -> tuple[GainGrid, str]:
    if DEFAULT_GAIN_GRID_PATH.exists():
        return load_gain_grid(), "shipped grid"
    from tests.conftest import pi_equivalent_grid

    return pi_equivalent_grid(), "TEST-ONLY grid (no shipped grid yet)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-estimator", action="store_true",
                        help="skip the per-step cost of the scheduling estimator")
    args = parser.parse_args()
    scenario = load_scenario("paper_tracking")
    grid, grid_note = _grid()
    print(f"scenario {scenario.name}: {scenario.duration_s:.0f} s simulated, "
          f"{scenario.n_steps} steps of {scenario.control_period_s} s")
    for kind in LAWS:
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = simulate(scenario, kind, gain_grid=grid if kind == "lpv" else None)
            times.append(time.perf_counter() - t0)
            assert res.complete
        med = statistics.median(times)
        note = f" ({grid_note})" if kind == "lpv" else ""
        print(f"{kind:>8}: median {med * 1e3:7.1f} ms over {args.repeats} runs "
              f"(min {min(times) * 1e3:.1f}, max {max(times) * 1e3:.1f}); "
              f"{scenario.duration_s / med:,.0f}x real time; "
              f"{med / scenario.n_steps * 1e6:.1f} us/step{note}")
    if args.no_estimator:
        return
    from scenarios.studies.estimation import step_cost_us

    cost = step_cost_us(LAWS, args.repeats, scenario.name)
    print(f"scheduling estimator, per step (median of {args.repeats} alternating repeats):")
    for kind in LAWS:
        print(f"{kind:>8}: oracle {cost[f'{kind} oracle']:6.1f} us/step, estimator "
              f"{cost[f'{kind} estimator']:6.1f} us/step, ratio {cost[f'{kind} ratio']:.3f} "
              f"({(cost[f'{kind} ratio'] - 1) * 100:+.0f} %)")


if __name__ == "__main__":
    main()
