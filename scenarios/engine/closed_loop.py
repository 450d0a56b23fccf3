"""The in-process closed loop: the one stepping function, the result row, and :func:`simulate`.

One step composes the two sides in the order of docs/architecture.md ("One step"); the ROS 2
nodes call the same side functions in their processes, so the two paths cannot drift apart:

1. :func:`map_patient_node.step.observe` - measurement, scheduling estimate, delivered sample;
   with ``scheduling.source: estimator`` the scheduling estimator then takes the delivered sample
   and the rate delivered over ``[t_{k-1}, t_k)``
   (:meth:`scheduling_estimator.estimator.SchedulingEstimator.update`) and its
   estimate schedules the controller;
2. :func:`lpv_controller_node.step.control` - the controller's rate for ``[t_k, t_k + h)``;
3. :func:`map_patient_node.step.deliver` - the pump delivers it and the patient integrates.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.law import Controller, ControlOutput
from lpv_controller_node.step import build_controller, control, drain_alarms
from map_interfaces.errors import ControlLawError
from map_interfaces.scenario import Scenario
from map_interfaces.stopping import Stopped
from map_interfaces.values import SchedulingEstimate, SchedulingParameters
from map_patient_node.faults import FaultInjector
from map_patient_node.patient import Measurement, Patient
from map_patient_node.step import build_faults, build_patient, deliver, observe
from scheduling_estimator.estimator import SchedulingEstimator, build_estimator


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
    # appended with the scheduling estimator (0 and "oracle" when the oracle schedules)
    K_sd_mmhg_h_per_ml: float = 0.0
    T_sd_s: float = 0.0
    tau_sd_s: float = 0.0
    scheduling_source: str = "oracle"

    @staticmethod
    def columns() -> list[str]:
        return list(StepRecord.__dataclass_fields__)

    def row(self) -> list[float | str | int]:
        return list(asdict(self).values())


def make_record(meas: Measurement, rho_hat: SchedulingParameters, reference_mmhg: float,
                out: ControlOutput, *, map_mmhg: float | None = None,
                map_stamp_s: float | None = None, delivered_ml_per_h: float | None = None,
                faults: str = "", alarms: str = "",
                estimate: SchedulingEstimate | None = None) -> StepRecord:
    """One time-series row; the keyword fields default to the fault-free values.

    With an ``estimate`` (the controller was scheduled on it) the row carries its standard
    deviations and ``scheduling_source`` "estimator".
    """
    sd = (0.0, 0.0, 0.0) if estimate is None else (
        estimate.K_sd_mmhg_h_per_ml, estimate.T_sd_s, estimate.tau_sd_s)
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
        K_sd_mmhg_h_per_ml=sd[0],
        T_sd_s=sd[1],
        tau_sd_s=sd[2],
        scheduling_source="oracle" if estimate is None else "estimator",
    )


def step(patient: Patient, controller: Controller, scenario: Scenario, k: int,
         faults: FaultInjector | None = None, estimator: SchedulingEstimator | None = None,
         delivered_before_ml_per_h: float | None = None) -> StepRecord:
    """Advance the closed loop by one control period from ``t_k = k h``.

    With an ``estimator`` the controller is scheduled on its estimate at ``t_k``, from the
    delivered sample and ``delivered_before_ml_per_h``, the rate delivered over
    ``[t_{k-1}, t_k)`` (the previous row's ``delivered_ml_per_h``; ignored at ``k = 0``).
    """
    t_s = k * scenario.control_period_s
    obs = observe(patient, scenario, t_s, faults)
    rho_hat, estimate = obs.rho_hat, None
    if estimator is not None:
        estimate = estimator.update(t_s, obs.map_mmhg, delivered_before_ml_per_h, obs.stamp_s)
        rho_hat = estimate.scheduling
    reference = scenario.reference_at(t_s)
    out = control(controller, t_s, obs.map_mmhg, reference, rho_hat, stamp_s=obs.stamp_s)
    delivered = deliver(patient, scenario, t_s, out.rate_ml_per_h, faults)
    if faults is None:
        return make_record(obs.measurement, rho_hat, reference, out,
                           alarms=drain_alarms(controller), estimate=estimate)
    return make_record(obs.measurement, rho_hat, reference, out, map_mmhg=obs.map_mmhg,
                       map_stamp_s=obs.stamp_s, delivered_ml_per_h=delivered,
                       faults=faults.active_kinds(t_s), alarms=drain_alarms(controller),
                       estimate=estimate)


@dataclass
class SimulationResult:
    scenario: Scenario
    controller_kind: str
    records: list[StepRecord]
    complete: bool
    reason: str = ""
    exit_code: int = 0  # 128 + signal when a stop signal ended the run


def simulate(scenario: Scenario, controller_kind: str, *, gain_grid: GainGrid | None = None,
             on_record: Callable[[StepRecord], None] | None = None,
             progress: Callable[[int, int], None] | None = None) -> SimulationResult:
    """Run ``scenario`` in-process with ``controller_kind``.

    ``on_record`` sees every row as it is produced (the result writer streams rows to disk, so an
    interrupted run keeps what it computed); a stop signal
    (:class:`map_interfaces.stopping.Stopped`, or a plain ``KeyboardInterrupt``) ends the run
    early and the result is marked incomplete with the signal's name.
    """
    patient = build_patient(scenario)
    controller = build_controller(scenario, controller_kind, gain_grid)
    faults = build_faults(scenario)
    estimator = build_estimator(scenario)
    records: list[StepRecord] = []
    n = scenario.n_steps
    delivered: float | None = None
    try:
        for k in range(n):
            rec = step(patient, controller, scenario, k, faults, estimator, delivered)
            delivered = rec.delivered_ml_per_h
            records.append(rec)
            if on_record is not None:
                on_record(rec)
            if progress is not None and (k % 200 == 0 or k == n - 1):
                progress(k + 1, n)
    except Stopped as stop:
        return SimulationResult(scenario, controller_kind, records, False, stop.reason,
                                stop.exit_code)
    except ControlLawError as exc:
        return SimulationResult(scenario, controller_kind, records, False, str(exc), 1)
    except KeyboardInterrupt:
        return SimulationResult(scenario, controller_kind, records, False, "interrupted (SIGINT)",
                                130)
    return SimulationResult(scenario, controller_kind, records, True)

