"""``lpv-imc`` batched: :class:`lpv_controller_node.imc.LPVIMC` (the reference path's envelope over
the admissible delays, the disturbance path's fractional-delay model, the two-lag filter and the
governed ZOH plant inverse).

The law's two deques of past rates (always full: ``reset`` fills them) are ring buffers per
patient, ``v_r`` and ``v_d`` with one head (the newest entry of both), so ``deque[-1 - j]`` is
``buf[(head - j) % n]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.imc import LPVIMC
from map_interfaces.bounds import T_RANGE_S, TAU_MAX_S, TAU_RANGE_S
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_K,
    IN_MAP,
    IN_PREV,
    IN_REF,
    IN_T_LAG,
    IN_TAU,
    IN_TAU_SD,
    OUT_CLAMPED,
    OUT_RATE,
    OUT_U_A,
    BatchLawInput,
    BatchLawOutput,
)
from scenarios.engine.batch.limits import (
    L_PERIOD,
    L_SLEW,
    L_U_MAX,
    apply_limits,
    limits_array,
    py_max,
    py_min,
)
from scenarios.engine.batch.model_inverse import governed_inverse, schedule

# state (st): envelope, model, model states, filter lags, the reference path's last rate,
# started (0/1), ring head
(S_XR_LO, S_XR_HI, S_XD, S_MR, S_MD, S_F1, S_F2, S_VR, S_STARTED, S_HEAD) = range(10)
N_S = 10
# constants (prm): the scheduling box first (model_inverse.schedule), then the design's values
(P_KLO, P_KHI, P_TLO, P_THI, P_TAULO, P_TAUHI, P_RATIO, P_NU, P_KAPPA, P_TR, P_TD_MIN, P_CSD,
 P_TAU_MAX, P_BASELINE) = range(14)


@njit
def _delay_range(prm: np.ndarray, tau: float, sd: float) -> tuple[float, float]:
    """:meth:`lpv_controller_node.imc_design.ImcDesign.delay_range_s`: [d_lo, d_hi] [s]."""
    spread = prm[P_CSD] * (sd if sd > 0.0 else 0.0)
    return (py_max(0.0, py_min(tau, tau - spread)),
            py_min(py_max(prm[P_RATIO] * tau, tau + spread), prm[P_TAU_MAX]))


@njit
def _filter_s(prm: np.ndarray, mu: float, tau_m: float) -> float:
    """:meth:`lpv_controller_node.imc_design.ImcDesign.disturbance_filter_s`: T_d [s]."""
    g = prm[P_KAPPA] * mu / math.sqrt(1.0 - prm[P_NU])
    return py_max(prm[P_TD_MIN], g + math.sqrt(g * g + g * tau_m))


@njit
def _advance(st: np.ndarray, v_r: np.ndarray, v_d: np.ndarray, prm: np.ndarray,
             delivered: float, K: float, T: float, d_lo: float, d_hi: float, tau_m: float,
             h: float) -> None:
    """``LPVIMC._advance`` for one patient (``st``, ``v_r``, ``v_d`` its rows)."""
    n = v_r.size
    head = (int(st[S_HEAD]) + 1) % n
    st[S_HEAD] = head
    v_r[head] = st[S_VR]
    v_d[head] = delivered - st[S_VR]
    a = math.exp(-h / T)
    margin = prm[P_NU] * h
    j0 = int(math.floor(py_max(d_lo - margin, 0.0) / h))
    j1 = min(int(math.ceil((d_hi + margin) / h)), n - 1)
    if j1 < j0:
        raise ValueError("lpv-imc: empty envelope window")
    lo = hi = v_r[(head - j0) % n]
    for j in range(j0 + 1, j1 + 1):  # Python's min and max of the window, in its order
        v = v_r[(head - j) % n]
        lo, hi = py_min(lo, v), py_max(hi, v)
    st[S_XR_LO] = a * st[S_XR_LO] + K * (1.0 - a) * lo
    st[S_XR_HI] = a * st[S_XR_HI] + K * (1.0 - a) * hi
    d = int(math.floor(tau_m / h + 1e-12))
    f = tau_m - d * h
    u_new, u_old = v_d[(head - d) % n], v_d[(head - 1 - d) % n]
    w_new = 1.0 - math.exp(-(h - f) / T)
    st[S_XD] = a * st[S_XD] + K * (((1.0 - a) - w_new) * u_old + w_new * u_new)
    st[S_MD] = a * st[S_MD] + K * (1.0 - a) * v_d[head]


def _entries(fp: str) -> tuple[Any, ...]:
    """The compiled entry points, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(st: np.ndarray, v_r: np.ndarray, v_d: np.ndarray, prm: np.ndarray,
              lim: np.ndarray, inp: np.ndarray, active: np.ndarray, out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        h = lim[L_PERIOD]
        u_max, slew = lim[L_U_MAX], lim[L_SLEW]
        for i in range(st.shape[0]):
            if not active[i]:
                continue
            s = st[i]
            K, T, tau, clamped = schedule(prm, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i])
            y = inp[IN_MAP, i] - prm[P_BASELINE]
            r = inp[IN_REF, i] - prm[P_BASELINE]
            d_lo, d_hi = _delay_range(prm, tau, inp[IN_TAU_SD, i])
            tau_m, mu = 0.5 * (d_lo + d_hi), 0.5 * (d_hi - d_lo) + 0.5 * h
            if s[S_STARTED] != 0.0:
                _advance(s, v_r[i], v_d[i], prm, inp[IN_PREV, i], K, T, d_lo, d_hi, tau_m, h)
            s[S_STARTED] = 1.0
            z = y - s[S_XD]
            d_hat = z - py_min(py_max(z, s[S_XR_LO]), s[S_XR_HI])
            # reference path
            desired_r = s[S_MR] + (1.0 - math.exp(-h / prm[P_TR])) * (r - s[S_MR])
            v_ref, s[S_MR] = governed_inverse(desired_r, s[S_MR], r, K, T, h, s[S_VR], u_max,
                                              slew)
            s[S_VR] = v_ref
            # disturbance path
            T_d = _filter_s(prm, mu, tau_m)
            alpha = 1.0 - math.exp(-h / T_d)
            f1 = s[S_F1] + alpha * (-d_hat - s[S_F1])
            f2 = s[S_F2] + alpha * (s[S_F1] - s[S_F2])
            s[S_F1], s[S_F2] = f1, f2
            target_d = f2 + (2.0 * T_d + tau_m) * (f1 - f2) / T_d
            a = math.exp(-h / T)
            v_dist = (target_d - a * s[S_MD]) / (K * (1.0 - a))
            requested = v_ref + v_dist
            delivered = apply_limits(requested, inp[IN_PREV, i], h, u_max, slew)
            out[OUT_RATE, i], out[OUT_U_A, i] = delivered, requested
            out[OUT_CLAMPED, i] = 1.0 if clamped else 0.0

    return (_step,)


(_step,) = _entries(FINGERPRINT)


class LPVIMCBatch:
    """``n`` lpv-imc laws with the design and settings of ``law``."""

    def __init__(self, law: LPVIMC, n: int) -> None:
        d, c = law.design, law.config
        self.prm = np.array([*law.K_range_mmhg_h_per_ml, *T_RANGE_S, *TAU_RANGE_S,
                             d.delay_ratio_max, d.delay_rate_bound, d.small_gain_margin,
                             d.reference_time_constant_s, d.disturbance_filter_min_s,
                             d.delay_sd_factor, TAU_MAX_S, c.baseline_map_mmhg])
        self.lim = limits_array(law.limits, c.sample_period_s, c.anti_windup)  # design slew
        length = law._v_r.maxlen
        assert length is not None
        self.state = np.zeros((n, N_S))
        self.v_r_ml_per_h, self.v_d_ml_per_h = np.zeros((n, length)), np.zeros((n, length))
        self.reset()

    def _restart(self, mask: np.ndarray | slice) -> None:
        """``LPVIMC.reset`` of the patients ``mask``."""
        self.state[mask] = 0.0
        self.v_r_ml_per_h[mask] = 0.0
        self.v_d_ml_per_h[mask] = 0.0
        self.state[mask, S_HEAD] = self.v_r_ml_per_h.shape[1] - 1

    def reset(self) -> None:
        self._restart(slice(None))

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.state, self.v_r_ml_per_h, self.v_d_ml_per_h, self.prm, self.lim, inp.values,
              active, out.values)

    def resync(self, rate: np.ndarray, inp: BatchLawInput, mask: np.ndarray) -> None:
        """``LPVIMC.resync``: restart the patients ``mask``, the reference path at the measured
        MAP with the held rate as its history."""
        self._restart(mask)
        y = inp.map_mmhg[mask] - inp.baseline_map_mmhg
        self.v_r_ml_per_h[mask] = rate[mask, None]
        self.state[mask, S_VR] = rate[mask]
        for j in (S_XR_LO, S_XR_HI, S_MR):
            self.state[mask, j] = y
        self.state[mask, S_STARTED] = 1.0
