"""Whole-box (polytopic) design: the shipped grid re-certified at vertices and interior points."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from gain_synthesis.config import parse_config
from gain_synthesis.gridded import Variant
from gain_synthesis.model import gain_from_physical
from gain_synthesis.polytopic import (
    PolytopicProblem,
    certify_on_vertices,
    check_points,
    random_interior_pairs,
    theta_region,
)
from gain_synthesis.polytopic_design import PolytopicSolver
from lpv_controller_node.gain_grid import load_gain_grid

warnings.filterwarnings("ignore", message="Solution may be inaccurate")

WHOLE_BOX = Path(__file__).resolve().parents[2] / "lpv_controller_node/data/whole_box_gain_grid.json"


@pytest.fixture(scope="module")
def shipped_whole_box():  # noqa: ANN201
    """The shipped whole-box grid, re-certified here from its recorded gain and lambdas."""
    g = load_gain_grid(WHOLE_BOX)
    cfg = parse_config(g.provenance["config"])
    setup = cfg.setup(Variant.RIGOROUS)
    reg = theta_region(cfg.box, setup.rate_bounds, cfg.model.whole_box.theta_region)
    gain = np.asarray(g.design["implementation"]["shipped_gain"]).reshape(1, 3)
    Ks = gain_from_physical(gain, setup.scaling, setup.constants)
    lam = (g.design["lambda2_s"], g.design["lambda3"])
    res = PolytopicSolver(setup, reg, fixed_gain_scaled=Ks).solve(*lam)
    return g, cfg, setup, reg, Ks, lam, res


@pytest.mark.slow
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


@pytest.mark.slow
def test_corrupted_gain_fails(shipped_whole_box) -> None:  # noqa: ANN001
    _g, _cfg, setup, reg, Ks, lam, res = shipped_whole_box
    bad = Ks.copy()
    bad[0, 0] = -bad[0, 0]  # positive feedback on x: unstable, no certificate may exist
    c = certify_on_vertices(setup, reg, res.values, *lam, gain_scaled=bad)
    assert not c.ok and math.isinf(c.gamma)
    r = PolytopicProblem(setup, reg, fixed_gain=bad).solve(*lam)
    assert r.values is None or not certify_on_vertices(setup, reg, r.values, *lam, gain_scaled=bad).ok


@pytest.mark.slow
def test_analyze_certifies_the_shipped_whole_box_grid_and_rejects_a_flipped_gain(
        tmp_path: Path) -> None:
    from dataclasses import replace

    from gain_synthesis.analyze_cmd import analyze_grid_file
    from lpv_controller_node.gain_grid import load_gain_grid, save_gain_grid

    path = WHOLE_BOX
    res = analyze_grid_file(path, fine=False)
    grid = load_gain_grid(path)
    assert res["whole_box"]["outcome"] == "certified"
    assert res["whole_box"]["gamma"] == pytest.approx(grid.design["gamma"], rel=0.02)
    flipped = grid.gains.copy()
    flipped[..., 0] *= -1.0  # positive feedback on MAP
    bad = tmp_path / "flipped.json"
    save_gain_grid(replace(grid, gains=flipped), bad)
    assert analyze_grid_file(bad, fine=False)["whole_box"]["outcome"] != "certified"
