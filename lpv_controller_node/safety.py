"""Safety supervisor around a control law: measurement checks, modes, fallback, alarms.

Closed-loop physiologic controllers are held to IEC 60601-1-10; DESIGN.md section 8 is the
outline. Everything here is judged in *simulated* time from the samples' stamps (QoS deadlines
run on wall time and would make results depend on machine load).

Measurement checks (a rejected sample is never integrated by the law; it counts as missing data:
the current rate is held until the last valid sample is older than ``stale_after_s``, then
FALLBACK; a frozen signal goes to FALLBACK at once):
    non-finite value; implausible value outside ``[plausible_min, plausible_max]``; stamp out of
    order, duplicated, or in the future of the supervisor's clock; spike (|dMAP/dt| above
    ``max_rate_mmhg_per_s`` against the last accepted sample); frozen signal (the same value
    ``frozen_samples`` times in a row while the pump is infusing: a live patient on a
    vasopressor is never bit-identical for long). Missing data past ``stale_after_s`` is judged
    when the supervisor is asked for a command (:meth:`SupervisedController.tick`).

Modes: AUTO (the law runs), FALLBACK (policy below), MANUAL (operator rate), STOPPED (no drug).
No actuation (rate 0, mode STOPPED with reason "not started") before a valid clock, a valid first
measurement and loaded limits.

Fallback policy (**defaults**, configurable): hold the last good rate, capped at
``hold_cap_ml_per_h`` (60 ml/h), for ``hold_time_s`` (120 s), then the defined safe rate
``safe_rate_ml_per_h`` (20 ml/h: stopping a vasopressor abruptly risks rebound hypotension, a
fixed low rate is the usual bedside choice); return to AUTO after ``recovery_samples`` (10)
consecutive valid samples, bumplessly (the law's integrator is re-seeded so that its first command
equals the rate being delivered).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lpv_controller_node.law import ControlInput, ControlOutput, LawRunner
from map_interfaces.errors import ControllerConfigError
from map_interfaces.scenario import SafetySpec
from map_interfaces.values import ALARM_PRIORITY, AlarmKind, AlarmPriority, ControllerMode

_DEFAULT = SafetySpec()  # the scenario file format is the one source of the defaults


@dataclass(frozen=True)
class Alarm:
    t_s: float
    kind: AlarmKind
    priority: AlarmPriority
    message: str


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the measurement checks and the fallback policy (see the module docstring)."""

    plausible_min_mmhg: float = _DEFAULT.plausible_min_mmhg
    plausible_max_mmhg: float = _DEFAULT.plausible_max_mmhg
    max_rate_mmhg_per_s: float = _DEFAULT.max_rate_mmhg_per_s
    spike_confirm_samples: int = _DEFAULT.spike_confirm_samples
    frozen_samples: int = _DEFAULT.frozen_samples
    stale_after_s: float = _DEFAULT.stale_after_s
    future_tolerance_s: float = 1e-6
    hold_cap_ml_per_h: float = _DEFAULT.hold_cap_ml_per_h
    hold_time_s: float = _DEFAULT.hold_time_s
    safe_rate_ml_per_h: float = _DEFAULT.safe_rate_ml_per_h
    recovery_samples: int = _DEFAULT.recovery_samples

    def __post_init__(self) -> None:
        checks = {
            "plausible_min_mmhg": self.plausible_min_mmhg >= 0,
            "plausible_max_mmhg": self.plausible_max_mmhg > self.plausible_min_mmhg,
            "max_rate_mmhg_per_s": self.max_rate_mmhg_per_s > 0,
            "spike_confirm_samples": self.spike_confirm_samples >= 1,
            "frozen_samples": self.frozen_samples >= 2,
            "stale_after_s": self.stale_after_s > 0,
            "future_tolerance_s": self.future_tolerance_s >= 0,
            "hold_cap_ml_per_h": self.hold_cap_ml_per_h >= 0,
            "hold_time_s": self.hold_time_s >= 0,
            "safe_rate_ml_per_h": self.safe_rate_ml_per_h >= 0,
            "recovery_samples": self.recovery_samples >= 1,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not math.isfinite(float(value)) or not ok:
                raise ControllerConfigError(f"safety.{name}: invalid value {value!r}")


@dataclass(frozen=True)
class Sample:
    """A stamped measurement as the supervisor receives it."""

    stamp_s: float
    map_mmhg: float


@dataclass
class _State:
    started: bool = False
    last_stamp_s: float = -math.inf
    last_good: Sample | None = None
    repeat_count: int = 0
    spike_run: list[Sample] = field(default_factory=list)
    valid_run: int = 0
    fallback_since_s: float | None = None
    mode_reason: str = "not started"
    alarms: list[Alarm] = field(default_factory=list)


class SupervisedController:
    """Wraps a control law with the measurement checks, modes and fallback policy.

    ``step(inp)`` treats ``inp.t_s`` as the sample's stamp and the supervisor's clock; nodes that
    receive samples with their own stamps call ``step(inp, now_s=clock)``.
    """

    def __init__(self, law: LawRunner, config: SafetyConfig | None = None) -> None:
        self.law = law
        self.kind = law.kind
        self.config = law.config
        self.safety = config or SafetyConfig()
        self.transitions: list[tuple[float, ControllerMode, str]] = []
        self.reset()

    def reset(self) -> None:
        self.law.reset()
        self.mode = ControllerMode.STOPPED
        self.rate_ml_per_h = 0.0
        self._s = _State()
        self._drained = 0
        self._manual_rate = 0.0
        self._resync_pending = False
        self.transitions = []

    @property
    def alarms(self) -> list[Alarm]:
        return list(self._s.alarms)

    def drain_alarms(self) -> list[Alarm]:
        """Alarms raised since the last call (for per-step recording and publishing)."""
        new = self._s.alarms[self._drained:]
        self._drained = len(self._s.alarms)
        return new

    def request_manual(self, t_s: float, rate_ml_per_h: float, reason: str = "operator") -> None:
        """Operator takes over: MANUAL at ``rate_ml_per_h`` (clipped to the pump limits)."""
        if not math.isfinite(rate_ml_per_h):
            raise ControllerConfigError(f"manual rate_ml_per_h: must be finite, got {rate_ml_per_h!r}")
        self._manual_rate = min(max(rate_ml_per_h, 0.0), self.law.config.limits.max_rate_ml_per_h)
        self._set_mode(t_s, ControllerMode.MANUAL, reason)

    def request_auto(self, t_s: float, reason: str = "operator") -> None:
        """Back to AUTO from MANUAL or STOPPED; the next valid sample re-seeds the law (bumpless)."""
        if self.mode in (ControllerMode.MANUAL, ControllerMode.STOPPED) and self._s.started:
            self._resync_pending = True
            self._set_mode(t_s, ControllerMode.AUTO, reason)

    def request_stop(self, t_s: float, reason: str = "operator") -> None:
        """STOPPED: no drug until AUTO or MANUAL is requested."""
        self._set_mode(t_s, ControllerMode.STOPPED, reason)

    def _alarm(self, t_s: float, kind: AlarmKind, message: str) -> None:
        self._s.alarms.append(Alarm(t_s, kind, ALARM_PRIORITY[kind], message))

    def _set_mode(self, t_s: float, mode: ControllerMode, reason: str) -> None:
        if mode is not self.mode:
            self.transitions.append((t_s, mode, reason))
        self.mode = mode
        self._s.mode_reason = reason

    def check(self, sample: Sample, now_s: float) -> tuple[AlarmKind, str] | None:
        """Why ``sample`` must be rejected, or None if it is acceptable."""
        cfg, s = self.safety, self._s
        v = sample.map_mmhg
        if not math.isfinite(sample.stamp_s):
            return AlarmKind.STAMP_OUT_OF_ORDER, f"non-finite stamp {sample.stamp_s!r}"
        if sample.stamp_s > now_s + cfg.future_tolerance_s:
            return AlarmKind.STAMP_IN_FUTURE, f"stamp {sample.stamp_s} s is after now {now_s} s"
        if sample.stamp_s == s.last_stamp_s:
            return AlarmKind.STAMP_DUPLICATED, f"stamp {sample.stamp_s} s seen already"
        if sample.stamp_s < s.last_stamp_s:
            return AlarmKind.STAMP_OUT_OF_ORDER, (
                f"stamp {sample.stamp_s} s older than the last {s.last_stamp_s} s")
        if not math.isfinite(v):
            return AlarmKind.NON_FINITE_MEASUREMENT, f"MAP {v!r}"
        if not cfg.plausible_min_mmhg <= v <= cfg.plausible_max_mmhg:
            return AlarmKind.IMPLAUSIBLE_MEASUREMENT, (
                f"MAP {v:.1f} mmHg outside [{cfg.plausible_min_mmhg}, {cfg.plausible_max_mmhg}]")
        if s.last_good is not None:
            dt = sample.stamp_s - s.last_good.stamp_s
            rate = abs(v - s.last_good.map_mmhg) / dt
            if rate > cfg.max_rate_mmhg_per_s and not self._confirmed_level(sample):
                return AlarmKind.SPIKE, f"MAP changed {rate:.1f} mmHg/s"
            if v == s.last_good.map_mmhg and self.rate_ml_per_h > 0:
                if s.repeat_count + 1 >= cfg.frozen_samples:
                    return AlarmKind.FROZEN_SIGNAL, f"MAP {v} mmHg repeated {s.repeat_count + 1} times"
        return None

    def _confirmed_level(self, sample: Sample) -> bool:
        """A jump is a new level, not a spike, once ``spike_confirm_samples`` samples agree."""
        run = self._s.spike_run
        cfg = self.safety
        if run and abs(sample.map_mmhg - run[-1].map_mmhg) > cfg.max_rate_mmhg_per_s * max(
                sample.stamp_s - run[-1].stamp_s, 1e-9):
            run.clear()
        return len(run) >= cfg.spike_confirm_samples

    def step(self, inp: ControlInput, now_s: float | None = None) -> ControlOutput:
        """Supervise one sample stamped ``inp.t_s`` at supervisor time ``now_s`` (default: stamp)."""
        now = inp.t_s if now_s is None else now_s
        s = self._s
        if self.mode is ControllerMode.MANUAL or (self.mode is ControllerMode.STOPPED
                                                  and s.started):
            # Operator modes: the law is not stepped; samples are still checked and tracked.
            self.rate_ml_per_h = self._manual_rate if self.mode is ControllerMode.MANUAL else 0.0
            problem = self.check(Sample(inp.t_s, inp.map_mmhg), now)
            if problem is None:
                s.last_stamp_s, s.last_good = inp.t_s, Sample(inp.t_s, inp.map_mmhg)
            return self._current_output(now, inp, valid=problem is None)
        sample = Sample(inp.t_s, inp.map_mmhg)
        problem = self.check(sample, now)
        if problem is not None and problem[0] is AlarmKind.SPIKE:
            s.spike_run.append(sample)
        elif problem is None:
            s.spike_run.clear()
        if problem is None:
            s.repeat_count = (s.repeat_count + 1 if s.last_good is not None
                              and sample.map_mmhg == s.last_good.map_mmhg else 0)
            s.last_stamp_s = sample.stamp_s
            s.last_good = sample
            s.valid_run += 1
            if not s.started:
                s.started = True
                self._set_mode(now, ControllerMode.AUTO, "first valid measurement")
            elif self.mode is ControllerMode.FALLBACK and s.valid_run >= self.safety.recovery_samples:
                self._resync(inp)
                self._alarm(now, AlarmKind.RECOVERED, f"{s.valid_run} valid samples")
                s.fallback_since_s = None
                self._set_mode(now, ControllerMode.AUTO, "recovered")
            if self.mode is ControllerMode.AUTO:
                if self._resync_pending:
                    self._resync(inp)
                    self._resync_pending = False
                out = self.law.step(inp)
                self.rate_ml_per_h = out.rate_ml_per_h
                if out.scheduling_clamped:
                    self._alarm(now, AlarmKind.SCHEDULING_OUT_OF_BOX,
                                f"rho = ({inp.K_mmhg_h_per_ml}, {inp.T_s}, {inp.tau_s}) clamped")
                return out
            return self._fallback_output(now, inp)
        kind, message = problem
        self._alarm(now, kind, message)
        if kind in (AlarmKind.STAMP_DUPLICATED, AlarmKind.STAMP_OUT_OF_ORDER,
                    AlarmKind.STAMP_IN_FUTURE):
            # Not a new sample: keep the current decision; it does not reset the valid run,
            # but time still passes (a monitor re-sending its last sample goes stale).
            if self._check_stale(now):
                return self._fallback_output(now, inp, valid=False)
            return self._current_output(now, inp, valid=False)
        s.valid_run = 0
        if kind is AlarmKind.FROZEN_SIGNAL and s.started:
            self._enter_fallback(now, f"{kind.value}: {message}")
        self._check_stale(now)
        if self.mode is ControllerMode.FALLBACK:
            return self._fallback_output(now, inp, valid=False)
        # A rejected sample is missing data: hold the current rate until it goes stale.
        return self._current_output(now, inp, valid=False)

    def _check_stale(self, now_s: float) -> bool:
        """Enter FALLBACK if the last valid sample is older than ``stale_after_s``."""
        s = self._s
        if not s.started or s.last_good is None:
            return False
        age = now_s - s.last_good.stamp_s
        if age <= self.safety.stale_after_s:
            return False
        if self.mode is not ControllerMode.FALLBACK:
            self._alarm(now_s, AlarmKind.STALE_MEASUREMENT, f"no valid MAP for {age:.1f} s")
            self._enter_fallback(now_s, f"stale_measurement: no valid MAP for {age:.1f} s")
        s.valid_run = 0
        return True

    def tick(self, now_s: float) -> ControlOutput | None:
        """Judge missing data at ``now_s`` (no sample arrived); a fallback output if stale."""
        if self._check_stale(now_s):
            return self._fallback_output(now_s, ControlInput(now_s, math.nan, math.nan), valid=False)
        return None

    def _enter_fallback(self, now: float, reason: str) -> None:
        if self.mode is not ControllerMode.FALLBACK:
            self._s.fallback_since_s = now
            self._set_mode(now, ControllerMode.FALLBACK, reason)

    def _fallback_output(self, now: float, inp: ControlInput, valid: bool = True) -> ControlOutput:
        cfg, s = self.safety, self._s
        since = now if s.fallback_since_s is None else s.fallback_since_s
        if now - since < cfg.hold_time_s:
            rate = min(self.rate_ml_per_h, cfg.hold_cap_ml_per_h)
        else:
            if self.rate_ml_per_h != cfg.safe_rate_ml_per_h:
                self._alarm(now, AlarmKind.FALLBACK_SAFE_RATE,
                            f"hold time {cfg.hold_time_s} s over: safe rate {cfg.safe_rate_ml_per_h} ml/h")
            rate = cfg.safe_rate_ml_per_h
        rate = min(max(rate, 0.0), self.law.config.limits.max_rate_ml_per_h)
        self.rate_ml_per_h = rate
        return ControlOutput(now, rate, ControllerMode.FALLBACK, x_e_mmhg_s=self._law_x_e(),
                             measurement_valid=valid)

    def _current_output(self, now: float, inp: ControlInput, valid: bool) -> ControlOutput:
        return ControlOutput(now, self.rate_ml_per_h, self.mode, x_e_mmhg_s=self._law_x_e(),
                             measurement_valid=valid)

    def _law_x_e(self) -> float:
        return self.law.x_e_mmhg_s

    def _resync(self, inp: ControlInput) -> None:
        """Bumpless transfer: seed the law so its next command continues the delivered rate."""
        self.law.resync(self.rate_ml_per_h, inp)
