"""Theorem 2 synthesis: DPP, numpy certificates, physical bounds, frozen H-inf vs gamma."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest

from gain_synthesis.config import load_config
from gain_synthesis.gridded import GriddedProblem, Variant, certify_on_grid
from gain_synthesis.model import physical_gamma_lower_bound
from gain_synthesis.synthesize import implementation_gain, solve_design
from gain_synthesis.verify import closed_loop, hinf_frozen, rightmost_root, sampled_spectral_radius

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def _cfg(points: int = 1):  # noqa: ANN202
    return load_config().with_overrides(**{"grid_points.K": points, "grid_points.T": points})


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


@pytest.mark.parametrize("variant", [Variant.PAPER, Variant.RIGOROUS])
def test_single_point_design_is_certified_and_consistent(variant: Variant) -> None:
    cfg = _cfg(1)
    setup = cfg.setup(variant)
    d = solve_design(setup, 113.7, 0.3)
    assert d.certificate.ok
    gamma = d.certificate.gamma
    c = cfg.constants()
    # physical lower bound: DC gain from (r, -d_o)/sqrt2 to psi u_a is sqrt2 psi / K
    K, T, _tau = next(iter(d.design_gains))
    assert gamma >= physical_gamma_lower_bound(c.psi, K)
    g = d.design_gains[(K, T, _tau)]
    for tau in (0.0, 35.0, 70.0):
        hn, _ = hinf_frozen(g, K, T, tau, c, n_freq=400)
        assert hn <= gamma * (1 + 1e-6)  # frozen constant delays in [0, 70] are covered
        A0, A1, _, _ = closed_loop(g, K, T, c)
        rr = rightmost_root(A0, A1, tau)
        assert rr.stable
        assert abs(rr.rightmost_chebyshev_per_s - rr.rightmost_newton_per_s) < 1e-6
    gi = implementation_gain(g, c.Lambda_per_s, c.Omega_per_s)
    for tau in (0.0, 35.0, 70.0):
        assert sampled_spectral_radius(gi, K, T, tau, 1.0, 50.0, 50.0) < 1.0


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
