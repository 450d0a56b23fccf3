"""The scenario file format (YAML): schema, validation with field-named errors, profiles.

A scenario fixes everything a run needs: duration, control period, seed, the patient (fixed
coefficients or a cohort draw), the reference MAP profile, output disturbances, measurement noise,
the oracle's scheduling error, faults, the pump's policy and the controller settings. Every process
reads it (each node takes ``scenario_file``), so it belongs to the contract. Reference and
disturbance shapes are **defaults** of this project: the paper gives no numbers for them
(DESIGN.md section 7).

This is the one place a default is written: the core configuration dataclasses
(``PatientConfig``, ``SafetyConfig``, ``PumpPolicy``) take their defaults from the specs here.
Shipped scenarios (``scenarios/*.yaml``, ``scenarios/faults/*.yaml``) are found by name through
:func:`shipped_scenario_dirs`, a data lookup that imports nothing above this package.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from map_interfaces.bounds import BASELINE_MAP_MMHG, MAX_RATE_ML_PER_H, T0_S, T_MAX_S, T_MIN_S, TAU_MAX_S
from map_interfaces.errors import EstimatorConfigError, ScenarioError
from map_interfaces.estimation import EstimatorConfig
from map_interfaces.paper import TABLE_I_NOMINAL

SCHEMA_VERSION = 1
#: Sections renamed since schema 1 shipped: old name -> new name (the old one is still read).
RENAMED_SECTIONS = {"estimation": "oracle_error"}


def shipped_scenario_dirs() -> tuple[Path, ...]:
    """Folders of the shipped scenarios: the ``scenarios`` package's data (not imported)."""
    spec = importlib.util.find_spec("scenarios")
    if spec is None or not spec.submodule_search_locations:
        return ()
    root = Path(next(iter(spec.submodule_search_locations)))
    return (root, root / "faults")

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CoefficientsSpec(_Model):
    """Table I coefficients of one patient (paper eq. (24a-c)); default the Table I midpoints."""

    a_k_s: Positive = TABLE_I_NOMINAL["a_k_s"]
    k0_mmhg_h_per_ml: Positive = TABLE_I_NOMINAL["k0_mmhg_h_per_ml"]
    k1_h_per_ml: NonNeg = TABLE_I_NOMINAL["k1_h_per_ml"]
    b_T_h_per_ml: NonNeg = TABLE_I_NOMINAL["b_T_h_per_ml"]
    a_tau1_s: Positive = TABLE_I_NOMINAL["a_tau1_s"]
    a_tau2_s2: Positive = TABLE_I_NOMINAL["a_tau2_s2"]
    b_tau1_s: NonNeg = TABLE_I_NOMINAL["b_tau1_s"]


class ConstantParametersSpec(_Model):
    K_mmhg_h_per_ml: Positive
    T_s: Positive
    tau_s: NonNeg


class DelayScaleChange(_Model):
    """From the first control period that starts at or after ``t_s`` the delay scale is
    ``delay_scale`` (a delay jump: a test of the scheduling estimator, not a paper case)."""

    t_s: NonNeg
    delay_scale: Positive


class PatientSpec(_Model):
    """The virtual patient: fixed coefficients, or patient ``cohort_index`` of the seeded cohort."""

    kind: Literal["fixed", "cohort"] = "fixed"
    coefficients: CoefficientsSpec = CoefficientsSpec()
    cohort_index: Annotated[int, Field(ge=0)] = 0
    baseline_map_mmhg: Annotated[float, Field(gt=0, le=200, allow_inf_nan=False)] = \
        BASELINE_MAP_MMHG
    T0_s: NonNeg = T0_S  # **default** offset of the T law (24b); 0 is the printed law
    T_min_s: Positive = T_MIN_S
    T_max_s: Positive = T_MAX_S
    tau_law_rate_unit: Literal["ml_per_s", "ml_per_h"] = "ml_per_s"  # **default** unit in (24c)
    tau_max_s: NonNeg | None = TAU_MAX_S  # **default** saturation of tau
    delay_scale: Positive = 1.0
    delay_scale_changes: list[DelayScaleChange] = []
    constant_parameters: ConstantParametersSpec | None = None

    @field_validator("delay_scale_changes")
    @classmethod
    def _changes_ordered(cls, changes: list[DelayScaleChange]) -> list[DelayScaleChange]:
        for i in range(1, len(changes)):
            if changes[i].t_s <= changes[i - 1].t_s:
                raise ValueError(f"times must be strictly increasing: change {i} has t_s = "
                                 f"{changes[i].t_s} after t_s = {changes[i - 1].t_s}")
        return changes


class ReferencePoint(_Model):
    t_s: NonNeg
    map_mmhg: Annotated[float, Field(gt=0, le=200, allow_inf_nan=False)]


class Disturbance(_Model):
    """One output-disturbance component ``d_o(t)`` [mmHg]; components add.

    Shapes: ``step`` (A from ``start_s``), ``ramp`` (0 to A over ``rise_s``, then held),
    ``pulse`` (trapezoid: up over ``rise_s``, held ``hold_s``, back to 0 over ``fall_s``),
    ``exponential`` (A (1 - exp(-(t - start)/rise_s)), then decays with ``fall_s`` after ``hold_s``).
    """

    label: str = ""
    shape: Literal["step", "ramp", "pulse", "exponential"]
    start_s: NonNeg
    amplitude_mmhg: Finite
    rise_s: Positive = 1.0
    hold_s: NonNeg = 1.0e9
    fall_s: Positive = 1.0

    def value_at(self, t_s: float) -> float:
        dt = t_s - self.start_s
        if dt < 0:
            return 0.0
        a = self.amplitude_mmhg
        if self.shape == "step":
            return a
        if self.shape == "ramp":
            return a * min(dt / self.rise_s, 1.0)
        if self.shape == "pulse":
            if dt < self.rise_s:
                return a * dt / self.rise_s
            dt -= self.rise_s
            if dt < self.hold_s:
                return a
            dt -= self.hold_s
            return a * max(1.0 - dt / self.fall_s, 0.0)
        # exponential rise, optional exponential decay after the hold
        if dt <= self.hold_s:
            return a * (1.0 - math.exp(-dt / self.rise_s))
        peak = a * (1.0 - math.exp(-self.hold_s / self.rise_s))
        return peak * math.exp(-(dt - self.hold_s) / self.fall_s)


class NoiseSpec(_Model):
    """Band-limited white measurement noise: ``sigma = sqrt(intensity / sample period)``."""

    intensity_mmhg2_s: NonNeg = 0.0


class OracleErrorSpec(_Model):
    """A deliberate error of the oracle's scheduling values: ``rho_hat = scale * rho + bias``.

    The oracle (``scheduling.source: oracle``) tells the controller the patient's true K, T and
    tau; this section distorts them (``paper_delay_underestimate``: ``tau_scale: 0.5``). It does
    not configure the scheduling estimator (that is ``scheduling.estimator``).
    """

    K_scale: Positive = 1.0
    T_scale: Positive = 1.0
    tau_scale: NonNeg = 1.0
    tau_bias_s: Finite = 0.0


class SchedulingSpec(_Model):
    """Where the controller's scheduling parameters come from.

    ``oracle`` (default): the patient's true values with the ``oracle_error`` and any
    ``scheduling_bias`` fault (the paper's assumption). ``estimator``: the scheduling estimator
    (scheduling_estimator) fed with the measured MAP and the delivered rate only; the
    ``oracle_error`` and scheduling faults then act on the patient's ``scheduling`` topic
    only. ``estimator`` overrides fields of :class:`map_interfaces.estimation.EstimatorConfig`
    (validated here, errors name the field).
    """

    source: Literal["oracle", "estimator"] = "oracle"
    estimator: dict[str, Any] = {}

    @field_validator("estimator")
    @classmethod
    def _known_settings(cls, overrides: dict[str, Any]) -> dict[str, Any]:
        try:
            EstimatorConfig.from_overrides(1.0, 70.0, overrides)
        except EstimatorConfigError as exc:
            raise ValueError(str(exc)) from None
        return overrides


FAULT_KINDS = ("sensor_dropout", "frozen_value", "spike", "nan_burst", "transducer_offset",
               "pump_occlusion", "scheduling_bias")
#: Faults about processes: only the three-process run (scenarios.ros.harness) can inject them.
PROCESS_FAULT_KINDS = ("controller_restart", "intruder_publisher")


class FaultSpec(_Model):
    """One injected fault, active over ``[start_s, start_s + duration_s)``.

    - ``sensor_dropout``: the monitor delivers no new sample (it re-sends the last one, old stamp);
    - ``frozen_value``: the monitor keeps delivering the value it had at the fault start;
    - ``spike``: an artifact of ``spike_mmhg`` on one sample every ``spike_interval_s``;
    - ``nan_burst``: the monitor delivers NaN;
    - ``transducer_offset``: ``offset_mmhg`` added to every sample (transducer height error);
    - ``pump_occlusion``: the pump delivers ``delivered_fraction`` of the commanded rate;
    - ``scheduling_bias``: the scheduling estimate is off by ``tau_bias_s`` and ``K_scale``;
    - ``controller_restart`` (process level): the controller process is killed (SIGKILL) at
      ``start_s`` and started again once the run reaches ``start_s + duration_s``;
    - ``intruder_publisher`` (process level): a fourth process publishes
      ``intruder_rate_ml_per_h`` on the pump's command topic from ``start_s`` on.
    """

    kind: Literal["sensor_dropout", "frozen_value", "spike", "nan_burst", "transducer_offset",
                  "pump_occlusion", "scheduling_bias", "controller_restart",
                  "intruder_publisher"]
    start_s: NonNeg
    duration_s: Positive = 1.0e9
    label: str = ""
    offset_mmhg: Finite = 0.0
    spike_mmhg: Finite = 80.0
    spike_interval_s: Positive = 60.0
    delivered_fraction: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0
    tau_bias_s: Finite = 0.0
    K_scale: Positive = 1.0
    intruder_rate_ml_per_h: NonNeg = 120.0

    @property
    def process_level(self) -> bool:
        """True for faults only a multi-process run can inject (see PROCESS_FAULT_KINDS)."""
        return self.kind in PROCESS_FAULT_KINDS

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


class ExpectSpec(_Model):
    """Pass criteria of a fault scenario, judged from the run's series (scenarios.studies.fault_table).

    Times are measured from the start of the first fault (detection, fallback) or from the end
    of the last fault (recovery).
    """

    behaviour: Annotated[str, Field(min_length=1)]
    alarms: list[str] = []
    no_alarms: bool = False
    absent_alarms: list[str] = []  # alarms that must not be raised (false alarms)
    detect_within_s: Positive | None = None
    fallback_within_s: Positive | None = None
    no_fallback: bool = False
    recovers_within_s: Positive | None = None
    map_true_min_mmhg: Finite | None = None
    map_true_max_mmhg: Finite | None = None
    max_resync_jump_ml_per_h: Positive | None = None  # rate step at a controller (re)start
    delivered_equals_commanded: bool = False  # the pump applied exactly the controller's rate
    # the pump delivered exactly this rate from detection until the (last) fault ends
    delivered_after_detect_ml_per_h: NonNeg | None = None
    # while the controller was silent (no_command rows) the pump held its last delivered rate
    delivered_holds_last_command: bool = False
    ros_only: bool = False  # judged on a three-process run only (process-level faults)


class LimitsSpec(_Model):
    max_rate_ml_per_h: Positive = MAX_RATE_ML_PER_H
    max_slew_ml_per_h_per_s: Positive | None = None


class PISpec(_Model):
    """PI gains; when ``kp``/``ti`` are absent, SIMC tuning on the given plant."""

    kp_ml_per_h_per_mmhg: Positive | None = None
    ti_s: Positive | None = None
    simc_K_mmhg_h_per_ml: Positive = 0.5
    simc_T_s: Positive = 250.0
    simc_tau_s: Positive = 35.0
    simc_tau_c_s: Positive | None = None

    @model_validator(mode="after")
    def _both_or_none(self) -> PISpec:
        if (self.kp_ml_per_h_per_mmhg is None) != (self.ti_s is None):
            raise ValueError("give both kp_ml_per_h_per_mmhg and ti_s, or neither (SIMC)")
        return self


class ManualSpec(_Model):
    start_s: list[NonNeg] = [0.0]
    rate_ml_per_h: list[NonNeg] = [0.0]

    @model_validator(mode="after")
    def _shape(self) -> ManualSpec:
        if len(self.start_s) != len(self.rate_ml_per_h) or not self.start_s:
            raise ValueError("start_s and rate_ml_per_h must be non-empty lists of equal length")
        if any(b <= a for a, b in zip(self.start_s, self.start_s[1:], strict=False)):
            raise ValueError(f"start_s must be strictly increasing, got {self.start_s}")
        return self


class SafetySpec(_Model):
    """Measurement checks and fallback policy (lpv_controller_node.safety; docs/safety.md).

    **Defaults**: plausible MAP 20-200 mmHg, spikes above 10 mmHg/s (3 samples confirm a new
    level), frozen after 30 equal samples while infusing, stale after 5 s; fallback holds the
    rate capped at 60 ml/h for 120 s, then 20 ml/h; AUTO again after 10 valid samples.
    """

    enabled: bool = True
    plausible_min_mmhg: NonNeg = 20.0
    plausible_max_mmhg: Positive = 200.0
    max_rate_mmhg_per_s: Positive = 10.0
    spike_confirm_samples: Annotated[int, Field(ge=1)] = 3
    frozen_samples: Annotated[int, Field(ge=2)] = 30
    stale_after_s: Positive = 5.0
    hold_cap_ml_per_h: NonNeg = 60.0
    hold_time_s: NonNeg = 120.0
    safe_rate_ml_per_h: NonNeg = 20.0
    recovery_samples: Annotated[int, Field(ge=1)] = 10


class PumpSpec(_Model):
    """The pump's own policy (the patient node stands in for the pump; map_patient_node.pump).

    Not used by the in-process loop, whose pump is ideal apart from injected faults.
    **Defaults**: u_max (:data:`map_interfaces.bounds.MAX_RATE_ML_PER_H`), watchdog after 5 s of
    silence, then the safe rate of 20 ml/h.
    """

    max_rate_ml_per_h: Positive = MAX_RATE_ML_PER_H
    watchdog_s: Positive = 5.0
    watchdog_action: Literal["safe_rate", "hold", "stop"] = "safe_rate"
    safe_rate_ml_per_h: NonNeg = 20.0
    intruder_action: Literal["ignore", "safe_rate", "stop"] = "ignore"


class ControllerSpec(_Model):
    limits: LimitsSpec = LimitsSpec()
    safety: SafetySpec = SafetySpec()
    anti_windup: bool = True
    gain_grid: str | None = None  # path; None = shipped default grid
    pi: PISpec = PISpec()
    manual: ManualSpec = ManualSpec()
    #: Parameters of each law constructed as ``Class(config, **params)`` (every law but lpv, pi
    #: and manual), keyed by its controller spec: ``{"smith-pi": {"lambda_s": 60.0}}``.
    law_params: dict[str, dict[str, Any]] = {}


class Scenario(_Model):
    """A validated scenario (see the module docstring and ``scenarios/*.yaml``)."""

    schema_version: Literal[1] = 1
    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    duration_s: Positive
    control_period_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 1.0
    seed: Annotated[int, Field(ge=0)] = 0
    patient: PatientSpec = PatientSpec()
    reference: list[ReferencePoint] = Field(min_length=1)
    disturbances: list[Disturbance] = []
    noise: NoiseSpec = NoiseSpec()
    oracle_error: OracleErrorSpec = OracleErrorSpec()
    scheduling: SchedulingSpec = SchedulingSpec()
    #: Control laws to run (lpv_controller_node.registry): built-in names, registered names,
    #: ``package.module:ClassName`` or ``path/to/file.py:ClassName``.
    controllers: list[Annotated[str, Field(min_length=1)]] = Field(default=["lpv", "pi"],
                                                                   min_length=1)
    controller: ControllerSpec = ControllerSpec()
    faults: list[FaultSpec] = []
    expect: ExpectSpec | None = None
    pump: PumpSpec = PumpSpec()
    target_band_mmhg: Positive = 5.0
    hypotension_threshold_mmhg: Positive = 65.0

    @model_validator(mode="before")
    @classmethod
    def _renamed_sections(cls, data: Any) -> Any:
        """Accept the old name of a renamed section, with a one-line deprecation message."""
        if isinstance(data, dict):
            for old, new in RENAMED_SECTIONS.items():
                if old not in data:
                    continue
                if new in data:
                    raise ValueError(f"'{old}' is the deprecated name of '{new}': give only "
                                     f"'{new}'")
                warnings.warn(f"scenario field '{old}' is deprecated: rename it to '{new}' "
                              "(same fields)", FutureWarning, stacklevel=2)
                data = {(new if k == old else k): v for k, v in data.items()}
        return data

    @field_validator("reference")
    @classmethod
    def _reference_ordered(cls, points: list[ReferencePoint]) -> list[ReferencePoint]:
        if points[0].t_s != 0:
            raise ValueError(f"the first point must be at t_s = 0, got t_s = {points[0].t_s}")
        for i in range(1, len(points)):
            if points[i].t_s <= points[i - 1].t_s:
                raise ValueError(
                    f"times must be strictly increasing: point {i} has t_s = {points[i].t_s} "
                    f"after t_s = {points[i - 1].t_s}"
                )
        return points

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        steps = self.duration_s / self.control_period_s
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(
                f"duration_s ({self.duration_s}) must be a whole number of control periods "
                f"({self.control_period_s} s)"
            )
        if self.patient.T_min_s >= self.patient.T_max_s:
            raise ValueError(
                f"patient.T_min_s ({self.patient.T_min_s}) must be below patient.T_max_s "
                f"({self.patient.T_max_s})"
            )
        return self

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.control_period_s))

    def reference_at(self, t_s: float) -> float:
        """Reference MAP [mmHg] at ``t_s`` (piecewise constant)."""
        value = self.reference[0].map_mmhg
        for p in self.reference:
            if p.t_s <= t_s + 1e-9:
                value = p.map_mmhg
            else:
                break
        return value

    def disturbance_at(self, t_s: float) -> float:
        """Output disturbance ``d_o`` [mmHg] at ``t_s`` (sum of components)."""
        return sum(d.value_at(t_s) for d in self.disturbances)

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with top-level fields replaced, re-validated."""
        data = self.model_dump()
        data.update(changes)
        return parse_scenario(data, source="<overrides>")


def _format_error(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<root>"
    msg = first["msg"]
    value = first.get("input")
    shown = "" if isinstance(value, dict | list) else f" (got {value!r})"
    more = f" [+{err.error_count() - 1} more]" if err.error_count() > 1 else ""
    return f"{source}: field '{loc}': {msg}{shown}{more}"


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a decoded scenario document; raise :class:`ScenarioError` (one line) if invalid."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_format_error(err, source)) from None


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a shipped scenario (``paper_tracking``)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    for folder in shipped_scenario_dirs():
        for candidate in (folder / p, folder / f"{p}.yaml"):
            if candidate.exists():
                return candidate
    raise ScenarioError(f"scenario: no such file or shipped scenario {str(name_or_path)!r}")


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML file (or a shipped scenario by name)."""
    p = resolve_scenario_path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot be read ({exc.strerror})") from None
    return parse_scenario(data, source=str(p))
