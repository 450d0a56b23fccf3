"""Polytopic Theorem 2: affine model in theta, theta region and rate bounds, the DPP problem."""

from __future__ import annotations

import numpy as np
import pytest

from gain_synthesis.config import load_config
from gain_synthesis.gridded import Variant
from gain_synthesis.polytopic import (
    PolytopicProblem,
    matrices_at_theta,
    random_interior_pairs,
    rho_of,
    theta_dot_of,
    theta_of,
    theta_rate_bounds,
    theta_region,
)
from map_interfaces.errors import SynthesisConfigError

BOX = ((0.2, 0.8), (100.0, 400.0), (0.0, 70.0))
RATES = (2e-4, 0.06, 0.5)


def test_design_model_is_affine_in_theta() -> None:
    setup = load_config().setup(Variant.RIGOROUS)
    a, b = theta_of(0.3, 120.0), theta_of(0.7, 390.0)
    mid = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]))
    ma, mb, mm = (matrices_at_theta(setup, t) for t in (a, b, mid))
    np.testing.assert_allclose(mm.A, 0.5 * (ma.A + mb.A), rtol=1e-12)
    np.testing.assert_allclose(mm.A_tau, 0.5 * (ma.A_tau + mb.A_tau), rtol=1e-12)
    assert rho_of(theta_of(0.3, 120.0)) == pytest.approx((0.3, 120.0))


def test_theta_rate_bounds_cover_sampled_rates_and_are_attained() -> None:
    b1, b2 = theta_rate_bounds(BOX, RATES)
    assert b1 == pytest.approx(0.06 / 100.0**2)
    assert b2 == pytest.approx(2e-4 / 100.0 + 0.8 * 0.06 / 100.0**2)
    for theta, td in random_interior_pairs(BOX, RATES, 500, seed=3):
        assert abs(td[0]) <= b1 and abs(td[1]) <= b2
        K, T = rho_of(theta)
        assert 0.2 <= K <= 0.8 and 100.0 <= T <= 400.0
    # attained at K = K_hi, T = T_lo, K' = +nu_K, T' = -nu_T
    assert theta_dot_of(0.8, 100.0, 2e-4, -0.06) == pytest.approx((b1, b2))


def test_trapezoid_is_the_image_of_the_box() -> None:
    reg = theta_region(BOX, RATES)
    corners = {rho_of(t) for t in reg.vertices}
    assert {(round(k, 9), round(t, 9)) for k, t in corners} == {
        (k, t) for k in (0.2, 0.8) for t in (100.0, 400.0)}


def test_polytopic_problem_is_dpp() -> None:
    setup = load_config().setup(Variant.RIGOROUS)
    pr = PolytopicProblem(setup, theta_region(BOX, RATES))
    assert pr.is_dpp() and pr.n_lmis == 16


def test_bad_region_inputs_name_the_field() -> None:
    with pytest.raises(SynthesisConfigError, match=r"^box\.T_s\[0\]: must be > 0, got 0\.0$"):
        theta_rate_bounds(((0.2, 0.8), (0.0, 400.0)), RATES)
    with pytest.raises(SynthesisConfigError, match="whole_box.theta_region: must be one of"):
        theta_region(BOX, RATES, "circle")  # type: ignore[arg-type]
