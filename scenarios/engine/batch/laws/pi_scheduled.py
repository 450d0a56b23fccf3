"""``pi-scheduled`` batched: the SIMC PI of :class:`lpv_controller_node.pi_scheduled.ScheduledPI`,
re-tuned every period on the scheduled K, T, tau, in velocity form with setpoint weight (its one
state per patient: ``b r - y`` of the last period, NaN after a reset or a resync)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.pi_scheduled import NOMINAL, ScheduledPI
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
    BatchLawInput,
    BatchLawOutput,
)
from scenarios.engine.batch.limits import py_max, py_min

# constants (prm)
P_FACTOR, P_TAU_C_MIN, P_WEIGHT, P_K_NOM, P_T_NOM, P_TAU_NOM, P_PERIOD, P_BASELINE = range(8)


@njit
def _gains(prm: np.ndarray, K: float, T: float, tau: float) -> tuple[float, float]:
    """``ScheduledPI.gains`` with :func:`lpv_controller_node.pi_scheduled.simc_gains`."""
    K = K if math.isfinite(K) else prm[P_K_NOM]
    T = T if math.isfinite(T) else prm[P_T_NOM]
    tau = tau if math.isfinite(tau) else prm[P_TAU_NOM]
    theta = py_max(tau, 0.0) + 0.5 * prm[P_PERIOD]
    tau_c = py_max(prm[P_FACTOR] * theta, prm[P_TAU_C_MIN])
    K, T = py_max(K, 1e-3), py_max(T, 1.0)
    return T / (K * (tau_c + theta)), py_min(T, 4.0 * (tau_c + theta))


def _entries(fp: str) -> tuple[Any, ...]:
    """The compiled entry point, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(e_p_prev: np.ndarray, prm: np.ndarray, inp: np.ndarray, active: np.ndarray,
              out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(e_p_prev.size):
            if not active[i]:
                continue
            kp, ti = _gains(prm, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i])
            base = prm[P_BASELINE]
            y, r = inp[IN_MAP, i] - base, inp[IN_REF, i] - base
            e_p = prm[P_WEIGHT] * r - y
            if not math.isfinite(e_p_prev[i]):
                e_p_prev[i] = e_p
            rate = (inp[IN_PREV, i] + kp * (e_p - e_p_prev[i])
                    + kp * prm[P_PERIOD] / ti * (r - y))
            e_p_prev[i] = e_p
            out[OUT_RATE, i], out[OUT_U_A, i] = rate, rate

    return (_step,)


(_step,) = _entries(FINGERPRINT)


class ScheduledPIBatch:
    """``n`` scheduled PIs with the settings of ``law``."""

    def __init__(self, law: ScheduledPI, n: int) -> None:
        c = law.config
        self.prm = np.array([law.tau_c_factor, law.tau_c_min_s, law.setpoint_weight, *NOMINAL,
                             c.sample_period_s, c.baseline_map_mmhg])
        self.e_p_prev_mmhg = np.zeros(n)
        self.reset()

    def reset(self) -> None:
        self.e_p_prev_mmhg[:] = math.nan

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.e_p_prev_mmhg, self.prm, inp.values, active, out.values)

    def resync(self, rate: np.ndarray, inp: BatchLawInput, mask: np.ndarray) -> None:
        """Bumpless, as the law: forget the last error of the patients ``mask``."""
        self.e_p_prev_mmhg[mask] = math.nan
