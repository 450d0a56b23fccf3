"""Polytopic (whole-box) Theorem 2: affine model, rate bounds, vertex/interior checks, rejection."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from gain_synthesis.config import load_config
from gain_synthesis.gridded import Variant
from gain_synthesis.model import gain_from_physical
from gain_synthesis.polytopic import (
    PolytopicProblem,
    certify_on_vertices,
    check_points,
    matrices_at_theta,
    random_interior_pairs,
    rho_of,
    theta_dot_of,
    theta_of,
    theta_rate_bounds,
    theta_region,
)
from gain_synthesis.whole_box import PolySolver
from lpv_controller_node.gain_grid import load_gain_grid
from map_interfaces.errors import SynthesisConfigError

warnings.filterwarnings("ignore", message="Solution may be inaccurate")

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


@pytest.fixture(scope="module")
def shipped_whole_box():  # noqa: ANN201
    """The shipped whole-box grid, re-certified here from its recorded gain and lambdas."""
    g = load_gain_grid("lpv_controller_node/data/whole_box_gain_grid.json")
    from gain_synthesis.config import parse_config

    cfg = parse_config(g.provenance["config"])
    setup = cfg.setup(Variant.RIGOROUS)
    reg = theta_region(cfg.box, setup.rate_bounds, cfg.model.whole_box.theta_region)
    gain = np.asarray(g.design["implementation"]["shipped_gain"]).reshape(1, 3)
    Ks = gain_from_physical(gain, setup.scaling, setup.constants)
    lam = (g.design["lambda2_s"], g.design["lambda3"])
    res = PolySolver(setup, reg, fixed_gain_scaled=Ks).solve(*lam)
    return g, cfg, setup, reg, Ks, lam, res


def test_shipped_whole_box_grid_is_constant_and_recorded(shipped_whole_box) -> None:  # noqa: ANN001
    g = shipped_whole_box[0]
    assert g.certificate == "whole-box" and g.verification["status"] == "certified"
    flat = g.gains.reshape(-1, 3)
    np.testing.assert_allclose(flat, flat[0][None, :].repeat(len(flat), 0), rtol=0, atol=0)
    nr = g.verification["numpy_recheck"]
    assert nr["vertices"]["outcome"] == "certified"
    assert nr["interior_spot_check"]["outcome"] == "passed"
    cl = g.verification["closed_loop"]
    assert cl["continuous_stable"] and cl["sampled_stable"] and cl["hinf_below_gamma"]


def test_vertex_check_passes_and_interior_points_pass(shipped_whole_box) -> None:  # noqa: ANN001
    g, cfg, setup, reg, Ks, lam, res = shipped_whole_box
    assert res.certificate is not None and res.certificate.ok
    assert res.gamma <= 1.05 * g.design["gamma"]
    pairs = random_interior_pairs(cfg.box, setup.rate_bounds, 300, seed=11)
    lm, pm = check_points(setup, reg, res.values, res.gamma, *lam, pairs, gain_scaled=Ks)
    assert lm < 0 and pm > 0  # convexity: interior points inherit the vertex certificate
    # an interior point is never worse than the worst vertex
    lv, _ = check_points(setup, reg, res.values, res.gamma, *lam,
                         [(t, r) for t in reg.vertices for r in reg.rate_vertices()], Ks)
    assert lm <= lv + 1e-12


def test_corrupted_gain_fails(shipped_whole_box) -> None:  # noqa: ANN001
    _g, _cfg, setup, reg, Ks, lam, res = shipped_whole_box
    bad = Ks.copy()
    bad[0, 0] = -bad[0, 0]  # positive feedback on x: unstable, no certificate may exist
    c = certify_on_vertices(setup, reg, res.values, *lam, gain_scaled=bad)
    assert not c.ok and math.isinf(c.gamma)
    r = PolytopicProblem(setup, reg, fixed_gain=bad).solve(*lam)
    assert r.values is None or not certify_on_vertices(setup, reg, r.values, *lam, gain_scaled=bad).ok


def test_polytopic_problem_is_dpp() -> None:
    setup = load_config().setup(Variant.RIGOROUS)
    pr = PolytopicProblem(setup, theta_region(BOX, RATES))
    assert pr.is_dpp() and pr.n_lmis == 16


def test_analyze_certifies_the_shipped_whole_box_grid_and_rejects_a_flipped_gain(
        tmp_path: Path) -> None:
    from dataclasses import replace

    from gain_synthesis.analyze_cmd import analyze_grid_file
    from lpv_controller_node.gain_grid import load_gain_grid, save_gain_grid

    path = Path(__file__).resolve().parents[2] / "lpv_controller_node/data/whole_box_gain_grid.json"
    res = analyze_grid_file(path, fine=False)
    grid = load_gain_grid(path)
    assert res["whole_box"]["outcome"] == "certified"
    assert res["whole_box"]["gamma"] == pytest.approx(grid.design["gamma"], rel=0.02)
    flipped = grid.gains.copy()
    flipped[..., 0] *= -1.0  # positive feedback on MAP
    bad = tmp_path / "flipped.json"
    save_gain_grid(replace(grid, gains=flipped), bad)
    assert analyze_grid_file(bad, fine=False)["whole_box"]["outcome"] != "certified"


def test_bad_region_inputs_name_the_field() -> None:
    with pytest.raises(SynthesisConfigError, match=r"^box\.T_s\[0\]: must be > 0, got 0\.0$"):
        theta_rate_bounds(((0.2, 0.8), (0.0, 400.0)), RATES)
    with pytest.raises(SynthesisConfigError, match="whole_box.theta_region: must be one of"):
        theta_region(BOX, RATES, "circle")  # type: ignore[arg-type]
