"""Parameter-law behaviour (24a-c), noise, rates and measurement of the virtual patient."""

from __future__ import annotations

import math

import numpy as np
import pytest

from map_patient_node.coefficients import PatientCoefficients
from map_patient_node.patient import Patient, PatientConfig

NOMINAL = PatientCoefficients.nominal()


def test_printed_T_law_pins_T_at_T_min() -> None:
    """T0 = 0 is the printed law (24b): T stays at 100 s until b_T int u dt exceeds 100 s."""
    p = Patient(PatientConfig(T0_s=0.0))
    for _ in range(4000):
        p.advance(120.0, 1.0)
        assert p.scheduling().T_s == 100.0  # b_T * 120 * 4000 = 96 s < T_min
    p.advance(120.0, 1000.0)
    assert p.scheduling().T_s == pytest.approx(2e-4 * 120.0 * 5000.0)


def test_default_T_law_offset_and_saturation() -> None:
    """Default T = sat[100, 400](150 + b_T int u dt): 193.2 s after 1 h at 60 ml/h, then 400."""
    p = Patient(PatientConfig())
    assert p.scheduling().T_s == 150.0
    p.advance(60.0, 3600.0)
    assert p.scheduling().T_s == pytest.approx(150.0 + 2e-4 * 60.0 * 3600.0)
    p.advance(120.0, 20000.0)
    assert p.scheduling().T_s == 400.0


def test_K_law_exact_exponential() -> None:
    """(24a) at constant u: K = K_inf + (k0 - K_inf) exp(-t / a_k), K(0) = k0."""
    p = Patient(PatientConfig())
    assert p.scheduling().K_mmhg_h_per_ml == NOMINAL.k0_mmhg_h_per_ml
    p.advance(80.0, 777.7)
    k_inf = 0.55 * math.exp(-0.0045 * 80.0)
    assert p.scheduling().K_mmhg_h_per_ml == pytest.approx(
        k_inf + (0.55 - k_inf) * math.exp(-777.7 / 550.0), rel=1e-12)


def test_tau_zero_before_infusion_and_ramp_after() -> None:
    """(24c): tau = 0 (and x = 0) before t_i0; afterwards tau -> int u + (b - a1) u (ml/s)."""
    p = Patient(PatientConfig())
    for _ in range(100):
        p.advance(0.0, 1.0)
        assert p.scheduling().tau_s == 0.0
        assert p.x_mmhg == 0.0
    p.advance(36.0, 1.0)
    assert p.scheduling().tau_s > 0.0
    p.advance(36.0, 1999.0)
    u_ml_per_s = 36.0 / 3600.0
    expected = u_ml_per_s * 2000.0 + (100.0 - 10.0) * u_ml_per_s
    assert p.scheduling().tau_s == pytest.approx(expected, rel=1e-9)


def test_tau_saturates_at_tau_max_and_unsaturated_option() -> None:
    """tau is clipped to [0, 70] s by default; tau_max_s=None leaves it unbounded."""
    sat = Patient(PatientConfig())
    free = Patient(PatientConfig(tau_max_s=None))
    for p in (sat, free):
        p.advance(120.0, 3.0 * 3600.0)
    assert sat.scheduling().tau_s == 70.0
    assert free.scheduling().tau_s == pytest.approx(120.0 / 3600.0 * (3 * 3600.0 + 90.0))


def test_ml_per_h_option_hits_70_s_quickly() -> None:
    """With u in ml/h inside (24c), tau reaches 70 s within seconds at 60 ml/h."""
    p = Patient(PatientConfig(tau_law_rate_unit="ml_per_h"))
    p.advance(60.0, 5.0)
    assert p.scheduling().tau_s == 70.0
    q = Patient(PatientConfig())
    q.advance(60.0, 5.0)
    assert q.scheduling().tau_s < 2.0


def test_delay_scale_scales_the_true_delay() -> None:
    """true tau = delay_scale * tau-law output (before saturation); a rate change reaches x later.

    (With a constant rate since t_i0 the delay is invisible: u(t - tau) = u for t - tau >= t_i0.)
    """
    a, b = Patient(PatientConfig()), Patient(PatientConfig(delay_scale=2.0))
    for p in (a, b):
        p.advance(60.0, 600.0)
    assert b.scheduling().tau_s == pytest.approx(2.0 * a.scheduling().tau_s, rel=1e-12)
    assert b.x_mmhg == a.x_mmhg
    tau_a = a.scheduling().tau_s
    for p in (a, b):
        p.advance(0.0, 1.5 * tau_a)
    assert b.x_mmhg > a.x_mmhg  # the stop reaches the longer-delay patient later


def test_splitting_an_advance_changes_nothing() -> None:
    """advance(u, 1) equals advance(u, 0.4) + advance(u, 0.6) up to the integration error."""
    a, b = Patient(PatientConfig()), Patient(PatientConfig())
    for k in range(300):
        u = 60.0 + 40.0 * math.sin(k / 17.0)
        a.advance(u, 1.0)
        b.advance(u, 0.4)
        b.advance(u, 0.6)
    assert b.x_mmhg == pytest.approx(a.x_mmhg, abs=1e-5)
    assert b.scheduling().tau_s == pytest.approx(a.scheduling().tau_s, rel=1e-10)


@pytest.mark.parametrize("bad", [math.nan, -1.0, -1e-12, math.inf, -math.inf])
def test_bad_rates_raise_naming_rate(bad: float) -> None:
    """Rates must be finite and >= 0; the error names rate_ml_per_h."""
    p = Patient(PatientConfig())
    with pytest.raises(ValueError, match="rate_ml_per_h"):
        p.advance(bad, 1.0)
    assert p.t_s == 0.0


@pytest.mark.parametrize("bad", [math.nan, -1.0, math.inf])
def test_bad_durations_raise(bad: float) -> None:
    with pytest.raises(ValueError, match="duration_s"):
        Patient(PatientConfig()).advance(10.0, bad)


def test_measure_composes_map_and_does_not_advance() -> None:
    """map_true = MAP_b + x + d_o; map = map_true (+ noise); time is unchanged."""
    p = Patient(PatientConfig(baseline_map_mmhg=65.0))
    p.advance(60.0, 300.0)
    m = p.measure(output_disturbance_mmhg=-3.0, sample_period_s=2.0)
    assert m.t_s == p.t_s == 300.0
    assert m.map_true_mmhg == 65.0 + p.x_mmhg - 3.0
    assert m.map_mmhg == m.map_true_mmhg
    assert m.output_disturbance_mmhg == -3.0
    rho = p.scheduling()
    assert (m.K_mmhg_h_per_ml, m.T_s, m.tau_s) == (rho.K_mmhg_h_per_ml, rho.T_s, rho.tau_s)
    snap = p.snapshot()
    assert snap["x_mmhg"] == p.x_mmhg and snap["infused_volume_ml"] == pytest.approx(5.0)


def test_noise_std_matches_intensity() -> None:
    """sigma = sqrt(intensity / period): 4 mmHg^2 s at 0.5 s gives sqrt(8) mmHg."""
    p = Patient(PatientConfig(noise_intensity_mmhg2_s=4.0), np.random.default_rng(5))
    n = 20000
    e = np.array([p.measure(sample_period_s=0.5).map_mmhg - 70.0 for _ in range(n)])
    sigma = math.sqrt(8.0)
    assert abs(e.std() - sigma) < 4 * sigma / math.sqrt(2 * n)  # ~4 standard errors
    assert abs(e.mean()) < 4 * sigma / math.sqrt(n)


def test_noise_one_draw_per_measure_and_reproducible() -> None:
    """Each measure draws exactly one standard normal; the same seed gives the same series."""
    cfg = PatientConfig(noise_intensity_mmhg2_s=2.0)
    p, q = Patient(cfg, np.random.default_rng(9)), Patient(cfg, np.random.default_rng(9))
    z = np.random.default_rng(9).standard_normal(50)
    for k in range(50):
        a, b = p.measure(), q.measure()
        assert a.map_mmhg == b.map_mmhg
        assert a.map_mmhg - a.map_true_mmhg == pytest.approx(math.sqrt(2.0) * z[k], rel=1e-12)
        p.advance(30.0, 1.0)
        q.advance(30.0, 1.0)


def test_no_draw_when_intensity_is_zero() -> None:
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    p = Patient(PatientConfig(), rng)
    for _ in range(10):
        m = p.measure()
        assert m.map_mmhg == m.map_true_mmhg
    assert rng.bit_generator.state == state


def test_noise_requires_rng() -> None:
    with pytest.raises(ValueError, match="noise_rng"):
        Patient(PatientConfig(noise_intensity_mmhg2_s=1.0))


def test_delay_scale_change_is_a_delay_jump_at_a_period_start() -> None:
    """From the first period starting at or after t_s the true delay is the new scale times the
    delay law, which itself does not change; before it the patient is the unchanged one."""
    from map_patient_node.patient import Patient, PatientConfig

    plain = Patient(PatientConfig())
    jump = Patient(PatientConfig(delay_scale_changes=((600.5, 2.0),)))
    differs = False
    for k in range(1000):
        a, b = plain.measure(), jump.measure()
        if k <= 600:
            assert (b.map_mmhg, b.tau_s) == (a.map_mmhg, a.tau_s)
        else:
            assert b.tau_s == pytest.approx(min(2.0 * a.tau_s, 70.0), rel=1e-12)
            differs = differs or b.map_mmhg != a.map_mmhg  # the rate step at 800 s comes later
        rate = 30.0 if k < 800 else 10.0
        plain.advance(rate, 1.0)
        jump.advance(rate, 1.0)
    assert differs


def test_delay_scale_changes_are_validated() -> None:
    from map_interfaces.errors import PatientConfigError
    from map_patient_node.patient import PatientConfig

    for changes, field in ((((10.0, -1.0),), "delay_scale_changes[0].delay_scale"),
                           (((10.0, 1.0), (5.0, 2.0)), "delay_scale_changes[1].t_s")):
        with pytest.raises(PatientConfigError, match=field.replace("[", r"\[").replace(".", r"\.")):
            PatientConfig(delay_scale_changes=changes)
