"""Cost of the run metrics: the whole run (``compute_metrics``, once per result folder and per
cohort run) and row by row (the live view's :class:`RunningMetrics`).

    python benchmarks/metrics.py [--scenario paper_disturbance_noise] [--repeat 200]

Prints the median over ``--repeat`` of: ``compute_metrics`` on the hour's rows [us per run];
``add`` plus ``snapshot`` after every row, as ``map-testbed foxglove`` rebuilds the metrics
channel [us per row]; ``add`` every row and ``snapshot`` every 10th, as the live view adds every
step and shows a few per second [us per row].
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.metrics import compute_metrics
from scenarios.engine.running_metrics import RunningMetrics


def _median_s(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper_disturbance_noise")
    parser.add_argument("--controller", default="pi")
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    records = simulate(scenario, args.controller).records
    col = {k: np.array([getattr(r, k) for r in records]) for k in
           ("t_s", "map_true_mmhg", "reference_mmhg", "infusion_ml_per_h")}
    mode = [r.mode for r in records]
    h = scenario.control_period_s

    def whole_run() -> object:
        return compute_metrics(col["t_s"], col["map_true_mmhg"], col["reference_mmhg"],
                               col["infusion_ml_per_h"], mode, period_s=h)

    def every_row(every: int) -> Callable[[], object]:
        def run() -> object:
            running = RunningMetrics(h)
            for i, rec in enumerate(records):
                running.add(rec)
                if i % every == 0:
                    running.snapshot()
            return running.snapshot()
        return run

    n = len(records)
    rows_repeat = max(args.repeat // 20, 3)
    print(f"{args.scenario} / {args.controller}: {n} rows")
    print(f"compute_metrics: {_median_s(whole_run, args.repeat) * 1e6:.0f} us per run")
    print(f"add + snapshot every row: {_median_s(every_row(1), rows_repeat) / n * 1e6:.1f} us per row")
    print(f"add, snapshot every 10th row: "
          f"{_median_s(every_row(10), rows_repeat) / n * 1e6:.1f} us per row")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
