"""What both designs ship: implementation gain, records in the file's format, provenance."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gain_synthesis.certify import Certificate, CertOutcome
from gain_synthesis.config import load_config
from gain_synthesis.gain_file import (
    certificate_summary,
    constant_gains,
    finite_or_str,
    implementation_gain,
    provenance,
)
from gain_synthesis.gridded import Variant
from lpv_controller_node.gain_grid import load_gain_grid

DATA = Path(__file__).resolve().parents[2] / "lpv_controller_node/data"


def test_implementation_gain_keeps_the_quasi_static_filter_output() -> None:
    """Steady state of du/dt = -Lambda u + Omega K [x, u, x_e] (solved for u) is unchanged when
    the filter-state gain is moved into the other two entries."""
    rng = np.random.default_rng(2)
    Lam, Om = 50.0, 50.0
    for _ in range(20):
        K = np.array([[rng.uniform(-5, 0), rng.uniform(-3, 0.5), rng.uniform(0, 0.1)]])
        x, xe = rng.normal(), rng.normal()
        u_full = Om * (K[0, 0] * x + K[0, 2] * xe) / (Lam - Om * K[0, 1])
        Ki = implementation_gain(K, Lam, Om)
        assert Ki[0, 1] == 0.0
        np.testing.assert_allclose(Om / Lam * (Ki[0, 0] * x + Ki[0, 2] * xe), u_full, rtol=1e-12)


def test_certificate_records_have_the_shipped_files_keys() -> None:
    grid_cert = Certificate(CertOutcome.CERTIFIED, 3.0, 9.0, -1e-3, 1e-4, 100, n_points=25)
    box_cert = Certificate(CertOutcome.LMI_VIOLATED, math.inf, 9.0, 1e-3, 1e-4, 16,
                           where="vertices")
    shipped = load_gain_grid(DATA / "default_gain_grid.json")
    whole = load_gain_grid(DATA / "whole_box_gain_grid.json")
    assert list(certificate_summary(grid_cert)) == list(
        shipped.verification["numpy_recheck"]["design_points"])
    recorded = dict(whole.verification["numpy_recheck"]["vertices"])
    recorded.pop("checked_at")
    assert list(certificate_summary(box_cert)) == list(recorded)
    assert certificate_summary(box_cert)["gamma"] == "inf"
    assert certificate_summary(None) == {"outcome": "not_certified"}
    assert finite_or_str(2.5) == 2.5 and finite_or_str(-math.inf) == "-inf"


def test_provenance_and_constant_gains() -> None:
    cfg = load_config()
    p = provenance(cfg, "cmd", 1.5, n_solves=3)
    assert list(p) == ["software", "command", "created_utc", "config", "elapsed_s", "n_solves"]
    assert {"python", "numpy", "scipy", "cvxpy", "clarabel", "platform"} <= set(p["software"])
    setup = cfg.setup(Variant.RIGOROUS)
    gains = constant_gains(setup, np.array([1.0, 0.0, 2.0]))
    assert len(gains) == len(setup.points())
    assert all(np.array_equal(g, [[1.0, 0.0, 2.0]]) for g in gains.values())
