"""The one numpy re-check against LMIs whose smallest passing gamma is known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gain_synthesis.certify import CertOutcome, certify, smallest_passing_gamma2

TOL = 1e-10


def _diagonal_lmis(c: list[np.ndarray], d: list[np.ndarray]):  # noqa: ANN202
    """M_k(g2) = diag(c_k) - g2 diag(d_k), d > 0: passes iff g2 > max (c + tol) / d."""
    return lambda g2: [np.diag(ck) - g2 * np.diag(dk) for ck, dk in zip(c, d, strict=True)]


def test_smallest_passing_gamma_matches_the_closed_form() -> None:
    rng = np.random.default_rng(4)
    c = [rng.uniform(-1.0, 50.0, 5) for _ in range(7)]
    d = [rng.uniform(0.1, 2.0, 5) for _ in range(7)]
    exact = max(float(np.max((ck + TOL) / dk)) for ck, dk in zip(c, d, strict=True))
    for start in (1e-3, 10.0, 1e4):  # from below (grows tenfold) and from above (bisects down)
        cert = certify(_diagonal_lmis(c, d), [np.eye(3)], start, n_points=7, tol=TOL)
        assert cert.ok and cert.n_lmis == 7 and cert.n_points == 7
        assert cert.gamma2_checked == pytest.approx(exact, rel=2e-6)
        assert cert.gamma == pytest.approx(math.sqrt(exact), rel=2e-6)
        assert cert.gamma2_checked >= exact and cert.max_lmi_eig < -TOL


def test_not_positive_and_never_passing_are_rejected() -> None:
    c, d = [np.array([1.0, 2.0])], [np.array([1.0, 1.0])]
    bad = certify(_diagonal_lmis(c, d), [np.diag([1.0, -1e-3])], 1.0, where="vertices")
    assert bad.outcome is CertOutcome.NOT_POSITIVE and math.isinf(bad.gamma)
    assert bad.where == "vertices" and bad.min_pos_eig == pytest.approx(-1e-3)
    flat = certify(_diagonal_lmis(c, [np.zeros(2)]), [np.eye(2)], 1.0)
    assert flat.outcome is CertOutcome.LMI_VIOLATED and math.isinf(flat.gamma) and not flat.ok
    assert smallest_passing_gamma2(lambda g2: 1.0, 1.0, TOL) is None
