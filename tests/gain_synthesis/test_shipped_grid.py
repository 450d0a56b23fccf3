"""The shipped default grid: valid, certified, closed-loop checks recorded and reproducible."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gain_synthesis.config import parse_config
from gain_synthesis.gain_file import implementation_gain
from gain_synthesis.gridded import Variant
from gain_synthesis.gridded_design import solve_design
from gain_synthesis.verify import sampled_spectral_radius
from lpv_controller_node.gain_grid import load_gain_grid

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def test_shipped_grid_is_certified_and_checked() -> None:
    g = load_gain_grid()
    assert g.certificate in ("design-points", "fine-grid", "whole-box")
    assert g.verification["status"] == "certified"
    cl = g.verification["closed_loop"]
    assert cl["continuous_stable"] and cl["sampled_stable"] and cl["hinf_below_gamma"]
    assert np.isfinite(g.design["gamma"])
    assert g.design["gamma"] >= g.design["gamma_lower_bound_sqrt2_psi_over_Kmin"]


def test_shipped_grid_sampled_stable_at_corners() -> None:
    """Independent of the recorded checks: 1 s sampled loop at box corners, tau 0/35/70 s."""
    g = load_gain_grid()
    (k0, k1), (t0, t1), _ = g.box
    for K in (k0, k1):
        for T in (t0, t1):
            for tau in (0.0, 35.0, 70.0):
                k = g.lookup(K, T, tau).gain
                assert sampled_spectral_radius(k, K, T, tau, 1.0, g.Lambda_per_s,
                                               g.Omega_per_s) < 1.0


@pytest.mark.slow
def test_regenerating_at_recorded_lambdas_reproduces_gains() -> None:
    """Re-solving (19) on the shipped design grid at the recorded lambdas (no search) reproduces
    the shipped gains within 2 % (relative, per gain entry scale)."""
    g = load_gain_grid()
    cfg = parse_config(g.provenance["config"])
    setup = cfg.setup(Variant(g.design["variant"]))
    d = solve_design(setup, g.design["lambda2_s"], g.design["lambda3"])
    assert d.certificate.ok
    c = cfg.constants()
    for rho, k in d.design_gains.items():
        ki = implementation_gain(k, c.Lambda_per_s, c.Omega_per_s).reshape(3)
        shipped = g.lookup(rho[0], rho[1], rho[2]).gain
        scale = np.abs(shipped) + 1e-9
        assert np.all(np.abs(ki - shipped) <= 0.02 * scale + 1e-6), (rho, ki, shipped)
