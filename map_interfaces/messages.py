"""What each topic carries, as typed values with the message keys as constants (no rclpy).

:mod:`map_interfaces.wire` has one ``encode_*`` / ``decode_*`` pair per topic that maps these
values to and from standard common_interfaces messages; no reader spells a key as a literal.
JointState topics use ``name`` / ``position`` as a named float vector; DiagnosticArray topics use
one status whose ``values`` are the key/value pairs below, floats written with ``repr`` (exact).
"""

from __future__ import annotations

from dataclasses import dataclass

# --- JointState names (unit-suffixed, so ``echo`` output is self-describing) ------------------
STEP_NAMES = ("reference_mmhg", "output_disturbance_mmhg", "step_index")
SCHEDULING_NAMES = ("K_mmhg_h_per_ml", "T_s", "tau_s")
#: ``scheduling/estimate``: every field of :class:`map_interfaces.values.SchedulingEstimate` but
#: ``rejection`` (which travels in ``header.frame_id``); flags as 0.0 / 1.0.
ESTIMATE_NAMES = ("t_s", "K_mmhg_h_per_ml", "T_s", "tau_s", "K_sd_mmhg_h_per_ml", "T_sd_s",
                  "tau_sd_s", "K_T_cov_mmhg_h_per_ml_s", "bias_mmhg", "bias_sd_mmhg",
                  "K_clamped", "T_clamped", "tau_clamped", "accepted", "excitation",
                  "disturbance_probability", "infusion_started")
ESTIMATE_FLAGS = ("K_clamped", "T_clamped", "tau_clamped", "accepted", "infusion_started")
TRUTH_NAMES = ("t_s", "map_true_mmhg", "output_disturbance_mmhg", "K_mmhg_h_per_ml", "T_s", "tau_s")
INFUSION_NAMES = ("infusion_rate_ml_per_h",)
COMMAND_TIMEOUT_NAMES = ("step_index",)

#: ``header.frame_id`` of a MAP sample the simulated monitor re-sends (sensor_dropout): the old
#: sample keeps its acquisition stamp; the lockstep step it was delivered at follows the prefix.
RESENT_PREFIX = "resent_at_ns:"

#: Readiness / final states on the ``*/info`` topics.
STATE_WAITING_FOR_PEERS = "waiting for peers"
STATE_READY = "ready"
STATE_WAITING = "waiting"
FINAL_STATES = ("complete", "incomplete", "failed")


@dataclass(frozen=True)
class StepCommand:
    """``scenario/step``: the runner's inputs of step ``step_index`` (stamped ``t_k``)."""

    reference_mmhg: float
    output_disturbance_mmhg: float
    step_index: int


@dataclass(frozen=True)
class MapSample:
    """``map``: a MAP sample [mmHg] acquired at ``stamp_ns``, delivered at step ``delivery_ns``."""

    stamp_ns: int
    delivery_ns: int
    map_mmhg: float


@dataclass(frozen=True)
class Truth:
    """``patient/truth``: the patient's true state at the step (for the recorder only)."""

    t_s: float
    map_true_mmhg: float
    output_disturbance_mmhg: float
    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float


@dataclass(frozen=True)
class InfusionCommand:
    """``infusion_rate``: the pump command for ``[t_k, t_k + h)`` and its commander token."""

    rate_ml_per_h: float
    token: str


# --- controller/status ---------------------------------------------------------------------
@dataclass(frozen=True)
class ControllerStatus:
    """``controller/status``: what the controller decided at the step (keys = field names)."""

    mode: str
    rate_ml_per_h: float
    u_a_ml_per_h: float
    x_e_mmhg_s: float
    saturated: bool
    scheduling_clamped: bool
    measurement_valid: bool
    alarms: str
    controller: str
    #: Malformed messages this node received so far, ``topic=count`` joined by ``|``
    #: (:func:`map_interfaces.wire.counts_text`); None (the key left out) = none.
    malformed: str | None = None


@dataclass(frozen=True)
class ModeEvent:
    """``controller/mode``: one mode transition with its reason."""

    mode: str
    reason: str
    t_s: float
    previous: str
    controller: str


OPERATOR_KEYS = ("manual", "auto", "stop")


@dataclass(frozen=True)
class OperatorRequest:
    """``controller/operator``: ``key`` manual (``value`` = rate in ml/h), auto or stop."""

    key: str
    value: str = ""


@dataclass(frozen=True)
class PumpStatus:
    """``pump/status``: what the pump did over the step (NaN commanded = no valid command)."""

    state: str
    commanded_ml_per_h: float
    rate_ml_per_h: float
    delivered_ml_per_h: float
    alarms: str
    faults: str
    stale_commands: int
    intruder_messages: int
    malformed: str | None = None  # as ControllerStatus.malformed, for the patient node


@dataclass(frozen=True)
class AlarmEvent:
    """``alarms``: one alarm; the status name is the kind, its level the priority."""

    kind: str
    priority: str
    t_s: float
    source: str
    message: str


# --- */info (latched readiness, configuration and final state) -----------------------------
@dataclass(frozen=True)
class PatientInfo:
    state: str
    scenario_name: str
    seed: int
    control_period_s: float
    n_steps_done: int
    commander_token: str
    scenario_json: str


@dataclass(frozen=True)
class ControllerInfo:
    state: str
    controller: str
    scenario_name: str
    control_period_s: float
    n_steps_done: int
    commander_token: str
    scenario_json: str


@dataclass(frozen=True)
class EstimatorInfo:
    state: str
    scenario_name: str
    control_period_s: float
    n_steps_done: int
    scenario_json: str


@dataclass(frozen=True)
class RunnerInfo:
    state: str
    scenario_name: str
    reason: str = ""
    n_steps_done: int = -1  # -1: not reported (while waiting)
