"""The safety supervisor and the law runner's pump limits, compiled (one patient per call).

A transcription of :meth:`lpv_controller_node.safety.SupervisedController.step` (with ``check``,
``_confirmed_level``, ``_check_stale``, ``_enter_fallback``, ``_fallback_output``,
``_current_output``), :meth:`lpv_controller_node.law.LawRunner.step`'s guard and
:meth:`lpv_controller_node.law.PumpLimits.apply`, in the same order of comparisons and
operations. The supervisor's decision for a sample is split at the law call: :func:`supervise`
decides whether the law runs (and whether it is re-seeded first, on recovery) or what is
delivered instead; :func:`after_law` takes the law's request through the pump limits.

Not mirrored, because the in-process loop never calls them: the operator's requests
(``request_manual``, ``request_auto``, ``request_stop``) and ``tick``.

State of one patient: ``ss`` (floats, ``S_*``) and ``si`` (integers, ``I_*``); the settings in
``cfg`` (``C_*``, from :func:`config_array`). Modes and alarm kinds are coded by the local
constants ``MODE_*`` and ``A_*``, decoded by :data:`MODES` and :data:`ALARM_ORDER`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from lpv_controller_node.law import ControllerConfig
from lpv_controller_node.safety import SafetyConfig
from map_interfaces.values import AlarmKind, ControllerMode
from scenarios.engine.batch.limits import apply_limits, py_max, py_min, saturation

# modes (decoded by MODES)
MODE_AUTO, MODE_FALLBACK, MODE_MANUAL, MODE_STOPPED = 0, 1, 2, 3
MODES = (ControllerMode.AUTO, ControllerMode.FALLBACK, ControllerMode.MANUAL,
         ControllerMode.STOPPED)
# alarm kinds, one bit each (1 << A_*)
(A_NON_FINITE, A_IMPLAUSIBLE, A_OUT_OF_ORDER, A_DUPLICATED, A_IN_FUTURE, A_SPIKE, A_FROZEN,
 A_STALE, A_SCHEDULING, A_SAFE_RATE, A_RECOVERED) = range(11)
_KINDS = (AlarmKind.NON_FINITE_MEASUREMENT, AlarmKind.IMPLAUSIBLE_MEASUREMENT,
          AlarmKind.STAMP_OUT_OF_ORDER, AlarmKind.STAMP_DUPLICATED, AlarmKind.STAMP_IN_FUTURE,
          AlarmKind.SPIKE, AlarmKind.FROZEN_SIGNAL, AlarmKind.STALE_MEASUREMENT,
          AlarmKind.SCHEDULING_OUT_OF_BOX, AlarmKind.FALLBACK_SAFE_RATE, AlarmKind.RECOVERED)
#: (bit, kind) in the order the supervisor raises them within one step: the rejection, then
#: stale data, recovery, an out-of-box scheduling point, the safe rate
ALARM_ORDER = tuple((code, _KINDS[code]) for code in (
    A_NON_FINITE, A_IMPLAUSIBLE, A_OUT_OF_ORDER, A_DUPLICATED, A_IN_FUTURE, A_SPIKE, A_FROZEN,
    A_STALE, A_RECOVERED, A_SCHEDULING, A_SAFE_RATE))

# what happens after supervise()
ACT_RUN, ACT_RESYNC_RUN, ACT_HOLD = 0, 1, 2

# float state (ss)
(S_LAST_STAMP, S_LG_STAMP, S_LG_MAP, S_RUN_STAMP, S_RUN_MAP, S_FALLBACK_SINCE, S_RATE,
 S_RUNNER_RATE) = range(8)
N_SS = 8
# integer state (si)
I_STARTED, I_HAS_LG, I_REPEAT, I_RUN_LEN, I_VALID_RUN, I_MODE = range(6)
N_SI = 6
# settings (cfg)
(C_PLAUS_MIN, C_PLAUS_MAX, C_MAX_RATE, C_CONFIRM, C_FROZEN, C_STALE, C_FUTURE, C_HOLD_CAP,
 C_HOLD_TIME, C_SAFE_RATE, C_RECOVERY, C_U_MAX, C_SLEW, C_PERIOD, C_SUPERVISED,
 C_GUARD) = range(16)
N_CFG = 16


def config_array(config: ControllerConfig, safety: SafetyConfig | None, guard_non_finite: bool
                 ) -> np.ndarray:
    """The settings of :func:`supervise` and :func:`after_law` (``safety`` None: unsupervised)."""
    s = safety or SafetyConfig()
    cfg = np.zeros(N_CFG)
    cfg[[C_PLAUS_MIN, C_PLAUS_MAX, C_MAX_RATE, C_CONFIRM, C_FROZEN, C_STALE, C_FUTURE,
         C_HOLD_CAP, C_HOLD_TIME, C_SAFE_RATE, C_RECOVERY]] = (
        s.plausible_min_mmhg, s.plausible_max_mmhg, s.max_rate_mmhg_per_s,
        s.spike_confirm_samples, s.frozen_samples, s.stale_after_s, s.future_tolerance_s,
        s.hold_cap_ml_per_h, s.hold_time_s, s.safe_rate_ml_per_h, s.recovery_samples)
    limits = config.limits
    cfg[C_U_MAX] = limits.max_rate_ml_per_h
    cfg[C_SLEW] = math.nan if limits.max_slew_ml_per_h_per_s is None \
        else limits.max_slew_ml_per_h_per_s
    cfg[C_PERIOD] = config.sample_period_s
    cfg[C_SUPERVISED] = 1.0 if safety is not None else 0.0
    cfg[C_GUARD] = 1.0 if guard_non_finite else 0.0
    return cfg


def reset(ss: np.ndarray, si: np.ndarray, mode: int) -> None:
    """``SupervisedController.reset`` / ``LawRunner.reset`` for every patient; ``mode`` is the
    supervisor's first (STOPPED) or the bare runner's (AUTO; MANUAL for the manual program)."""
    ss[:] = 0.0
    ss[:, S_LAST_STAMP] = -math.inf
    ss[:, S_FALLBACK_SINCE] = math.nan  # None
    si[:] = 0
    si[:, I_MODE] = mode


@njit
def _check(ss: np.ndarray, si: np.ndarray, cfg: np.ndarray, stamp: float, v: float,
           now: float) -> int:
    """``SupervisedController.check``: the alarm code rejecting the sample, or -1."""
    if not math.isfinite(stamp):
        return A_OUT_OF_ORDER
    if stamp > now + cfg[C_FUTURE]:
        return A_IN_FUTURE
    if stamp == ss[S_LAST_STAMP]:
        return A_DUPLICATED
    if stamp < ss[S_LAST_STAMP]:
        return A_OUT_OF_ORDER
    if not math.isfinite(v):
        return A_NON_FINITE
    if not cfg[C_PLAUS_MIN] <= v <= cfg[C_PLAUS_MAX]:
        return A_IMPLAUSIBLE
    if si[I_HAS_LG] != 0:
        dt = stamp - ss[S_LG_STAMP]
        rate = abs(v - ss[S_LG_MAP]) / dt
        if rate > cfg[C_MAX_RATE]:
            # _confirmed_level: a jump is a new level once spike_confirm_samples samples agree
            if si[I_RUN_LEN] > 0 and abs(v - ss[S_RUN_MAP]) > cfg[C_MAX_RATE] * py_max(
                    stamp - ss[S_RUN_STAMP], 1e-9):
                si[I_RUN_LEN] = 0
            if not si[I_RUN_LEN] >= cfg[C_CONFIRM]:
                return A_SPIKE
        if v == ss[S_LG_MAP] and ss[S_RATE] > 0:
            if si[I_REPEAT] + 1 >= cfg[C_FROZEN]:
                return A_FROZEN
    return -1


@njit
def _check_stale(ss: np.ndarray, si: np.ndarray, cfg: np.ndarray, now: float) -> tuple[bool, int]:
    """``_check_stale``: (stale, alarm bits raised)."""
    if si[I_STARTED] == 0 or si[I_HAS_LG] == 0:
        return False, 0
    age = now - ss[S_LG_STAMP]
    if age <= cfg[C_STALE]:
        return False, 0
    bits = 0
    if si[I_MODE] != MODE_FALLBACK:
        bits = 1 << A_STALE
        ss[S_FALLBACK_SINCE] = now  # _enter_fallback
        si[I_MODE] = MODE_FALLBACK
    si[I_VALID_RUN] = 0
    return True, bits


@njit
def _fallback_rate(ss: np.ndarray, cfg: np.ndarray, now: float) -> tuple[float, int]:
    """``_fallback_output``'s rate (held, capped; the safe rate after the hold) and alarm bits."""
    since = now if math.isnan(ss[S_FALLBACK_SINCE]) else ss[S_FALLBACK_SINCE]
    bits = 0
    if now - since < cfg[C_HOLD_TIME]:
        rate = py_min(ss[S_RATE], cfg[C_HOLD_CAP])
    else:
        if ss[S_RATE] != cfg[C_SAFE_RATE]:
            bits = 1 << A_SAFE_RATE
        rate = cfg[C_SAFE_RATE]
    rate = py_min(py_max(rate, 0.0), cfg[C_U_MAX])
    ss[S_RATE] = rate
    return rate, bits


@njit
def supervise(ss: np.ndarray, si: np.ndarray, cfg: np.ndarray, stamp: float, v: float,
              reference: float, now: float) -> tuple[int, float, int, int]:
    """The supervisor's (or the bare runner's) decision on the sample ``(stamp, v)`` at ``now``.

    Returns ``(action, rate, mode, alarm_bits)``: ``ACT_RUN`` / ``ACT_RESYNC_RUN`` (the law
    runs, after being re-seeded with ``ss[S_RATE]`` for RESYNC) or ``ACT_HOLD`` (``rate`` and
    ``mode`` are what is delivered; the law is not stepped).
    """
    if cfg[C_SUPERVISED] == 0.0:  # a bare LawRunner (safety off, or the manual program)
        if cfg[C_GUARD] != 0.0 and not (math.isfinite(v) and math.isfinite(reference)):
            return ACT_HOLD, ss[S_RUNNER_RATE], MODE_FALLBACK, 0
        return ACT_RUN, 0.0, si[I_MODE], 0
    problem = _check(ss, si, cfg, stamp, v, now)
    if problem == A_SPIKE:
        si[I_RUN_LEN] += 1
        ss[S_RUN_STAMP], ss[S_RUN_MAP] = stamp, v
    elif problem < 0:
        si[I_RUN_LEN] = 0
    bits = 0
    if problem < 0:
        si[I_REPEAT] = si[I_REPEAT] + 1 if si[I_HAS_LG] != 0 and v == ss[S_LG_MAP] else 0
        ss[S_LAST_STAMP] = stamp
        si[I_HAS_LG] = 1
        ss[S_LG_STAMP], ss[S_LG_MAP] = stamp, v
        si[I_VALID_RUN] += 1
        action = ACT_RUN
        if si[I_STARTED] == 0:
            si[I_STARTED] = 1
            si[I_MODE] = MODE_AUTO
        elif si[I_MODE] == MODE_FALLBACK and si[I_VALID_RUN] >= cfg[C_RECOVERY]:
            action = ACT_RESYNC_RUN  # _resync(inp): the runner continues from ss[S_RATE]
            ss[S_RUNNER_RATE] = ss[S_RATE]
            bits |= 1 << A_RECOVERED
            ss[S_FALLBACK_SINCE] = math.nan
            si[I_MODE] = MODE_AUTO
        if si[I_MODE] == MODE_AUTO:
            if cfg[C_GUARD] != 0.0 and not (math.isfinite(v) and math.isfinite(reference)):
                ss[S_RATE] = ss[S_RUNNER_RATE]  # the runner holds its rate (FALLBACK output)
                return ACT_HOLD, ss[S_RATE], MODE_FALLBACK, bits
            return action, 0.0, MODE_AUTO, bits
        rate, more = _fallback_rate(ss, cfg, now)
        return ACT_HOLD, rate, MODE_FALLBACK, bits | more
    bits = 1 << problem
    if problem == A_DUPLICATED or problem == A_OUT_OF_ORDER or problem == A_IN_FUTURE:
        stale, more = _check_stale(ss, si, cfg, now)
        bits |= more
        if stale:
            rate, more = _fallback_rate(ss, cfg, now)
            return ACT_HOLD, rate, MODE_FALLBACK, bits | more
        return ACT_HOLD, ss[S_RATE], si[I_MODE], bits
    si[I_VALID_RUN] = 0
    if problem == A_FROZEN and si[I_STARTED] != 0 and si[I_MODE] != MODE_FALLBACK:
        ss[S_FALLBACK_SINCE] = now  # _enter_fallback
        si[I_MODE] = MODE_FALLBACK
    _, more = _check_stale(ss, si, cfg, now)
    bits |= more
    if si[I_MODE] == MODE_FALLBACK:
        rate, more = _fallback_rate(ss, cfg, now)
        return ACT_HOLD, rate, MODE_FALLBACK, bits | more
    return ACT_HOLD, ss[S_RATE], si[I_MODE], bits


@njit
def after_law(ss: np.ndarray, cfg: np.ndarray, requested: float, clamped: bool
              ) -> tuple[float, bool, int]:
    """``LawRunner.step`` after the law: the pump limits on ``requested`` (from the runner's last
    rate), then the supervisor takes the rate. Returns ``(delivered, saturated, alarm_bits)``."""
    delivered = apply_limits(requested, ss[S_RUNNER_RATE], cfg[C_PERIOD], cfg[C_U_MAX],
                             cfg[C_SLEW])
    ss[S_RUNNER_RATE] = delivered
    ss[S_RATE] = delivered
    bits = (1 << A_SCHEDULING) if clamped and cfg[C_SUPERVISED] != 0.0 else 0
    return delivered, saturation(requested, delivered) != 0, bits
