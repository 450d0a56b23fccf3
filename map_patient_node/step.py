"""The patient side of one closed-loop step, built from a scenario (pure core).

The in-process loop (:mod:`scenarios.engine.closed_loop`) and the patient node call exactly these
functions, in the same order, so the two paths draw the same random numbers and do the same
arithmetic (docs/architecture.md, "One step"):

1. :func:`observe` at ``t_k``: the patient's measurement, the scheduling estimate the controller
   receives, and the sample the monitor delivers (after any injected sensor or scheduling fault);
2. (the controller decides the rate for ``[t_k, t_k + h)``);
3. :func:`deliver`: the rate the pump actually delivers (after any injected pump fault), and the
   patient integrates to ``t_{k+1}``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_interfaces.scenario import OracleErrorSpec, Scenario
from map_interfaces.values import SchedulingParameters
from map_patient_node.coefficients import (
    PatientCoefficients,
    cohort_member,
    patient_rngs,
    seed_sequence_rngs,
)
from map_patient_node.faults import FaultInjector
from map_patient_node.patient import ConstantParameters, Measurement, Patient, PatientConfig


def patient_coefficients(scenario: Scenario) -> PatientCoefficients:
    """The scenario's patient coefficients (fixed, or drawn for ``cohort_index`` from the seed)."""
    spec = scenario.patient
    if spec.kind == "cohort":
        coefficients, _ = cohort_member(scenario.seed, spec.cohort_index)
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
        delay_scale_changes=tuple((c.t_s, c.delay_scale) for c in spec.delay_scale_changes),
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
        _, child = cohort_member(scenario.seed, scenario.patient.cohort_index)
        return seed_sequence_rngs(child)[1]
    return patient_rngs(scenario.seed)[1]


def build_patient(scenario: Scenario) -> Patient:
    """A fresh patient at ``t = 0`` for ``scenario``."""
    return Patient(patient_config(scenario), noise_rng(scenario))


def build_faults(scenario: Scenario, *, skip_process_level: bool = False) -> FaultInjector | None:
    """The injector of the scenario's faults (None when it has none).

    Process-level faults (a killed controller, an intruder) cannot be injected here: the
    injector refuses them with one line (the in-process loop), unless ``skip_process_level``
    (the patient node of a three-process run, whose fault agent injects them).
    """
    faults = [f for f in scenario.faults if not (skip_process_level and f.process_level)]
    return FaultInjector(faults, scenario.control_period_s) if faults else None


def oracle_scheduling(meas: Measurement, error: OracleErrorSpec) -> SchedulingParameters:
    """The oracle's scheduling values ``rho_hat`` (the true ones unless ``error`` distorts them)."""
    return SchedulingParameters(
        K_mmhg_h_per_ml=meas.K_mmhg_h_per_ml * error.K_scale,
        T_s=meas.T_s * error.T_scale,
        tau_s=max(meas.tau_s * error.tau_scale + error.tau_bias_s, 0.0),
    )


@dataclass(frozen=True)
class Observation:
    """What the bedside devices report at ``t_k`` (step part 1).

    ``measurement`` is the patient's (true values, noisy MAP), ``rho_hat`` the scheduling
    estimate the controller receives, ``stamp_s`` and ``map_mmhg`` the sample the monitor
    delivers (a dropped-out monitor re-sends an old sample with its old stamp).
    """

    measurement: Measurement
    rho_hat: SchedulingParameters
    stamp_s: float
    map_mmhg: float


def observe(patient: Patient, scenario: Scenario, t_s: float,
            faults: FaultInjector | None = None) -> Observation:
    """Step part 1 (patient side): measurement, scheduling estimate and delivered sample."""
    meas = patient.measure(scenario.disturbance_at(t_s), scenario.control_period_s)
    rho_hat = oracle_scheduling(meas, scenario.oracle_error)
    if faults is None:
        return Observation(meas, rho_hat, t_s, meas.map_mmhg)
    rho_hat = faults.scheduling(t_s, rho_hat)
    stamp_s, map_seen = faults.sensor(t_s, meas.map_mmhg)
    return Observation(meas, rho_hat, stamp_s, map_seen)


def deliver(patient: Patient, scenario: Scenario, t_s: float, rate_ml_per_h: float,
            faults: FaultInjector | None = None) -> float:
    """Step part 3 (patient side): deliver the rate for one period; return what was delivered."""
    delivered = faults.pump(t_s, rate_ml_per_h) if faults is not None else rate_ml_per_h
    patient.advance(delivered, scenario.control_period_s)
    return delivered
