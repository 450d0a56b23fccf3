"""Gridded design: a certified design point, consistent with independent closed-loop checks."""

from __future__ import annotations

import warnings

import pytest

from gain_synthesis.config import load_config
from gain_synthesis.gain_file import implementation_gain
from gain_synthesis.gridded import Variant, gridded_solver
from gain_synthesis.gridded_design import solve_design
from gain_synthesis.model import physical_gamma_lower_bound
from gain_synthesis.verify import closed_loop, hinf_frozen, rightmost_root, sampled_spectral_radius

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def _cfg(points: int = 1):  # noqa: ANN202
    return load_config().with_overrides(**{"grid_points.K": points, "grid_points.T": points})


@pytest.mark.slow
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


@pytest.mark.slow
def test_fixed_gamma_bisection_certifies_a_gamma_near_the_min_gamma_design() -> None:
    """The fallback path (max-margin problems at fixed gamma) finds a certified gamma that is
    above the physical lower bound and not far above the min-gamma design at the same lambdas."""
    cfg = _cfg(1)
    setup = cfg.setup(Variant.RIGOROUS)
    direct = solve_design(setup, 113.7, 0.3, fallback=False)
    assert direct.certificate.ok
    values, cert = gridded_solver(setup).bisect((113.7, 0.3), 1.0, 1e5, steps=10)
    assert values is not None and cert is not None and cert.ok
    K = setup.grid.axes[0][0]
    assert cert.gamma >= physical_gamma_lower_bound(cfg.constants().psi, K)
    assert cert.gamma == pytest.approx(direct.certificate.gamma, rel=0.1)
