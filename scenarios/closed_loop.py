"""The closed loop: building patient and controller from a scenario, and the one stepping function.

Both the in-process path (:func:`simulate`) and the ROS 2 nodes go through the functions here, in
the same order (docs/architecture.md, "One step"), so the two paths cannot drift apart:

1. :func:`measure` - the patient's measured MAP at ``t_k`` and the scheduling estimate;
2. :func:`control` - the controller's rate for ``[t_k, t_k + h)``;
3. :func:`actuate` - the patient integrates to ``t_{k+1}`` under that rate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lpv_controller_node.control import (
    ControlInput,
    Controller,
    ControllerConfig,
    ControlOutput,
    ManualProgram,
    PIGains,
    PumpLimits,
    make_controller,
)
from lpv_controller_node.gain_grid import DEFAULT_GAIN_GRID_PATH, GainGrid, load_gain_grid
from lpv_controller_node.safety import SafetyConfig, SupervisedController
from map_patient_node.patient import (
    ConstantParameters,
    Measurement,
    Patient,
    PatientCoefficients,
    PatientConfig,
    SchedulingParameters,
    draw_cohort,
    patient_rngs,
    seed_sequence_rngs,
)
from scenarios.faults import FaultInjector
from scenarios.schema import EstimationSpec, Scenario


def patient_coefficients(scenario: Scenario) -> PatientCoefficients:
    """The scenario's patient coefficients (fixed, or drawn for ``cohort_index`` from the seed)."""
    spec = scenario.patient
    if spec.kind == "cohort":
        coefficients, _ = draw_cohort(spec.cohort_index + 1, scenario.seed)[spec.cohort_index]
        return coefficients
    return PatientCoefficients(**spec.coefficients.model_dump())


def patient_config(scenario: Scenario) -> PatientConfig:
    """The :class:`PatientConfig` a scenario describes."""
    spec = scenario.patient
    const = (ConstantParameters(**spec.constant_parameters.model_dump())
             if spec.constant_parameters is not None else None)
    return PatientConfig(
        coefficients=patient_coefficients(scenario),
        baseline_map_mmhg=spec.baseline_map_mmhg,
        T0_s=spec.T0_s,
        T_min_s=spec.T_min_s,
        T_max_s=spec.T_max_s,
        tau_law_rate_unit=spec.tau_law_rate_unit,
        tau_max_s=spec.tau_max_s,
        delay_scale=spec.delay_scale,
        constant_parameters=const,
        noise_intensity_mmhg2_s=scenario.noise.intensity_mmhg2_s,
    )


def noise_rng(scenario: Scenario) -> np.random.Generator:
    """The patient's measurement-noise stream, derived from the scenario seed only.

    Fixed patient: the noise stream of :func:`patient_rngs` (seed). Cohort patient ``i``: the
    noise stream of patient ``i``'s child sequence, so each patient's noise is the same whatever
    the cohort size or the worker that runs it.
    """
    if scenario.patient.kind == "cohort":
        i = scenario.patient.cohort_index
        _, child = draw_cohort(i + 1, scenario.seed)[i]
        return seed_sequence_rngs(child)[1]
    return patient_rngs(scenario.seed)[1]


def build_patient(scenario: Scenario) -> Patient:
    """A fresh patient at ``t = 0`` for ``scenario``."""
    return Patient(patient_config(scenario), noise_rng(scenario))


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


def build_controller(scenario: Scenario, kind: str, gain_grid: GainGrid | None = None) -> Controller:
    """A fresh controller of ``kind`` (``lpv``, ``pi``, ``manual``) configured by ``scenario``.

    Closed-loop laws are wrapped in the safety supervisor (measurement checks, fallback) unless
    ``controller.safety.enabled`` is false; MANUAL is the operator's rate and is not supervised.
    """
    grid = gain_grid
    if kind == "lpv" and grid is None:
        grid = load_gain_grid(gain_grid_path(scenario))
    m = scenario.controller.manual
    law = make_controller(
        kind,
        controller_config(scenario),
        gain_grid=grid,
        pi_gains=pi_gains(scenario),
        manual_program=ManualProgram(tuple(m.start_s), tuple(m.rate_ml_per_h)),
    )
    safety = scenario.controller.safety
    if kind == "manual" or not safety.enabled:
        return law
    return SupervisedController(law, SafetyConfig(**safety.model_dump(exclude={"enabled"})))


def estimate_scheduling(meas: Measurement, estimation: EstimationSpec) -> SchedulingParameters:
    """Scheduling estimate ``rho_hat`` the controller receives (true values by default)."""
    return SchedulingParameters(
        K_mmhg_h_per_ml=meas.K_mmhg_h_per_ml * estimation.K_scale,
        T_s=meas.T_s * estimation.T_scale,
        tau_s=max(meas.tau_s * estimation.tau_scale + estimation.tau_bias_s, 0.0),
    )


@dataclass(frozen=True)
class StepRecord:
    """One row of a run's time series (all at ``t_s``; the rate is held over the next period)."""

    t_s: float
    map_mmhg: float
    map_true_mmhg: float
    reference_mmhg: float
    output_disturbance_mmhg: float
    infusion_ml_per_h: float
    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float
    K_est_mmhg_h_per_ml: float
    T_est_s: float
    tau_est_s: float
    x_e_mmhg_s: float
    u_a_ml_per_h: float
    mode: str
    saturated: int
    scheduling_clamped: int
    map_stamp_s: float
    delivered_ml_per_h: float
    faults: str
    alarms: str

    @staticmethod
    def columns() -> list[str]:
        return list(StepRecord.__dataclass_fields__)

    def row(self) -> list[float | str | int]:
        return list(asdict(self).values())


def measure(patient: Patient, scenario: Scenario, t_s: float
            ) -> tuple[Measurement, SchedulingParameters]:
    """Step part 1 (patient side): measurement at ``t_s`` and the scheduling estimate."""
    meas = patient.measure(scenario.disturbance_at(t_s), scenario.control_period_s)
    return meas, estimate_scheduling(meas, scenario.estimation)


def control(controller: Controller, t_s: float, map_mmhg: float, reference_mmhg: float,
            rho_hat: SchedulingParameters, stamp_s: float | None = None) -> ControlOutput:
    """Step part 2 (controller side): the rate to hold over the next period.

    ``stamp_s`` is the sample's stamp (default ``t_s``); a supervised controller judges it
    against its clock ``t_s``.
    """
    inp = ControlInput(t_s if stamp_s is None else stamp_s, map_mmhg, reference_mmhg,
                       rho_hat.K_mmhg_h_per_ml, rho_hat.T_s, rho_hat.tau_s)
    if isinstance(controller, SupervisedController):
        return controller.step(inp, now_s=t_s)
    return controller.step(inp)


def actuate(patient: Patient, rate_ml_per_h: float, period_s: float) -> None:
    """Step part 3 (patient side): deliver ``rate_ml_per_h`` for one period."""
    patient.advance(rate_ml_per_h, period_s)


def drain_alarms(controller: Controller) -> str:
    """Kinds of the alarms the controller raised since the last call, joined by ``|``."""
    if isinstance(controller, SupervisedController):
        return "|".join(a.kind.value for a in controller.drain_alarms())
    return ""


def make_record(meas: Measurement, rho_hat: SchedulingParameters, reference_mmhg: float,
                out: ControlOutput, *, map_mmhg: float | None = None,
                map_stamp_s: float | None = None, delivered_ml_per_h: float | None = None,
                faults: str = "", alarms: str = "") -> StepRecord:
    """One time-series row; the keyword fields default to the fault-free values."""
    return StepRecord(
        t_s=meas.t_s,
        map_mmhg=meas.map_mmhg if map_mmhg is None else map_mmhg,
        map_true_mmhg=meas.map_true_mmhg,
        reference_mmhg=reference_mmhg,
        output_disturbance_mmhg=meas.output_disturbance_mmhg,
        infusion_ml_per_h=out.rate_ml_per_h,
        K_mmhg_h_per_ml=meas.K_mmhg_h_per_ml,
        T_s=meas.T_s,
        tau_s=meas.tau_s,
        K_est_mmhg_h_per_ml=rho_hat.K_mmhg_h_per_ml,
        T_est_s=rho_hat.T_s,
        tau_est_s=rho_hat.tau_s,
        x_e_mmhg_s=out.x_e_mmhg_s,
        u_a_ml_per_h=out.u_a_ml_per_h,
        mode=out.mode.value,
        saturated=int(out.saturated),
        scheduling_clamped=int(out.scheduling_clamped),
        map_stamp_s=meas.t_s if map_stamp_s is None else map_stamp_s,
        delivered_ml_per_h=out.rate_ml_per_h if delivered_ml_per_h is None else delivered_ml_per_h,
        faults=faults,
        alarms=alarms,
    )


def step(patient: Patient, controller: Controller, scenario: Scenario, k: int,
         faults: FaultInjector | None = None) -> StepRecord:
    """Advance the closed loop by one control period from ``t_k = k h``."""
    h = scenario.control_period_s
    t_s = k * h
    meas, rho_hat = measure(patient, scenario, t_s)
    reference = scenario.reference_at(t_s)
    if faults is None:
        out = control(controller, t_s, meas.map_mmhg, reference, rho_hat)
        actuate(patient, out.rate_ml_per_h, h)
        return make_record(meas, rho_hat, reference, out, alarms=drain_alarms(controller))
    rho_hat = faults.scheduling(t_s, rho_hat)
    stamp_s, map_seen = faults.sensor(t_s, meas.map_mmhg)
    out = control(controller, t_s, map_seen, reference, rho_hat, stamp_s=stamp_s)
    delivered = faults.pump(t_s, out.rate_ml_per_h)
    actuate(patient, delivered, h)
    return make_record(meas, rho_hat, reference, out, map_mmhg=map_seen, map_stamp_s=stamp_s,
                       delivered_ml_per_h=delivered, faults=faults.active_kinds(t_s),
                       alarms=drain_alarms(controller))


@dataclass
class SimulationResult:
    scenario: Scenario
    controller_kind: str
    records: list[StepRecord]
    complete: bool
    reason: str = ""


def simulate(scenario: Scenario, controller_kind: str, *, gain_grid: GainGrid | None = None,
             on_record: Callable[[StepRecord], None] | None = None,
             progress: Callable[[int, int], None] | None = None) -> SimulationResult:
    """Run ``scenario`` in-process with ``controller_kind``.

    ``on_record`` sees every row as it is produced (the result writer streams rows to disk, so an
    interrupted run keeps what it computed); a ``KeyboardInterrupt`` ends the run early and the
    result is marked incomplete.
    """
    patient = build_patient(scenario)
    controller = build_controller(scenario, controller_kind, gain_grid)
    faults = FaultInjector(scenario.faults, scenario.control_period_s) if scenario.faults else None
    records: list[StepRecord] = []
    n = scenario.n_steps
    try:
        for k in range(n):
            rec = step(patient, controller, scenario, k, faults)
            records.append(rec)
            if on_record is not None:
                on_record(rec)
            if progress is not None and (k % 200 == 0 or k == n - 1):
                progress(k + 1, n)
    except KeyboardInterrupt:
        return SimulationResult(scenario, controller_kind, records, False, "interrupted (SIGINT)")
    return SimulationResult(scenario, controller_kind, records, True)

