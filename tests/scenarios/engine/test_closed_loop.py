"""The in-process closed loop against independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lpv_controller_node.gain_grid import GainGrid
from map_interfaces.scenario import load_scenario, parse_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.metrics import compute_metrics


def test_open_loop_constant_parameters_match_the_closed_form() -> None:
    """Manual 30 ml/h step at 60 s, frozen K, T, tau: x = K u (1 - exp(-(t - 60 - tau) / T))."""
    K, T, tau = 0.5, 200.0, 30.0
    doc = load_scenario("open_loop_step").model_dump()
    doc["patient"]["constant_parameters"] = {"K_mmhg_h_per_ml": K, "T_s": T, "tau_s": tau}
    s = parse_scenario(doc)
    res = simulate(s, "manual")
    t = np.array([r.t_s for r in res.records])
    x = np.array([r.map_true_mmhg for r in res.records]) - 70.0
    expected = np.where(t >= 60 + tau, K * 30.0 * (1 - np.exp(-(t - 60 - tau) / T)), 0.0)
    np.testing.assert_allclose(x, expected, atol=1e-6)


def test_pi_tracks_every_reference_level_of_the_tracking_scenario() -> None:
    s = load_scenario("paper_tracking")
    res = simulate(s, "pi")
    assert res.complete
    rec = res.records
    t = np.array([r.t_s for r in rec])
    y = np.array([r.map_true_mmhg for r in rec])
    r = np.array([r.reference_mmhg for r in rec])
    u = np.array([r.infusion_ml_per_h for r in rec])
    # At the end of each reference segment the MAP sits at the reference.
    for end_s, level in ((1499, 80.0), (2699, 90.0), (3599, 85.0)):
        assert abs(y[int(end_s)] - level) < 0.5, (end_s, y[int(end_s)])
    m = compute_metrics(t, y, r, u, period_s=1.0)
    assert all(math.isfinite(st.settling_time_s) for st in m.steps)
    assert all(st.settling_time_s < 900 for st in m.steps)
    assert np.all((u >= 0) & (u <= 120))


def test_lpv_with_a_test_grid_tracks(test_grid: GainGrid) -> None:
    s = load_scenario("paper_tracking")
    res = simulate(s, "lpv", gain_grid=test_grid)
    y = np.array([r.map_true_mmhg for r in res.records])
    assert abs(y[1499] - 80.0) < 1.0 and abs(y[3599] - 85.0) < 1.0


def test_same_scenario_and_seed_give_the_same_series() -> None:
    s = load_scenario("paper_disturbance_noise")
    a = simulate(s, "pi").records
    b = simulate(s, "pi").records
    assert a == b
    c = simulate(s.with_overrides(seed=99), "pi").records
    assert [r.map_mmhg for r in a] != [r.map_mmhg for r in c]


def test_measurement_noise_has_the_stated_intensity() -> None:
    s = load_scenario("paper_disturbance_noise").with_overrides(
        noise={"intensity_mmhg2_s": 4.0}, control_period_s=2.0, duration_s=3600)
    rec = simulate(s, "pi").records
    noise = np.array([r.map_mmhg - r.map_true_mmhg for r in rec])
    assert noise.std() == pytest.approx(math.sqrt(4.0 / 2.0), rel=0.1)


def test_delay_underestimate_sends_half_the_true_delay() -> None:
    s = load_scenario("paper_delay_underestimate").with_overrides(duration_s=1200)
    rec = simulate(s, "pi").records
    late = rec[-1]
    assert late.tau_s > 0
    assert late.tau_est_s == pytest.approx(0.5 * late.tau_s)


@pytest.mark.parametrize("name", ["paper_tracking", "paper_disturbance_noise",
                                  "paper_delay_underestimate"])
def test_paper_scenarios_run_in_auto_without_false_alarms(name: str) -> None:
    rec = simulate(load_scenario(name), "pi").records
    assert {r.mode for r in rec} == {"auto"}
