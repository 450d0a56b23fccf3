"""Cohort throughput: patients per second for 1 and 2 Dask workers (LocalCluster, processes).

    python benchmarks/cohort.py --patients 20 --workers 1,2 [--gain-grid PATH] [--duration-s S]

A "patient" is every scenario (default: the three paper scenarios) with every controller (default
LPV, PI and the Smith-predictor PI; ``--controllers`` to choose), scheduled on the oracle or, with
``--scheduling estimator``, on the scheduling estimator.
Each measurement runs into a fresh temporary folder (no resumed tasks). ``compute`` excludes the
cluster start-up, ``wall`` includes it. Without ``--gain-grid`` the shipped grid is used; if it
does not exist yet, ``--test-grid`` uses the tests' PI-equivalent grid (say so when quoting).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from lpv_controller_node.gain_grid import GainGrid, load_gain_grid
from map_interfaces.scenario import load_scenario
from scenarios.studies.cohort import DEFAULT_SCENARIOS, CohortSpec, run_cohort
from scenarios.studies.estimation import ESTIMATOR_SUFFIX, variant


def _test_grid() -> GainGrid:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import pi_equivalent_grid  # type: ignore[import-not-found]

    grid: GainGrid = pi_equivalent_grid()
    return grid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patients", type=int, default=20)
    parser.add_argument("--workers", default="1,2", help="comma list of worker counts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration-s", type=float, default=None)
    parser.add_argument("--gain-grid", help="gain-grid file (default: the shipped grid)")
    parser.add_argument("--test-grid", action="store_true", help="use the tests' PI-equivalent grid")
    parser.add_argument("--controllers", default="lpv,pi,smith-pi", help="comma list of laws")
    parser.add_argument("--scheduling", choices=("oracle", "estimator"), default="oracle",
                        help="schedule the controllers on the oracle or on the estimator")
    args = parser.parse_args(argv)
    grid = _test_grid() if args.test_grid else load_gain_grid(args.gain_grid)
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    if args.scheduling == "estimator":
        folder = Path(tempfile.mkdtemp(prefix="cohort_bench_scenarios_"))
        scenarios = tuple(variant(load_scenario(s), folder, ESTIMATOR_SUFFIX, "estimator")
                          for s in DEFAULT_SCENARIOS)
    spec = CohortSpec(scenarios=scenarios, n_patients=args.patients, seed=args.seed,
                      duration_s=args.duration_s,
                      controllers=tuple(c.strip() for c in args.controllers.split(",")))
    print(f"grid: {'tests PI-equivalent (test only)' if args.test_grid else args.gain_grid or 'shipped'}; "
          f"{args.patients} patients x {len(spec.scenarios)} scenarios x {len(spec.controllers)} "
          f"controllers, scheduled on the {args.scheduling}")
    for workers in (int(w) for w in args.workers.split(",")):
        with tempfile.TemporaryDirectory(prefix="cohort_bench_") as tmp:
            run = run_cohort(spec, tmp, workers=workers, gain_grid=grid, progress=False)
        if not run.complete:
            print(f"workers={workers}: incomplete ({len(run.missing)} missing)")
            return 1
        print(f"workers={workers}: {args.patients / run.compute_time_s:.2f} patients/s "
              f"(compute {run.compute_time_s:.1f} s, wall incl. cluster start {run.wall_time_s:.1f} s, "
              f"{run.n_executed / run.compute_time_s:.1f} runs/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
