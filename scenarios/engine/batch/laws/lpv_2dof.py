"""``lpv-2dof`` batched: :class:`lpv_controller_node.two_dof.LPV2DOF` (band-scheduled feedback with
hysteresis, reference model and governor, the delayed model output from the stored samples).

The stored reference-model samples are a buffer per patient (``mt``, ``mv`` with start and count),
pruned as the law prunes its lists (beyond 4096 samples, to the last ``3 tau_max + 10`` s).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.two_dof import LPV2DOF
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_K,
    IN_MAP,
    IN_PREV,
    IN_REF,
    IN_T,
    IN_T_LAG,
    IN_TAU,
    IN_TAU_SD,
    OUT_CLAMPED,
    OUT_RATE,
    OUT_U_A,
    OUT_X_E,
    BatchLawInput,
    BatchLawOutput,
)
from scenarios.engine.batch.limits import (
    L_ANTI_WINDUP,
    L_PERIOD,
    L_SLEW,
    L_U_MAX,
    apply_limits,
    conditional_integration,
    limits_array,
    py_min,
    saturation,
)
from scenarios.engine.batch.model_inverse import governed_inverse, schedule
from scenarios.engine.batch.patient_kernel import bisect_right

# state (st)
S_XE, S_BAND, S_RM, S_RF, S_FF, S_YM, S_START, S_COUNT = range(8)
# constants (prm): the scheduling box first (model_inverse.schedule)
(P_KLO, P_KHI, P_TLO, P_THI, P_TAULO, P_TAUHI, P_HYST, P_TM, P_HEADROOM, P_CREF, P_FF, P_ORDER,
 P_CSD, P_BASELINE) = range(14)
#: the law prunes its stored samples beyond this many (LPV2DOF._delayed_model)
KEEP_MAX = 4096


@njit
def _band_of(band: int, tau: float, lo: np.ndarray, hyst: float) -> int:
    """``LPV2DOF.band_of``: up at the next lower edge, down only below the edge minus hysteresis."""
    i = band
    while i + 1 < lo.size and tau >= lo[i + 1]:
        i += 1
    while i > 0 and tau < lo[i] - hyst:
        i -= 1
    return i


@njit
def _feedforward(st: np.ndarray, prm: np.ndarray, u_max: float, slew: float, r: float, K: float,
                 T: float, h: float, previous_ff: float) -> tuple[float, float]:
    """``LPV2DOF._feedforward``: (v_ff, next r_m); updates the order-2 model's first lag."""
    rm = st[S_RM]
    Tm = prm[P_TM]
    if prm[P_ORDER] == 2.0:
        c2 = 1.0 - math.exp(-2.0 * h / Tm)
        st[S_RF] += c2 * (r - st[S_RF])
        desired = rm + c2 * (st[S_RF] - rm)
    else:
        desired = rm + (1.0 - math.exp(-h / Tm)) * (r - rm)
    return governed_inverse(desired, rm, r, K, T, h, previous_ff, prm[P_HEADROOM] * u_max, slew)


@njit
def _delayed_model(st: np.ndarray, mt: np.ndarray, mv: np.ndarray, tau_hi: float, t_s: float,
                   delay_s: float) -> float:
    """``LPV2DOF._delayed_model``: r_m at ``t - delay`` (linear interpolation, held at the ends)."""
    s, n = int(st[S_START]), int(st[S_COUNT])
    if n > KEEP_MAX:
        keep = bisect_right(mt, s, s + n, t_s - tau_hi * 3.0 - 10.0)
        s, n = s + keep, n - keep
        st[S_START], st[S_COUNT] = s, n
    target = t_s - delay_s
    j = bisect_right(mt, s, s + n, target)
    if j == 0:
        return mv[s]
    if j >= n:
        return mv[s + n - 1]
    t0, t1 = mt[s + j - 1], mt[s + j]
    return mv[s + j - 1] + (mv[s + j] - mv[s + j - 1]) * (target - t0) / (t1 - t0)


@njit
def _store(st: np.ndarray, mt: np.ndarray, mv: np.ndarray, t_s: float, rm: float) -> None:
    """Append ``(t_s, r_m)``, replacing the last sample unless ``t_s`` is newer."""
    s, n = int(st[S_START]), int(st[S_COUNT])
    if n > 0 and t_s <= mt[s + n - 1]:
        n -= 1
    if s + n == mt.size:
        for j in range(n):
            mt[j], mv[j] = mt[s + j], mv[s + j]
        s = 0
        if n == mt.size:
            raise ValueError("lpv-2dof: model buffer full")
    mt[s + n], mv[s + n] = t_s, rm
    st[S_START], st[S_COUNT] = s, n + 1


def _entries(fp: str) -> tuple[Any, ...]:
    """The compiled entry points, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(st: np.ndarray, mt: np.ndarray, mv: np.ndarray, lo: np.ndarray, kn_x: np.ndarray,
              kn_e: np.ndarray, prm: np.ndarray, lim: np.ndarray, law_lim: np.ndarray,
              inp: np.ndarray, active: np.ndarray, out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        h = lim[L_PERIOD]
        for i in range(st.shape[0]):
            if not active[i]:
                continue
            s = st[i]
            K, T, tau, clamped = schedule(prm, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i])
            y = inp[IN_MAP, i] - prm[P_BASELINE]
            r = inp[IN_REF, i] - prm[P_BASELINE]
            if not math.isfinite(s[S_RM]):
                s[S_RM] = s[S_RF] = r
            rm = s[S_RM]
            v_model, rm_next = _feedforward(s, prm, law_lim[L_U_MAX], law_lim[L_SLEW], r, K, T, h,
                                            s[S_FF])
            v_ff = v_model if prm[P_FF] != 0.0 else 0.0
            _store(s, mt[i], mv[i], inp[IN_T, i], rm)
            c_sd, sd = prm[P_CSD], inp[IN_TAU_SD, i]
            tau_c = tau if not (sd > 0.0 and c_sd > 0.0) else py_min(tau + c_sd * sd, prm[P_TAUHI])
            y_m = _delayed_model(s, mt[i], mv[i], prm[P_TAUHI], inp[IN_T, i], prm[P_CREF] * tau_c)
            old = int(s[S_BAND])
            new = _band_of(old, tau, lo, prm[P_HYST])
            if new != old and kn_e[new] != 0.0:
                s[S_XE] *= kn_e[old] / kn_e[new]
            s[S_BAND] = new
            v_fb = (T / K) * (kn_x[new] * (y - y_m) + kn_e[new] * s[S_XE])
            requested = v_ff + v_fb
            delivered = apply_limits(requested, inp[IN_PREV, i], h, law_lim[L_U_MAX], law_lim[L_SLEW])
            sat = saturation(requested, delivered)
            x_e_used = s[S_XE]
            s[S_XE] = conditional_integration(s[S_XE], y_m - y, h, sat, 1.0,
                                              lim[L_ANTI_WINDUP] != 0.0)
            s[S_RM] = rm_next
            s[S_FF], s[S_YM] = v_model, y_m
            out[OUT_RATE, i], out[OUT_U_A, i], out[OUT_X_E, i] = delivered, requested, x_e_used
            out[OUT_CLAMPED, i] = 1.0 if clamped else 0.0

    @njit(cache=True)
    def _resync(st: np.ndarray, kn_e: np.ndarray, prm: np.ndarray, rate: np.ndarray,
                inp: np.ndarray, mask: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(st.shape[0]):
            if not mask[i]:
                continue
            K, T, _, _ = schedule(prm, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i])
            y = inp[IN_MAP, i] - prm[P_BASELINE]
            st[i, S_RM] = st[i, S_RF] = y
            g = kn_e[int(st[i, S_BAND])]
            if g != 0.0:
                st[i, S_XE] = (rate[i] * K / T) / g

    return _step, _resync


_step, _resync = _entries(FINGERPRINT)


class LPV2DOFBatch:
    """``n`` lpv-2dof laws with the design and settings of ``law``."""

    def __init__(self, law: LPV2DOF, n: int) -> None:
        d, ref, s = law.design, law.reference, law.design.scheduling
        c = law.config
        self.lo = np.array([b.tau_hat_lo_s for b in d.bands])
        self.kn_x = np.array([b.kn_x_per_s for b in d.bands])
        self.kn_e = np.array([b.kn_e_per_s2 for b in d.bands])
        self.prm = np.array([*s.K_range_mmhg_h_per_ml, *s.T_range_s, *s.tau_range_s,
                             s.hysteresis_s, ref.model_time_constant_s, ref.ff_headroom,
                             ref.ref_delay_factor, 1.0 if ref.feedforward else 0.0,
                             float(ref.model_order), ref.delay_sd_factor, c.baseline_map_mmhg])
        self.lim = limits_array(c.limits, c.sample_period_s, c.anti_windup)
        self.law_lim = limits_array(law.limits, c.sample_period_s, c.anti_windup)  # design slew
        self.state = np.zeros((n, 8))
        cap = KEEP_MAX + 256
        self.model_t_s, self.model_mmhg = np.zeros((n, cap)), np.zeros((n, cap))
        self.x_e_mmhg_s = self.state[:, S_XE]
        self.reset()

    def reset(self) -> None:
        self.state[:] = 0.0
        self.state[:, S_RM] = self.state[:, S_RF] = math.nan

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.state, self.model_t_s, self.model_mmhg, self.lo, self.kn_x, self.kn_e,
              self.prm, self.lim, self.law_lim, inp.values, active, out.values)

    def resync(self, rate: np.ndarray, inp: BatchLawInput, mask: np.ndarray) -> None:
        _resync(self.state, self.kn_e, self.prm, rate, inp.values, mask)
