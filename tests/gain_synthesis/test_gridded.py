"""Gridded Theorem 2 problem: DPP, re-solve without recompiling, numpy re-check on the grid."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest

from gain_synthesis.config import load_config
from gain_synthesis.gridded import GriddedProblem, Variant, certify_on_grid

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def _cfg(points: int = 1):  # noqa: ANN202
    return load_config().with_overrides(**{"grid_points.K": points, "grid_points.T": points})


@pytest.mark.slow
def test_problem_is_dpp_and_resolve_is_faster_than_compile() -> None:
    pr = GriddedProblem(_cfg(3).setup(Variant.RIGOROUS))
    assert pr.is_dpp()
    t0 = time.perf_counter()
    pr.solve(113.7, 0.3)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    pr.solve(60.0, 0.1)
    again = time.perf_counter() - t0
    assert again < first


@pytest.mark.slow
def test_paper_lambdas_are_not_certified_at_a_frozen_point() -> None:
    setup = _cfg(1).setup(Variant.PAPER)
    pr = GriddedProblem(setup)
    r = pr.solve(10.45, -0.55)
    ok = r.values is not None and certify_on_grid(setup, r.values, 10.45, -0.55).ok
    assert not ok


def test_certificate_rejects_perturbed_variables() -> None:
    """The numpy check is not a rubber stamp: flipping Q~'s sign must fail positivity."""
    setup = _cfg(1).setup(Variant.RIGOROUS)
    pr = GriddedProblem(setup)
    r = pr.solve(113.7, 0.3)
    assert r.values is not None
    from dataclasses import replace

    bad = replace(r.values, Q=-r.values.Q)
    c = certify_on_grid(setup, bad, 113.7, 0.3)
    assert not c.ok and math.isinf(c.gamma)
    assert np.isfinite(certify_on_grid(setup, r.values, 113.7, 0.3).gamma)


def test_gain_override_with_the_design_gain_reproduces_the_design_certificate() -> None:
    """Y := K U with K = Y U^-1 is Y again: the re-check with the design gain substituted
    (the path that certifies shipped and interpolated gains) gives the design's gamma."""
    setup = _cfg(1).setup(Variant.RIGOROUS)
    r = GriddedProblem(setup).solve(113.7, 0.3)
    assert r.values is not None
    design = certify_on_grid(setup, r.values, 113.7, 0.3)
    assert design.ok
    gains = {rho: r.values.Y["0"] @ np.linalg.inv(r.values.U["0"]) for _i, rho, _s in setup.points()}
    c = certify_on_grid(setup, r.values, 113.7, 0.3, gain_override=gains)
    assert c.ok and c.gamma == pytest.approx(design.gamma, rel=1e-5)
    flipped = {rho: -k for rho, k in gains.items()}
    assert not certify_on_grid(setup, r.values, 113.7, 0.3, gain_override=flipped).ok
