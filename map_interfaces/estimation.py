"""Settings of the scheduling estimator: the one place its defaults and checks are written (pure).

The estimator (:mod:`scheduling_estimator`) estimates rho = (K, T, tau) of plant (22)
from what a bedside system sees, the measured MAP and the rate the pump delivered. A scenario
selects it with ``scheduling.source: estimator`` and may override any field below in
``scheduling.estimator`` (:class:`map_interfaces.scenario.SchedulingSpec`), so the scenario file
format, which every process reads, holds the defaults, as it does for the patient, the safety
supervisor and the pump. The design, the tuning (cohort seed 3000 only) and the measured accuracy
are in docs/estimation.md.

``sample_period_s`` and ``baseline_map_mmhg`` are not overrides: they come from the scenario's
``control_period_s`` and ``patient.baseline_map_mmhg``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from map_interfaces.bounds import (
    BASELINE_MAP_MMHG,
    T0_S,
    T_RANGE_S,
    TAU_MAX_S,
    TAU_RANGE_S,
    K_range_mmhg_h_per_ml,
)
from map_interfaces.errors import EstimatorConfigError, check_number

#: Fields a scenario sets elsewhere (``control_period_s``, ``patient.baseline_map_mmhg``).
NOT_OVERRIDABLE = ("sample_period_s", "baseline_map_mmhg")
#: Most delay hypotheses a grid may have (the bank's cost grows with it).
MAX_HYPOTHESES = 400


def _check(name: str, value: Any, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False) -> None:
    check_number(name, value, lo=lo, hi=hi, lo_open=lo_open, error=EstimatorConfigError)


def _check_int(name: str, value: Any, lo: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise EstimatorConfigError(f"{name}: must be an integer >= {lo}, got {value!r}")


def _check_range(name: str, value: Any, lo: float = 0.0, lo_open: bool = False) -> None:
    if not (isinstance(value, tuple) and len(value) == 2):
        raise EstimatorConfigError(f"{name}: must be a (low, high) pair, got {value!r}")
    _check(f"{name}[0]", value[0], lo, lo_open=lo_open)
    _check(f"{name}[1]", value[1], lo, lo_open=lo_open)
    if not value[0] < value[1]:
        raise EstimatorConfigError(f"{name}: low must be < high, got {value!r}")


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the scheduling estimator (units in the names; defaults tuned on seed 3000).

    Model, bank and traps: docs/estimation.md. Parameters:

    - ``sample_period_s`` period h [s]; ``baseline_map_mmhg`` MAP_b of (22) [mmHg].
    - Priors (Table I: k0 ~ U(0.1, 1) gives K 0.55 +- 0.26; law (24b) starts at T0, the
      patient's default offset :data:`map_interfaces.bounds.T0_S`):
      ``prior_K_mmhg_h_per_ml``, ``prior_K_sd_mmhg_h_per_ml``, ``prior_T_s``, ``prior_T_sd_s``,
      ``prior_bias_sd_mmhg`` (output disturbance d).
    - Parameter drifts: base random walks of ln K and ln T at full excitation
      ``K_drift_per_sqrt_s``, ``T_drift_per_sqrt_s`` [1/sqrt(s)]; the mean K drift of law (24a)
      with nominal ``K_rate_sensitivity_h_per_ml`` (k1) and ``K_lag_s`` (a_k), Table I midpoints
      (k1 = 0 turns it off); ``K_drift_variance_per_drift`` variance of ln K per unit of its mean
      drift; the mean T rise of law (24b) ``T_rise_s_per_ml`` (b_T midpoint x 3600 s/h; 0 turns
      it off) and ``T_drift_variance_per_drift``.
    - Output disturbance: random walk of d in the quiet mode ``bias_drift_mmhg_per_sqrt_s`` and
      in the disturbance mode ``bias_manoeuvre_mmhg_per_sqrt_s`` [mmHg/sqrt(s)]; onset
      probability per period ``disturbance_onset_probability``; mean duration and hysteresis
      ``disturbance_hold_s``; the mode cannot start within ``disturbance_quiet_window_s`` [s] of
      the rate leaving its ``rate_smoothing_s`` average by more than
      ``disturbance_quiet_rate_change_ml_per_h``.
    - Noise: ``effect_noise_mmhg_per_sqrt_s`` random walk of x (model error; 0 by default),
      ``noise_sd_floor_mmhg``, ``noise_sd_initial_mmhg``, ``noise_memory_s`` of the model-free
      noise estimate (second differences of the MAP).
    - Excitation: ``excitation_rate_ml_per_h_per_s`` mean |dr/dt| that counts as full,
      ``excitation_memory_s`` its EWMA memory.
    - Delay bank: hypotheses 0, ``delay_step_s``, ... up to ``delay_max_s`` [s] (tau_max of
      :mod:`map_interfaces.bounds`); drug-driven rise
      ``delay_rise_s_per_ml`` [s/ml] (law (24c) with u in ml/s gives ~1 s/ml), symmetric
      diffusion while infusing ``delay_diffusion_s2_per_s`` [s^2/s], jump probability per period
      ``delay_floor_probability``.
    - Artefacts: a sample whose best innovation exceeds ``innovation_gate_sigma`` sd and
      ``innovation_gate_min_mmhg`` is gated; after ``max_gated_samples`` gated samples a
      persisting level is a step of the output; ``frozen_samples`` bit-identical repeats are a
      frozen monitor; MAP outside ``plausible_map_mmhg`` is rejected.
    - Boxes: reported estimates are projected onto ``K_box_mmhg_h_per_ml``, ``T_box_s``,
      ``tau_box_s`` (flagged; default: the scheduling box of :mod:`map_interfaces.bounds`, the
      box the ``lpv-2dof`` design certifies); each hypothesis' parameters onto the wider limits
      ``K_limits_mmhg_h_per_ml``, ``T_limits_s``.
    - ``infusion_threshold_ml_per_h`` rate at which the infusion counts as started;
      ``mix_every_n`` the bank transition, mixing, drifts and variance cap run every n periods.
    """

    sample_period_s: float = 1.0
    baseline_map_mmhg: float = BASELINE_MAP_MMHG
    prior_K_mmhg_h_per_ml: float = 0.55
    prior_K_sd_mmhg_h_per_ml: float = 0.26
    prior_T_s: float = T0_S
    prior_T_sd_s: float = 40.0
    prior_bias_sd_mmhg: float = 2.0
    K_drift_per_sqrt_s: float = 3.0e-4
    T_drift_per_sqrt_s: float = 3.0e-4
    K_rate_sensitivity_h_per_ml: float = 0.0045
    K_lag_s: float = 550.0
    K_drift_variance_per_drift: float = 0.005
    T_rise_s_per_ml: float = 0.72
    T_drift_variance_per_drift: float = 0.01
    bias_drift_mmhg_per_sqrt_s: float = 2.0e-3
    bias_manoeuvre_mmhg_per_sqrt_s: float = 3.0e-2
    disturbance_onset_probability: float = 1.0e-3
    disturbance_hold_s: float = 120.0
    disturbance_quiet_rate_change_ml_per_h: float = 5.0
    disturbance_quiet_window_s: float = 100.0
    rate_smoothing_s: float = 60.0
    effect_noise_mmhg_per_sqrt_s: float = 0.0
    noise_sd_floor_mmhg: float = 2.0e-3
    noise_sd_initial_mmhg: float = 0.02
    noise_memory_s: float = 120.0
    excitation_rate_ml_per_h_per_s: float = 0.2
    excitation_memory_s: float = 300.0
    delay_step_s: float = 2.5
    delay_max_s: float = TAU_MAX_S
    delay_rise_s_per_ml: float = 1.5
    delay_diffusion_s2_per_s: float = 0.02
    delay_floor_probability: float = 1.0e-6
    innovation_gate_sigma: float = 8.0
    innovation_gate_min_mmhg: float = 1.0
    max_gated_samples: int = 5
    frozen_samples: int = 5
    plausible_map_mmhg: tuple[float, float] = (20.0, 200.0)
    K_box_mmhg_h_per_ml: tuple[float, float] = K_range_mmhg_h_per_ml()
    T_box_s: tuple[float, float] = T_RANGE_S
    tau_box_s: tuple[float, float] = TAU_RANGE_S
    K_limits_mmhg_h_per_ml: tuple[float, float] = (0.02, 2.0)
    T_limits_s: tuple[float, float] = (50.0, 800.0)
    infusion_threshold_ml_per_h: float = 1.0
    mix_every_n: int = 10

    def __post_init__(self) -> None:
        _check("sample_period_s", self.sample_period_s, 0.0, 60.0, lo_open=True)
        _check("baseline_map_mmhg", self.baseline_map_mmhg, 0.0, 300.0)
        for name in ("prior_K_mmhg_h_per_ml", "prior_K_sd_mmhg_h_per_ml", "prior_T_s",
                     "prior_T_sd_s", "prior_bias_sd_mmhg", "noise_sd_floor_mmhg",
                     "noise_sd_initial_mmhg", "noise_memory_s", "excitation_rate_ml_per_h_per_s",
                     "excitation_memory_s", "delay_step_s", "innovation_gate_sigma",
                     "innovation_gate_min_mmhg", "disturbance_hold_s", "rate_smoothing_s",
                     "disturbance_quiet_rate_change_ml_per_h", "K_lag_s"):
            _check(name, getattr(self, name), 0.0, lo_open=True)
        for name in ("K_drift_per_sqrt_s", "T_drift_per_sqrt_s", "T_rise_s_per_ml",
                     "K_rate_sensitivity_h_per_ml", "K_drift_variance_per_drift",
                     "T_drift_variance_per_drift", "bias_drift_mmhg_per_sqrt_s",
                     "bias_manoeuvre_mmhg_per_sqrt_s", "effect_noise_mmhg_per_sqrt_s",
                     "delay_rise_s_per_ml", "delay_diffusion_s2_per_s", "delay_max_s",
                     "infusion_threshold_ml_per_h", "disturbance_quiet_window_s"):
            _check(name, getattr(self, name), 0.0)
        _check("disturbance_onset_probability", self.disturbance_onset_probability, 0.0, 0.5)
        _check("delay_floor_probability", self.delay_floor_probability, 0.0, 1e-2)
        _check_int("max_gated_samples", self.max_gated_samples, 0)
        _check_int("mix_every_n", self.mix_every_n, 1)
        _check_int("frozen_samples", self.frozen_samples, 2)
        _check_range("plausible_map_mmhg", self.plausible_map_mmhg)
        _check_range("K_box_mmhg_h_per_ml", self.K_box_mmhg_h_per_ml)
        _check_range("T_box_s", self.T_box_s)
        _check_range("tau_box_s", self.tau_box_s)
        _check_range("K_limits_mmhg_h_per_ml", self.K_limits_mmhg_h_per_ml, lo_open=True)
        _check_range("T_limits_s", self.T_limits_s, lo_open=True)
        if self.delay_max_s / self.delay_step_s > MAX_HYPOTHESES:
            raise EstimatorConfigError(
                f"delay_step_s: {self.delay_max_s:g} s / {self.delay_step_s!r} s gives more than "
                f"{MAX_HYPOTHESES} delay hypotheses, got {self.delay_step_s!r}")

    @property
    def delay_grid_s(self) -> tuple[float, ...]:
        """The delay hypotheses [s]: 0, step, ..., up to ``delay_max_s``."""
        n = int(math.floor(self.delay_max_s / self.delay_step_s + 1e-9)) + 1
        return tuple(i * self.delay_step_s for i in range(n))

    @classmethod
    def from_overrides(cls, sample_period_s: float, baseline_map_mmhg: float,
                       overrides: Mapping[str, Any], field: str = "scheduling.estimator"
                       ) -> EstimatorConfig:
        """The configuration a scenario describes: its period and baseline plus ``overrides``.

        Lists become (low, high) pairs; an unknown or reserved key, or a bad value, raises
        :class:`EstimatorConfigError` naming ``<field>.<key>`` and the value.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for key, value in overrides.items():
            if key in NOT_OVERRIDABLE:
                raise EstimatorConfigError(
                    f"{field}.{key}: set by the scenario (control_period_s, "
                    f"patient.baseline_map_mmhg), not an override, got {value!r}")
            if key not in known:
                raise EstimatorConfigError(
                    f"{field}.{key}: not a setting of the estimator (see "
                    f"map_interfaces.estimation.EstimatorConfig), got {value!r}")
            values[key] = tuple(value) if isinstance(value, list) else value
        try:
            return cls(sample_period_s=sample_period_s, baseline_map_mmhg=baseline_map_mmhg,
                       **values)
        except EstimatorConfigError as exc:
            text = str(exc)
            raise EstimatorConfigError(
                text if text.startswith(NOT_OVERRIDABLE) else f"{field}.{text}") from None
