"""``pi`` batched: the fixed-gain PI of :class:`lpv_controller_node.control.PIController`."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.control import PIController
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_MAP,
    IN_REF,
    OUT_RATE,
    OUT_U_A,
    OUT_X_E,
    BatchLawInput,
    BatchLawOutput,
    IntegratingBatch,
)
from scenarios.engine.batch.limits import integrating_finish


def _entries(fp: str) -> tuple[Any, ...]:
    """The compiled entry points, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(x_e: np.ndarray, u: np.ndarray, kp: float, ti: float, lim: np.ndarray,
              inp: np.ndarray, active: np.ndarray, out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(x_e.size):
            if not active[i]:
                continue
            e = inp[IN_REF, i] - inp[IN_MAP, i]
            requested = kp * (e + x_e[i] / ti)
            out[OUT_RATE, i], out[OUT_U_A, i], out[OUT_X_E, i] = requested, requested, x_e[i]
            x_e[i], u[i] = integrating_finish(x_e[i], u[i], requested, e, 1.0, lim)

    @njit(cache=True)
    def _resync(x_e: np.ndarray, u: np.ndarray, kp: float, ti: float, rate: np.ndarray,
                inp: np.ndarray, mask: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(x_e.size):
            if mask[i]:
                e = inp[IN_REF, i] - inp[IN_MAP, i]
                u[i] = rate[i]
                x_e[i] = ti * (rate[i] / kp - e)

    return _step, _resync


_step, _resync = _entries(FINGERPRINT)


class PIBatch(IntegratingBatch):
    """``n`` PI controllers with the settings of ``law``."""

    def __init__(self, law: PIController, n: int) -> None:
        self.kp, self.ti = law.gains.kp_ml_per_h_per_mmhg, law.gains.ti_s
        super().__init__(law.config, n)

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.x_e_mmhg_s, self.u_ml_per_h, self.kp, self.ti, self.lim, inp.values, active,
              out.values)

    def resync(self, rate: np.ndarray, inp: BatchLawInput, mask: np.ndarray) -> None:
        _resync(self.x_e_mmhg_s, self.u_ml_per_h, self.kp, self.ti, rate, inp.values, mask)
