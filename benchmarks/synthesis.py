"""Synthesis benchmark: build/compile time, re-solve time, ratio, full default synthesis time.

Run: ``python benchmarks/synthesis.py [--skip-full] [--two-dof]`` (``--two-dof``: the lpv-2dof
design's time, given separately).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from typing import Any

from gain_synthesis.config import load_config
from gain_synthesis.gridded import GriddedProblem, Variant
from gain_synthesis.problem import Theorem2Problem

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


RESOLVE_LAMBDAS = ((60.0, 0.1), (200.0, 0.0), (90.0, 0.4), (150.0, -0.2), (40.0, 0.2))


def _first_and_median_resolve(pr: Theorem2Problem[Any]) -> tuple[float, float]:
    """Wall time of the first solve (compile + solve) and the median re-solve at new lambdas."""
    t0 = time.perf_counter()
    pr.solve(113.7, 0.3)
    first = time.perf_counter() - t0
    times = []
    for lam2, lam3 in RESOLVE_LAMBDAS:
        t0 = time.perf_counter()
        pr.solve(lam2, lam3)
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times)


def bench(points: int, variant: Variant) -> None:
    cfg = load_config().with_overrides(**{"grid_points.K": points, "grid_points.T": points})
    t0 = time.perf_counter()
    pr = GriddedProblem(cfg.setup(variant))
    build = time.perf_counter() - t0
    first, med = _first_and_median_resolve(pr)
    print(f"{variant.value:9s} {points}x{points}: build {build:.2f} s, first compile+solve "
          f"{first:.2f} s, median re-solve {med:.2f} s, ratio {first / med:.1f}x "
          f"({pr.n_lmis} LMIs)")


def bench_polytopic() -> None:
    from gain_synthesis.polytopic import PolytopicProblem, theta_region

    cfg = load_config()
    setup = cfg.setup(Variant.RIGOROUS)
    t0 = time.perf_counter()
    pr = PolytopicProblem(setup, theta_region(cfg.box, setup.rate_bounds))
    build = time.perf_counter() - t0
    first, med = _first_and_median_resolve(pr)
    print(f"polytopic whole box: build {build:.2f} s, first compile+solve {first:.2f} s, median "
          f"re-solve {med:.2f} s, ratio {first / med:.1f}x ({pr.n_lmis} LMIs)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-full", action="store_true")
    ap.add_argument("--two-dof", action="store_true",
                    help="also time the lpv-2dof design (issue 10 target: < 10 min; about 4-5 min)")
    a = ap.parse_args()
    for points in (3, 5):
        for v in (Variant.PAPER, Variant.RIGOROUS):
            bench(points, v)
    bench_polytopic()
    if not a.skip_full:
        from gain_synthesis.gridded_design import run_synthesis

        t0 = time.perf_counter()
        run = run_synthesis(load_config(), show_progress=False, log=lambda *_: None)
        print(f"full default synthesis: {time.perf_counter() - t0:.1f} s ({run.status.value})")
    if a.two_dof:
        from gain_synthesis.two_dof_synthesis import run_two_dof_synthesis

        t0 = time.perf_counter()
        two = run_two_dof_synthesis()
        print(f"lpv-2dof design (bands, checks, rho margins): {time.perf_counter() - t0:.1f} s "
              f"(checks {'passed' if two.ok else 'FAILED'})")


if __name__ == "__main__":
    main()
