"""Control laws: exact filter discretization, SIMC formula, limits, anti-windup, manual mode.

Each built-in law is run the way the testbed runs any law: through the API's LawRunner."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import cont2discrete

from lpv_controller_node.control import (
    LPVController,
    ManualController,
    ManualProgram,
    PIController,
    PIGains,
)
from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.law import ControlInput, ControllerConfig, LawRunner, PumpLimits
from lpv_controller_node.registry import resolve
from map_interfaces.errors import ControllerConfigError
from map_interfaces.values import ControllerMode


def run(law: LPVController | PIController | ManualController) -> LawRunner:
    mode = ControllerMode.MANUAL if isinstance(law, ManualController) else ControllerMode.AUTO
    return LawRunner(law, law.config, mode=mode,
                     guard_non_finite=not isinstance(law, ManualController))


def constant_grid(gain: tuple[float, float, float], Lambda: float = 50.0,
                  Omega: float = 50.0) -> GainGrid:
    return GainGrid(np.array([0.2, 0.8]), np.array([100.0, 400.0]), np.array([0.0, 70.0]),
                    np.broadcast_to(np.array(gain), (2, 2, 2, 3)).copy(), Lambda, Omega)


@pytest.mark.parametrize("period_s", [0.01, 0.1, 1.0, 3.0])
def test_lpv_filter_is_the_exact_zoh_discretization(period_s: float) -> None:
    """u_{k+1} matches scipy's ZOH discretization of u' = -Lambda u + Omega u_a."""
    Lambda, Omega = 2.0, 3.0  # slow enough that the discretization is visible
    k_u = 0.3  # keeps u positive so the pump limits stay inactive
    grid = constant_grid((0.0, k_u, 0.0), Lambda, Omega)
    cfg = ControllerConfig(sample_period_s=period_s, limits=PumpLimits(max_rate_ml_per_h=1e6))
    law = LPVController(grid, cfg)
    ctrl = run(law)
    law.u_ml_per_h = ctrl.rate_ml_per_h = 10.0
    ad, bd, *_ = cont2discrete((np.array([[-Lambda]]), np.array([[Omega]]), np.eye(1),
                                np.zeros((1, 1))), period_s, method="zoh")
    u = 10.0
    for k in range(5):
        out = ctrl.step(ControlInput(k * period_s, 70.0, 70.0, 0.5, 200.0, 30.0))
        u = float(ad[0, 0] * u + bd[0, 0] * (k_u * u))
        assert out.rate_ml_per_h == pytest.approx(u, rel=1e-12)


def test_forward_euler_would_diverge_but_exact_filter_does_not() -> None:
    assert abs(1 - 50.0 * 1.0) > 1  # Euler factor at Lambda = 50 /s, h = 1 s
    grid = constant_grid((0.0, 0.0, 0.0))
    law = LPVController(grid)
    ctrl = run(law)
    law.u_ml_per_h = ctrl.rate_ml_per_h = 50.0
    out = ctrl.step(ControlInput(0.0, 70.0, 70.0, 0.5, 200.0, 30.0))
    assert out.rate_ml_per_h == pytest.approx(50.0 * math.exp(-50.0), abs=1e-15)


def test_simc_formula() -> None:
    g = PIGains.simc(0.5, 250.0, 35.0)
    assert g.kp_ml_per_h_per_mmhg == pytest.approx(250.0 / (0.5 * 70.0))
    assert g.ti_s == pytest.approx(250.0)  # min(250, 4 * 70)
    g2 = PIGains.simc(0.5, 400.0, 10.0, tau_c_s=20.0)
    assert g2.ti_s == pytest.approx(120.0)


def test_pi_law_inside_limits() -> None:
    ctrl = run(PIController(PIGains(2.0, 100.0)))
    out0 = ctrl.step(ControlInput(0.0, 75.0, 80.0))
    assert out0.rate_ml_per_h == pytest.approx(2.0 * 5.0)
    out1 = ctrl.step(ControlInput(1.0, 75.0, 80.0))
    assert out1.rate_ml_per_h == pytest.approx(2.0 * (5.0 + 5.0 / 100.0))


def test_anti_windup_freezes_the_integrator_at_the_upper_limit() -> None:
    ctrl = run(PIController(PIGains(50.0, 100.0)))
    for k in range(100):
        out = ctrl.step(ControlInput(float(k), 60.0, 90.0))
        assert out.rate_ml_per_h == 120.0 and out.saturated
    assert ctrl.x_e_mmhg_s == 0.0  # saturated from the first sample: never integrated
    # Without anti-windup the integrator winds up.
    wind = run(PIController(PIGains(50.0, 100.0), ControllerConfig(anti_windup=False)))
    for k in range(100):
        wind.step(ControlInput(float(k), 60.0, 90.0))
    assert wind.x_e_mmhg_s == pytest.approx(3000.0)


def test_slew_limit() -> None:
    cfg = ControllerConfig(limits=PumpLimits(120.0, max_slew_ml_per_h_per_s=2.0))
    ctrl = run(PIController(PIGains(50.0, 100.0), cfg))
    rates = [ctrl.step(ControlInput(float(k), 60.0, 90.0)).rate_ml_per_h for k in range(5)]
    assert rates == pytest.approx([2.0, 4.0, 6.0, 8.0, 10.0])


@settings(max_examples=300, deadline=None)
@given(map_mmhg=st.floats(allow_nan=True, allow_infinity=True),
       ref=st.floats(min_value=40, max_value=150),
       K=st.floats(allow_nan=True, allow_infinity=True),
       kind=st.sampled_from(["lpv", "pi", "manual"]))
def test_commanded_rate_always_within_pump_limits(map_mmhg: float, ref: float, K: float,
                                                  kind: str) -> None:
    grid = constant_grid((-30.0, 0.5, 0.2))
    law = {"lpv": lambda: LPVController(grid), "pi": lambda: PIController(),
           "manual": lambda: ManualController(ManualProgram((0.0, 1.0), (500.0, 10.0)))}[kind]()
    ctrl = run(law)
    for k in range(3):
        out = ctrl.step(ControlInput(float(k), map_mmhg, ref, K, 200.0, 30.0))
        assert 0.0 <= out.rate_ml_per_h <= 120.0


def test_non_finite_measurement_is_not_integrated() -> None:
    law = PIController(PIGains(2.0, 100.0))
    ctrl = run(law)
    ctrl.step(ControlInput(0.0, 75.0, 80.0))
    before = (law.x_e_mmhg_s, law.u_ml_per_h)
    out = ctrl.step(ControlInput(1.0, math.nan, 80.0))
    assert not out.measurement_valid and out.mode is ControllerMode.FALLBACK
    assert (law.x_e_mmhg_s, law.u_ml_per_h) == before
    assert out.rate_ml_per_h == before[1]


def test_manual_program_and_validation() -> None:
    ctrl = run(ManualController(ManualProgram((0.0, 60.0), (0.0, 30.0))))
    assert ctrl.step(ControlInput(59.0, 70.0, 70.0)).rate_ml_per_h == 0.0
    out = ctrl.step(ControlInput(60.0, 70.0, 70.0))
    assert out.rate_ml_per_h == 30.0 and out.mode is ControllerMode.MANUAL
    with pytest.raises(ControllerConfigError, match="start_s"):
        ManualProgram((10.0, 5.0), (1.0, 2.0))
    with pytest.raises(ControllerConfigError, match="max_rate_ml_per_h"):
        PumpLimits(max_rate_ml_per_h=-1.0)
    with pytest.raises(ControllerConfigError, match="'mpc': not a known law"):
        resolve("mpc")


def test_lpv_uses_scheduled_gain_and_flags_clamping() -> None:
    K_axis = np.array([0.2, 0.8])
    gains = np.zeros((2, 2, 2, 3))
    gains[0, :, :, 0] = -1.0
    gains[1, :, :, 0] = -4.0
    grid = GainGrid(K_axis, np.array([100.0, 400.0]), np.array([0.0, 70.0]), gains)
    ctrl = run(LPVController(grid))
    out = ctrl.step(ControlInput(0.0, 60.0, 70.0, 0.5, 200.0, 30.0))  # y = -10
    assert out.u_a_ml_per_h == pytest.approx(25.0)  # k_x = -2.5 at K = 0.5
    assert not out.scheduling_clamped
    out2 = ctrl.step(ControlInput(1.0, 60.0, 70.0, 1.0, 200.0, 30.0))
    assert out2.scheduling_clamped
