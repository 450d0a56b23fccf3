"""Value types and vocabularies shared across packages and processes (no behaviour).

Modes, alarm kinds and priorities are published on topics (``controller/mode``, ``alarms``,
``pump/status``) and judged by the studies, so they are defined once here, as Enums whose values
are the strings on the wire.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple


@dataclass(frozen=True)
class SchedulingParameters:
    """Scheduling parameters rho = [K, T, tau] of the plant (22): true values or an estimate.

    ``K_mmhg_h_per_ml`` drug sensitivity [mmHg h/ml], ``T_s`` lag [s], ``tau_s`` delay [s];
    ``*_sd_*`` their standard deviations when they are an estimate (0: taken as exact, as the
    oracle's are).
    """

    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float
    K_sd_mmhg_h_per_ml: float = 0.0
    T_sd_s: float = 0.0
    tau_sd_s: float = 0.0


class SchedulingEstimate(NamedTuple):
    """The scheduling estimator's output after the sample at ``t_s`` (``scheduling/estimate``).

    ``K_mmhg_h_per_ml`` [mmHg h/ml], ``T_s`` [s], ``tau_s`` [s] are projected onto the
    configured box (what the controller is scheduled on); ``*_clamped`` say the projection moved
    them. ``*_sd_*`` are the standard deviations of the unprojected posterior,
    ``K_T_cov_mmhg_h_per_ml_s`` the K-T covariance; ``bias_mmhg`` the estimated output
    disturbance with ``bias_sd_mmhg``. ``accepted``: the sample updated the filter, else
    ``rejection`` says why ('non_finite', 'implausible', 'stale', 'frozen' or 'gated').
    ``excitation`` in [0, 1]; ``disturbance_probability`` of the disturbance mode (1 while it
    holds); ``infusion_started`` once a delivered rate reached the infusion threshold.

    (A NamedTuple: it is built every period, and a frozen dataclass costs microseconds more.)
    """

    t_s: float
    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float
    K_sd_mmhg_h_per_ml: float
    T_sd_s: float
    tau_sd_s: float
    K_T_cov_mmhg_h_per_ml_s: float
    bias_mmhg: float
    bias_sd_mmhg: float
    K_clamped: bool
    T_clamped: bool
    tau_clamped: bool
    accepted: bool
    rejection: str
    excitation: float
    disturbance_probability: float
    infusion_started: bool

    @property
    def clamped(self) -> bool:
        """Any of K, T, tau was projected onto the box."""
        return self.K_clamped or self.T_clamped or self.tau_clamped

    @property
    def scheduling(self) -> SchedulingParameters:
        """The (projected) estimate and its sd as the controller's scheduling parameters."""
        return SchedulingParameters(self.K_mmhg_h_per_ml, self.T_s, self.tau_s,
                                    self.K_sd_mmhg_h_per_ml, self.T_sd_s, self.tau_sd_s)


#: Rejection reasons of :class:`SchedulingEstimate` ('' = accepted), by code.
ESTIMATE_REJECTIONS = ("", "non_finite", "implausible", "stale", "frozen", "gated")


class ControllerMode(Enum):
    """Operating mode of a controller (IEC 60601-1-10 style closed-loop modes)."""

    AUTO = "auto"
    FALLBACK = "fallback"
    MANUAL = "manual"
    STOPPED = "stopped"


class AlarmPriority(Enum):
    LOW = "low"
    MEDIUM = "medium"
    HIGH = "high"


class AlarmKind(Enum):
    """Alarms of the controller's safety supervisor (lpv_controller_node.safety)."""

    NON_FINITE_MEASUREMENT = "non_finite_measurement"
    IMPLAUSIBLE_MEASUREMENT = "implausible_measurement"
    STAMP_OUT_OF_ORDER = "stamp_out_of_order"
    STAMP_DUPLICATED = "stamp_duplicated"
    STAMP_IN_FUTURE = "stamp_in_future"
    SPIKE = "spike"
    FROZEN_SIGNAL = "frozen_signal"
    STALE_MEASUREMENT = "stale_measurement"
    SCHEDULING_OUT_OF_BOX = "scheduling_out_of_box"
    FALLBACK_SAFE_RATE = "fallback_safe_rate"
    RECOVERED = "recovered"
    CONTROLLER_RESYNC = "controller_resync"  # a (re)started controller node joined a run


class PumpAlarmKind(Enum):
    """Alarms of the infusion pump's own policy (map_patient_node.pump)."""

    PUMP_LIMIT = "pump_limit"
    INVALID_COMMAND = "invalid_command"
    STALE_COMMAND = "stale_command"
    PUMP_WATCHDOG = "pump_watchdog"
    COMMAND_RESUMED = "command_resumed"
    INTRUDER_PUBLISHER = "intruder_publisher"


class BedAlarmKind(Enum):
    """Alarms of the graph guard every bed node runs (map_interfaces.graph_guard)."""

    SECOND_BED = "second_bed"  # a second node with a bed node's name in the namespace
    FOREIGN_PUBLISHER = "foreign_publisher"  # a node outside the bed publishes its control plane
    MALFORMED_MESSAGE = "malformed_message"  # a message no node of the bed could have sent


ALARM_PRIORITY: dict[AlarmKind | PumpAlarmKind | BedAlarmKind, AlarmPriority] = {
    AlarmKind.NON_FINITE_MEASUREMENT: AlarmPriority.MEDIUM,
    AlarmKind.IMPLAUSIBLE_MEASUREMENT: AlarmPriority.MEDIUM,
    AlarmKind.STAMP_OUT_OF_ORDER: AlarmPriority.LOW,
    AlarmKind.STAMP_DUPLICATED: AlarmPriority.LOW,
    AlarmKind.STAMP_IN_FUTURE: AlarmPriority.LOW,
    AlarmKind.SPIKE: AlarmPriority.LOW,
    AlarmKind.FROZEN_SIGNAL: AlarmPriority.HIGH,
    AlarmKind.STALE_MEASUREMENT: AlarmPriority.HIGH,
    AlarmKind.SCHEDULING_OUT_OF_BOX: AlarmPriority.LOW,
    AlarmKind.FALLBACK_SAFE_RATE: AlarmPriority.HIGH,
    AlarmKind.RECOVERED: AlarmPriority.LOW,
    AlarmKind.CONTROLLER_RESYNC: AlarmPriority.LOW,
    PumpAlarmKind.PUMP_LIMIT: AlarmPriority.MEDIUM,
    PumpAlarmKind.INVALID_COMMAND: AlarmPriority.MEDIUM,
    PumpAlarmKind.STALE_COMMAND: AlarmPriority.LOW,
    PumpAlarmKind.PUMP_WATCHDOG: AlarmPriority.HIGH,
    PumpAlarmKind.COMMAND_RESUMED: AlarmPriority.LOW,
    PumpAlarmKind.INTRUDER_PUBLISHER: AlarmPriority.HIGH,
    BedAlarmKind.SECOND_BED: AlarmPriority.HIGH,
    BedAlarmKind.FOREIGN_PUBLISHER: AlarmPriority.HIGH,
    BedAlarmKind.MALFORMED_MESSAGE: AlarmPriority.MEDIUM,
}

#: Alarms that are not about the controller's MAP sample: a step that raised only these did not
#: reject its sample (used to check that rejected samples are never integrated).
NOT_SAMPLE_REJECTIONS: frozenset[str] = frozenset(
    {AlarmKind.SCHEDULING_OUT_OF_BOX.value, AlarmKind.FALLBACK_SAFE_RATE.value,
     AlarmKind.RECOVERED.value, AlarmKind.CONTROLLER_RESYNC.value,
     *(k.value for k in PumpAlarmKind), *(k.value for k in BedAlarmKind)})


class PumpState(Enum):
    NOT_STARTED = "not_started"
    COMMANDED = "commanded"
    HOLD = "hold"
    WATCHDOG = "watchdog"
    INTRUDER = "intruder"


#: ``mode`` of a result row whose step went on without a controller answer (command timeout).
NO_COMMAND = "no_command"
#: ``mode`` of a result row commanded by an outside controller (its own modes are unknown).
EXTERNAL = "external"
