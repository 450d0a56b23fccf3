"""lpv-2dof synthesis: derived bounds, bands, the sampled-loop LMI and the shipped design file.

References are independent of the LMI code: the patient integrator for the bounds, the Theorem 1
form (9) for the Theorem 2 transcription, and the exact sampled loop
(:func:`gain_synthesis.verify.sampled_spectral_radius`) for the shipped certificates.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gain_synthesis.band_design import (
    BandDesign,
    BandProblem,
    BandSetup,
    BandSpec,
    Weights,
    certify_gain,
    design_band,
    recertify,
)
from gain_synthesis.delay_bands import BandPlan, band_specs
from gain_synthesis.derived_bounds import derive_bounds
from gain_synthesis.sampled_loop_lmi import (
    LoopData,
    assemble_numpy,
    congruence,
    lmi_t1_blocks,
    lmi_t2_blocks,
)
from gain_synthesis.two_dof_synthesis import verify_band
from gain_synthesis.verify import sampled_spectral_radius
from lpv_controller_node.two_dof_design import load_two_dof_design
from map_patient_node.coefficients import PatientCoefficients
from map_patient_node.patient import Patient, PatientConfig


def _sym(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(2, 2))
    return a + a.T


def test_theorem2_form_is_the_congruence_of_the_theorem1_form() -> None:
    rng = np.random.default_rng(1)
    m = LoopData(A=rng.normal(size=(2, 2)), rho=1.1, B1=rng.normal(size=(2, 2)),
                 Bc=rng.normal(size=(2, 1)), C1=rng.normal(size=(3, 2)),
                 D11=rng.normal(size=(3, 2)), D12=rng.normal(size=(3, 1)),
                 c2=np.array([[1.0, 0.0]]), tau_n=0.7, mu=0.4, h_q=0.3, F=1.0, kappa=0.8)
    U, Kn = rng.normal(size=(2, 2)), rng.normal(size=(1, 2))
    P, Pd, S, S3, Q, R = (_sym(rng) for _ in range(6))
    M2 = assemble_numpy(lmi_t2_blocks(m, P, Pd, S, S3, Q, R, U, Kn @ U, 2.5, 0.9, -0.3))
    V = np.linalg.inv(U)

    def back(X: np.ndarray) -> np.ndarray:
        return V.T @ X @ V

    M1 = assemble_numpy(lmi_t1_blocks(m, Kn, back(P), back(Pd), back(S), back(S3), back(Q),
                                      back(R), V, 0.9 * V, -0.3 * V, 2.5))
    T = congruence(U)
    assert np.max(np.abs(T.T @ M1 @ T - M2)) < 1e-12


def _band() -> BandSpec:
    return BandSpec("t", (0.0, 10.0), (0.0, 12.0), (0.97, 1.04), (1 / 400, 1 / 100), 3.6e-6,
                    nu_tau=0.12, weights=Weights())


def test_band_problem_is_dpp() -> None:
    assert BandProblem(BandSetup(_band())).is_dpp()


@pytest.mark.slow
def test_derived_k_box_and_rate_are_the_closed_forms() -> None:
    b = derive_bounds(u_max_ml_per_h=120.0)
    # K in [k0_min e^{-k1_max u_max}, k0_max], |dK/dt| <= k0_max (1 - e^{-k1_max u_max}) / a_k_min
    assert b.K_range_mmhg_h_per_ml == pytest.approx((0.1 * math.exp(-0.007 * 120.0), 1.0))
    assert b.dK_dt_max == pytest.approx((1.0 - math.exp(-0.84)) / 500.0)
    assert b.dT_dt_max_s_per_s == pytest.approx(3e-4 * 120.0)


def test_derived_bounds_hold_for_simulated_patients() -> None:
    """K range, |dK|, dT, |dtau| per 1 s step of random Table-I patients under a random bang-bang
    pump (no slew limit) stay inside the derived bounds (reference: the patient integrator)."""
    b = derive_bounds()
    rng = np.random.default_rng(7)
    for _ in range(4):
        p = Patient(PatientConfig(coefficients=PatientCoefficients.draw(rng)))
        prev = p.scheduling()
        for _k in range(600):
            p.advance(float(rng.choice([0.0, 120.0])), 1.0)
            s = p.scheduling()
            assert b.K_range_mmhg_h_per_ml[0] - 1e-12 <= s.K_mmhg_h_per_ml \
                <= b.K_range_mmhg_h_per_ml[1]
            assert abs(s.K_mmhg_h_per_ml - prev.K_mmhg_h_per_ml) <= b.dK_dt_max + 1e-12
            assert -1e-12 <= s.T_s - prev.T_s <= b.dT_dt_max_s_per_s + 1e-12
            assert abs(s.tau_s - prev.tau_s) <= b.dtau_dt_max_zoh_s_per_s
            prev = s


def test_slew_limited_delay_rate_bound_holds_for_simulated_patients() -> None:
    """|dtau| per 1 s step under a random pump that respects the slew limit (2 ml/h per s, ZOH)
    stays below the slew-limit bound (reference: the patient integrator)."""
    b = derive_bounds(slew_ml_per_h_per_s=2.0)
    assert b.dtau_dt_max_slew_s_per_s is not None
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(4):
        p = Patient(PatientConfig(coefficients=PatientCoefficients.draw(rng)))
        u, direction, prev = 0.0, 1.0, p.scheduling().tau_s
        for _k in range(900):  # ramps at the full slew rate, direction flipped at random
            if rng.random() < 0.03:
                direction = -direction
            u = min(max(u + 2.0 * direction, 0.0), 120.0)
            p.advance(u, 1.0)
            tau = p.scheduling().tau_s
            worst = max(worst, abs(tau - prev))
            prev = tau
    assert worst <= b.dtau_dt_max_slew_s_per_s
    assert worst > 0.0


def test_slew_limit_makes_the_delay_rate_bound_below_one() -> None:
    b = derive_bounds(slew_ml_per_h_per_s=2.0)
    assert b.dtau_dt_max_slew_s_per_s is not None and b.dtau_dt_max_slew_s_per_s < 1.0
    assert b.dtau_dt_max_zoh_s_per_s > b.dtau_dt_max_slew_s_per_s


def test_band_specs_cover_the_estimate_model() -> None:
    b = derive_bounds(slew_ml_per_h_per_s=2.0)
    specs = band_specs(b, BandPlan((0, 10, 30, 70), c_hi=2.0, slew_ml_per_h_per_s=2.0),
                       Weights())
    for s in specs:
        lo, hi = s.tau_hat_range_s
        assert s.tau_range_s[0] <= lo and s.tau_range_s[1] >= min(2 * hi, 70.0)
        assert s.nu_tau is not None and s.nu_tau < 1.0


def test_bad_band_plan_raises() -> None:
    with pytest.raises(ValueError, match="edges_s"):
        BandPlan((0.0, 10.0, 5.0))
    with pytest.raises(ValueError, match="c_hi"):
        BandPlan((0.0, 70.0), c_hi=0.5)


@pytest.fixture(scope="module")
def designed_band() -> BandDesign:
    return design_band(_band())


@pytest.mark.slow
def test_designed_band_passes_independent_frozen_checks(designed_band: BandDesign) -> None:
    d = designed_band
    assert d.certificate is not None and d.certificate.ok and math.isfinite(d.gamma)
    r = verify_band(d.band, d.gain_normalized, d.gamma, (0.043, 1.0), n_delays=4)
    assert r["sampled_stable"] and r["continuous_stable"] and r["hinf_below_gamma"]


@pytest.mark.slow
def test_finished_design_recertifies_at_its_searched_kappa(designed_band: BandDesign) -> None:
    """kappa is a search variable recorded once, in the design: the band has none, and the
    re-check of the finished design at its own point reproduces its gamma; at another kappa the
    same variables give another answer (so the re-check reads the design's kappa)."""
    d = designed_band
    assert "kappa" not in {f.name for f in dataclasses.fields(BandSpec)}
    assert d.point == (d.lambda2_s, d.lambda3, d.kappa)
    c = recertify(d)
    assert c.ok and c.gamma == d.gamma
    other = recertify(dataclasses.replace(d, kappa=d.kappa * 10.0))
    assert other.gamma != d.gamma


def test_shipped_design_states_what_is_certified() -> None:
    design = load_two_dof_design()
    assert design.certified_loop == "sampled-1s-zoh"
    assert design.pump_slew_ml_per_h_per_s is not None
    for b in design.bands:
        assert b.certificate is not None and math.isfinite(b.certificate.gamma)
    assert all(v["sampled_stable"] and v["hinf_below_gamma"]
               for v in design.extra["verification"])


def _certified_band(name: str, rec: dict) -> BandSpec:  # type: ignore[type-arg]
    """The BandSpec a shipped certificate record describes."""
    return BandSpec(name, (0.0, 0.0), tuple(rec["tau_range_s"]), tuple(rec["rho_range"]),
                    tuple(rec["theta1_range_per_s"]), rec["theta1_rate_per_s2"],
                    nu_tau=rec["nu_tau"], h_s=rec["h_s"], weights=Weights(**rec["weights"]))


@pytest.mark.slow
def test_shipped_certificates_recertify_at_their_recorded_point() -> None:
    """Each shipped gain, re-certified on its certificate's band at the recorded (lambda2,
    lambda3, kappa) alone (no search), gets the recorded gamma: the file's kappa is the one the
    certificate used."""
    design = load_two_dof_design()
    for b, rec in zip(design.bands, design.extra["band_records"], strict=True):
        c = rec["certificate"]
        band = _certified_band(rec["name"], c)
        point = (c["lambda2_s"], c["lambda3"], c["kappa"])
        d = certify_gain(band, np.array([b.kn_x_per_s, b.kn_e_per_s2]), [point], iterations=0)
        assert d.point == point and d.gamma == pytest.approx(c["gamma"], rel=1e-6), rec["name"]


def test_shipped_design_has_one_box_and_an_explicit_reference() -> None:
    """The T range (and the rest of the box) is written once, in ``scheduling``, and it is the
    range every band certificate covers (theta1 = 1/T); the reference path is explicit."""
    import json

    from lpv_controller_node.two_dof_design import DEFAULT_TWO_DOF_DESIGN_PATH, ReferencePath

    doc = json.loads(DEFAULT_TWO_DOF_DESIGN_PATH.read_text(encoding="utf-8"))
    assert not {"K_range_mmhg_h_per_ml", "T_range_s", "tau_range_s"} & set(doc["bounds"])
    assert "T_range_s" not in doc["selection"] and "T0_s" not in doc["selection"]
    T_lo, T_hi = doc["scheduling"]["T_range_s"]
    for rec in doc["bands"]:
        for which in ("certificate", "design_certificate"):
            th = rec[which]["theta1_range_per_s"]
            assert th == pytest.approx([1.0 / T_hi, 1.0 / T_lo], rel=1e-15)
    assert set(doc["reference"]) == {f.name for f in dataclasses.fields(ReferencePath)}


def test_shipped_band_certificates_hold_in_the_exact_sampled_loop() -> None:
    """Frozen 1 s sampled loop (ZOH pump, Euler integrator, fractional delay), plant-inverse
    scaled band gain: spectral radius < 1 on a grid of each band's certified delays x K x T."""
    design = load_two_dof_design()
    K_lo, K_hi = design.scheduling.K_range_mmhg_h_per_ml
    for b in design.bands:
        c = b.certificate
        assert c is not None
        for K in (K_lo, 0.5 * (K_lo + K_hi), K_hi):
            for theta1 in np.linspace(*c.theta1_range_per_s, 3):
                T = 1.0 / theta1
                k_phys = np.array([T / K * b.kn_x_per_s, 0.0, T / K * b.kn_e_per_s2])
                for tau in np.linspace(c.tau_range_s[0], c.tau_range_s[1], 4):
                    assert sampled_spectral_radius(k_phys, K, T, tau, 1.0, 50.0, 50.0) < 1.0, \
                        (b, K, T, tau)
