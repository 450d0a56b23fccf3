"""lpv-imc: the delay envelope against an independent integration, the certificate's numbers
against a frequency sweep and the exact sampled loop, closed loops at the certified mismatch."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gain_synthesis.imc_synthesis import loop_gain, sampled_loop_radius
from lpv_controller_node.imc import LPVIMC
from lpv_controller_node.imc_design import ImcDesign, load_imc_design
from lpv_controller_node.law import ControllerConfig, LawInput, PumpLimits
from map_interfaces.errors import ControllerConfigError
from map_interfaces.scenario import parse_scenario
from scenarios.engine.closed_loop import simulate

CONFIG = ControllerConfig()


def _input(t: float, r_mmhg: float, K: float, T: float, tau: float, prev: float,
           y_mmhg: float = 70.0) -> LawInput:
    return LawInput(t, y_mmhg, r_mmhg, K, T, tau, prev, CONFIG.limits, 1.0, 70.0)


def _plant_response(rates: list[float], delay_path: np.ndarray, K: float, T: float,
                    substeps: int = 200) -> np.ndarray:
    """x at each t_k of x' = -x/T + (K/T) u(t - tau(t)), u the ZOH ``rates`` (index k holds over
    [k, k+1) s), tau linear between the samples ``delay_path`` (RK-free: exact per small step)."""
    n, dt = len(rates), 1.0 / substeps
    x, out = 0.0, [0.0]
    for k in range(n - 1):
        for i in range(substeps):
            t = k + (i + 0.5) * dt
            tau = delay_path[k] + (delay_path[k + 1] - delay_path[k]) * (i + 0.5) / substeps
            j = math.floor(t - tau)
            u = rates[j] if j >= 0 else 0.0
            x = K * u + (x - K * u) * math.exp(-dt / T)
        out.append(x)
    return np.array(out)


def test_every_delay_path_in_the_range_stays_inside_the_envelope() -> None:
    """Reference steps drive the reference path; the plant's response to its rates under random
    delay paths in [tau_hat, 2 tau_hat] (varying at |tau'| <= 0.4) lies between x_lo and x_hi."""
    law = LPVIMC(CONFIG)
    K, T, tau_hat = 0.5, 180.0, 12.0
    rng = np.random.default_rng(5)
    r_of = lambda t: 70.0 if t < 20 else (85.0 if t < 200 else 78.0)  # noqa: E731
    rates, lo, hi, prev = [], [], [], 0.0
    for k in range(400):
        out = law.step(_input(float(k), r_of(k), K, T, tau_hat, prev, y_mmhg=70.0 + law.x_r_lo_mmhg))
        lo.append(law.x_r_lo_mmhg)
        hi.append(law.x_r_hi_mmhg)
        rates.append(law.v_r_ml_per_h)
        prev = out.rate_ml_per_h
    assert max(hi) > 10.0 and min(np.diff(np.array(rates))) < -1.0  # both directions exercised
    for _ in range(6):  # random walks of the delay inside the range
        steps = rng.uniform(-0.4, 0.4, size=400)
        path = np.clip(tau_hat + np.cumsum(steps), tau_hat, 2.0 * tau_hat)
        x = _plant_response(rates, path, K, T)
        # law's sample k holds the envelope at t_k of the rates up to k - 1
        assert np.all(x[:-1] >= np.array(lo[1:]) - 1e-6)
        assert np.all(x[:-1] <= np.array(hi[1:]) + 1e-6)


def test_the_filter_rule_makes_the_loop_gain_exactly_one_over_kappa() -> None:
    d = load_imc_design()
    for tau_hat in (4.0, 10.0, 30.0):
        d_lo, d_hi = d.delay_range_s(tau_hat)
        tau_m, mu = 0.5 * (d_lo + d_hi), 0.5 * (d_hi - d_lo) + 0.5
        for kappa in (1.0, 1.5):
            dk = ImcDesign(small_gain_margin=kappa, delay_rate_bound=d.delay_rate_bound,
                           disturbance_filter_min_s=1.0)
            T_d = dk.disturbance_filter_s(mu, tau_m)
            assert loop_gain(mu, tau_m, T_d, dk.delay_rate_bound) == pytest.approx(1.0 / kappa,
                                                                                    rel=1e-4)


def test_the_exact_sampled_loop_is_stable_across_the_certified_range_and_not_far_beyond() -> None:
    d = load_imc_design()
    for tau_hat in (5.0, 10.0, 20.0):
        for ratio in np.linspace(1.0, 2.0, 5):
            assert sampled_loop_radius(d, 150.0, tau_hat, ratio * tau_hat) < 1.0
        # the certificate is not vacuous: well beyond it the same loop is unstable
        assert sampled_loop_radius(d, 150.0, tau_hat, 4.0 * tau_hat) > 1.0
    # and the shipped verification says the same on its grid
    assert all(r["sampled_radius_max"] < 1.0 for r in d.verification)


def _scenario(**changes: object) -> dict[str, object]:
    doc: dict[str, object] = {
        "name": "imc_check", "duration_s": 2400, "seed": 3,
        "patient": {"constant_parameters": {"K_mmhg_h_per_ml": 0.4, "T_s": 200.0, "tau_s": 40.0}},
        "reference": [{"t_s": 0, "map_mmhg": 70}, {"t_s": 100, "map_mmhg": 80}],
        "disturbances": [{"shape": "step", "start_s": 1200, "amplitude_mmhg": -6}],
        # a little noise, or the flat MAP of the dead time reads as a frozen monitor
        "noise": {"intensity_mmhg2_s": 1e-4}, "controllers": ["lpv-imc"]}
    doc.update(changes)
    return doc


@pytest.mark.parametrize("tau_scale", [1.0, 0.5])  # exact; delay under-estimated 2x
def test_closed_loop_tracks_and_rejects_a_step_with_the_delay_told_or_halved(tau_scale: float
                                                                            ) -> None:
    sc = parse_scenario(_scenario(oracle_error={"tau_scale": tau_scale}))
    res = simulate(sc, "lpv-imc")
    assert res.complete
    t = np.array([r.t_s for r in res.records])
    y = np.array([r.map_true_mmhg for r in res.records])
    u = np.array([r.infusion_ml_per_h for r in res.records])
    assert np.max(y[t < 1200]) < 80.0 + 0.5          # no overshoot of the reference step
    assert np.max(np.abs(y[(t > 1000) & (t < 1200)] - 80.0)) < 0.1
    assert np.max(np.abs(y[t > 2200] - 80.0)) < 0.1   # the -6 mmHg step is cancelled
    assert all(r.mode == "auto" for r in res.records)
    assert np.max(np.abs(np.diff(u))) <= 5.0 + 1e-9   # the law's slew limit
    assert np.all((u >= 0.0) & (u <= 120.0))


def test_design_file_errors_name_the_field(tmp_path: Path) -> None:
    doc = load_imc_design().to_dict()
    bad = tmp_path / "bad.json"
    for path, value, field in ((("certificate", "delay_ratio_max"), 0.5, "delay_ratio_max"),
                               (("kind",), "x", "kind"),
                               (("reference", "time_constant_s"), -1.0, "time_constant_s")):
        broken = json.loads(json.dumps(doc))
        target = broken
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        bad.write_text(json.dumps(broken))
        with pytest.raises(ControllerConfigError, match=field):
            load_imc_design(bad)
    with pytest.raises(ControllerConfigError, match="lpv-imc.certificate.small_gain_margin"):
        LPVIMC(CONFIG, small_gain_margin=0.5)


def test_the_law_applies_its_slew_limit_and_the_scenarios_pump_limit() -> None:
    law = LPVIMC(ControllerConfig(limits=PumpLimits(60.0)))
    prev = 0.0
    for k in range(60):
        prev = law.step(_input(float(k), 95.0, 0.2, 150.0, 5.0, prev)).rate_ml_per_h
        assert 0.0 <= prev <= 60.0
    assert prev == 60.0
