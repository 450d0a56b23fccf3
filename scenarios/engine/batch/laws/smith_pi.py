"""``smith-pi`` batched: the Smith-predictor PI of :class:`lpv_controller_node.smith.SmithPredictorPI`
(its delivered-rate history is a ring buffer per patient, newest at ``head``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.smith import SmithPredictorPI
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_K,
    IN_MAP,
    IN_PREV,
    IN_REF,
    IN_T_LAG,
    IN_TAU,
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
    limits_array,
    py_max,
    py_min,
    saturation,
)

# state (st): integrator, the two model copies, started (0/1), ring head
S_XE, S_X0, S_XD, S_STARTED, S_HEAD = range(5)
# constants (prm)
P_LAMBDA, P_K_NOM, P_T_NOM, P_TAU_NOM, P_MAX_DELAY, P_BASELINE = range(6)


@njit
def _model(prm: np.ndarray, K: float, T: float, tau: float) -> tuple[float, float, float]:
    """``SmithPredictorPI._model``: the estimates, nominal where non-finite, kept in range."""
    K = K if math.isfinite(K) else prm[P_K_NOM]
    T = T if math.isfinite(T) else prm[P_T_NOM]
    tau = tau if math.isfinite(tau) else prm[P_TAU_NOM]
    return py_max(K, 1e-3), py_max(T, 1.0), py_min(py_max(tau, 0.0), prm[P_MAX_DELAY])


@njit
def _predict(st: np.ndarray, hist: np.ndarray, prm: np.ndarray, h: float, K: float, T: float,
             tau: float, prev: float) -> float:
    """``SmithPredictorPI._predict`` for one patient (``st``, ``hist`` its rows)."""
    if st[S_STARTED] != 0.0:
        n = hist.size
        head = (int(st[S_HEAD]) + 1) % n
        st[S_HEAD] = head
        hist[head] = prev  # u_{k-1}
        a = math.exp(-h / T)
        st[S_X0] = a * st[S_X0] + K * (1.0 - a) * prev
        d = int(math.floor(tau / h + 1e-12))
        f = tau - d * h
        u_new = hist[(head - d) % n]  # u_{k-1-d}
        u_old = hist[(head - 1 - d) % n]  # u_{k-2-d}
        w_old = math.exp(-(h - f) / T) - a
        w_new = 1.0 - math.exp(-(h - f) / T)
        st[S_XD] = a * st[S_XD] + K * (w_old * u_old + w_new * u_new)
    st[S_STARTED] = 1.0
    return st[S_X0] - st[S_XD]


def _entries(fp: str) -> tuple[Any, ...]:
    """The compiled entry points, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(st: np.ndarray, hist: np.ndarray, prm: np.ndarray, lim: np.ndarray, inp: np.ndarray,
              active: np.ndarray, out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        h = lim[L_PERIOD]
        for i in range(st.shape[0]):
            if not active[i]:
                continue
            K, T, tau = _model(prm, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i])
            correction = _predict(st[i], hist[i], prm, h, K, T, tau, inp[IN_PREV, i])
            base = prm[P_BASELINE]
            e = (inp[IN_REF, i] - base) - (inp[IN_MAP, i] - base + correction)
            kp, ti = T / (K * prm[P_LAMBDA]), py_min(T, 4.0 * prm[P_LAMBDA])
            x_e = st[i, S_XE]
            requested = kp * (e + x_e / ti)
            delivered = apply_limits(requested, inp[IN_PREV, i], h, lim[L_U_MAX], lim[L_SLEW])
            sat = saturation(requested, delivered)
            if not (lim[L_ANTI_WINDUP] != 0.0 and sat * e > 0):
                st[i, S_XE] = x_e + h * e
            out[OUT_RATE, i], out[OUT_U_A, i], out[OUT_X_E, i] = requested, requested, x_e

    @njit(cache=True)
    def _resync(st: np.ndarray, prm: np.ndarray, rate: np.ndarray, inp: np.ndarray,
                mask: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(st.shape[0]):
            if not mask[i]:
                continue
            base = prm[P_BASELINE]
            e = (inp[IN_REF, i] - base) - (inp[IN_MAP, i] - base + st[i, S_X0] - st[i, S_XD])
            K, T, _ = _model(prm, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i])
            kp, ti = T / (K * prm[P_LAMBDA]), py_min(T, 4.0 * prm[P_LAMBDA])
            st[i, S_XE] = ti * (rate[i] / kp - e)

    return _step, _resync


_step, _resync = _entries(FINGERPRINT)


class SmithPIBatch:
    """``n`` Smith-predictor PIs with the settings of ``law``."""

    def __init__(self, law: SmithPredictorPI, n: int) -> None:
        c = law.config
        self.prm = np.array([law.lambda_s, *law.nominal, law.max_delay_s, c.baseline_map_mmhg])
        self.lim = limits_array(c.limits, c.sample_period_s, c.anti_windup)
        length = int(law.max_delay_s / c.sample_period_s) + 2  # the law's deque length
        self.state = np.zeros((n, 5))
        self.history = np.zeros((n, length))
        self.x_e_mmhg_s = self.state[:, S_XE]
        self.reset()

    def reset(self) -> None:
        self.state[:] = 0.0
        self.history[:] = 0.0
        self.state[:, S_HEAD] = self.history.shape[1] - 1

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.state, self.history, self.prm, self.lim, inp.values, active, out.values)

    def resync(self, rate: np.ndarray, inp: BatchLawInput, mask: np.ndarray) -> None:
        _resync(self.state, self.prm, rate, inp.values, mask)
