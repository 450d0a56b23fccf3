"""The controller side of one closed-loop step, built from a scenario (pure core).

:func:`build_controller` makes the law a scenario asks for (wrapped in the safety supervisor);
:func:`control` is step part 2 of docs/architecture.md, called in the same way by the in-process
loop (:mod:`scenarios.engine.closed_loop`) and by the controller node.
"""

from __future__ import annotations

from pathlib import Path

from lpv_controller_node.control import (
    LPVController,
    ManualController,
    ManualProgram,
    PIController,
    PIGains,
)
from lpv_controller_node.gain_grid import DEFAULT_GAIN_GRID_PATH, GainGrid, load_gain_grid
from lpv_controller_node.law import (
    ControlInput,
    Controller,
    ControllerConfig,
    ControlOutput,
    LawRunner,
    PumpLimits,
)
from lpv_controller_node.registry import build_user_law, params_for
from lpv_controller_node.safety import SafetyConfig, SupervisedController
from map_interfaces.scenario import Scenario
from map_interfaces.values import ControllerMode, SchedulingParameters


def controller_config(scenario: Scenario) -> ControllerConfig:
    c = scenario.controller
    return ControllerConfig(
        sample_period_s=scenario.control_period_s,
        baseline_map_mmhg=scenario.patient.baseline_map_mmhg,
        limits=PumpLimits(max_rate_ml_per_h=c.limits.max_rate_ml_per_h,
                          max_slew_ml_per_h_per_s=c.limits.max_slew_ml_per_h_per_s),
        anti_windup=c.anti_windup,
    )


def gain_grid_path(scenario: Scenario) -> Path:
    """The gain-grid file a scenario's LPV controller uses (the shipped grid by default)."""
    return Path(scenario.controller.gain_grid) if scenario.controller.gain_grid else DEFAULT_GAIN_GRID_PATH


def pi_gains(scenario: Scenario) -> PIGains:
    p = scenario.controller.pi
    if p.kp_ml_per_h_per_mmhg is not None and p.ti_s is not None:
        return PIGains(p.kp_ml_per_h_per_mmhg, p.ti_s)
    return PIGains.simc(p.simc_K_mmhg_h_per_ml, p.simc_T_s, p.simc_tau_s, p.simc_tau_c_s)


def build_law(scenario: Scenario, spec: str, gain_grid: GainGrid | None = None) -> object:
    """The control law ``spec`` names (lpv_controller_node.registry), configured by ``scenario``.

    ``lpv``, ``pi`` and ``manual`` take their settings from the scenario's own sections
    (``controller.gain_grid``, ``controller.pi``, ``controller.manual``); every other law is
    ``Class(config, **controller.law_params[spec])``.
    """
    config = controller_config(scenario)
    if spec == "lpv":
        return LPVController(gain_grid or load_gain_grid(gain_grid_path(scenario)), config)
    if spec == "pi":
        return PIController(pi_gains(scenario), config)
    if spec == "manual":
        m = scenario.controller.manual
        return ManualController(ManualProgram(tuple(m.start_s), tuple(m.rate_ml_per_h)), config)
    return build_user_law(spec, config, params_for(spec, scenario.controller.law_params))


def build_controller(scenario: Scenario, spec: str, gain_grid: GainGrid | None = None) -> Controller:
    """A fresh controller running the law ``spec``, configured by ``scenario``.

    Closed-loop laws are wrapped in the safety supervisor (measurement checks, fallback) unless
    ``controller.safety.enabled`` is false; MANUAL is the operator's rate and is not supervised.
    """
    law = build_law(scenario, spec, gain_grid)
    config = controller_config(scenario)
    if spec == "manual":
        return LawRunner(law, config, mode=ControllerMode.MANUAL, guard_non_finite=False)
    runner = LawRunner(law, config)
    safety = scenario.controller.safety
    if not safety.enabled:
        return runner
    return SupervisedController(runner, SafetyConfig(**safety.model_dump(exclude={"enabled"})))


def control(controller: Controller, t_s: float, map_mmhg: float, reference_mmhg: float,
            rho_hat: SchedulingParameters, stamp_s: float | None = None) -> ControlOutput:
    """Step part 2 (controller side): the rate to hold over the next period.

    ``stamp_s`` is the sample's stamp (default ``t_s``); a supervised controller judges it
    against its clock ``t_s``.
    """
    inp = ControlInput(t_s if stamp_s is None else stamp_s, map_mmhg, reference_mmhg,
                       rho_hat.K_mmhg_h_per_ml, rho_hat.T_s, rho_hat.tau_s,
                       rho_hat.K_sd_mmhg_h_per_ml, rho_hat.T_sd_s, rho_hat.tau_sd_s)
    if isinstance(controller, SupervisedController):
        return controller.step(inp, now_s=t_s)
    return controller.step(inp)


def drain_alarms(controller: Controller) -> str:
    """Kinds of the alarms the controller raised since the last call, joined by ``|``."""
    if isinstance(controller, SupervisedController):
        return "|".join(a.kind.value for a in controller.drain_alarms())
    return ""
