"""``manual`` batched: the programmed rate of :class:`lpv_controller_node.control.ManualController`."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.control import ManualController
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_T,
    OUT_RATE,
    OUT_U_A,
    OUT_X_E,
    BatchLawInput,
    BatchLawOutput,
)


def _entries(fp: str) -> Any:
    """The compiled entry points, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(start_s: np.ndarray, rates: np.ndarray, inp: np.ndarray, active: np.ndarray,
              out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(active.size):
            if not active[i]:
                continue
            j = np.searchsorted(start_s, inp[IN_T, i] + 1e-9, side="right") - 1  # ManualProgram.rate_at
            requested = rates[j] if j >= 0 else 0.0
            out[OUT_RATE, i], out[OUT_U_A, i], out[OUT_X_E, i] = requested, requested, 0.0

    return _step


_step = _entries(FINGERPRINT)


class ManualBatch:
    """``n`` copies of the manual program of ``law`` (no state, no integrator)."""

    def __init__(self, law: ManualController, n: int) -> None:
        self.start_s = np.asarray(law.program.start_s, dtype=float)
        self.rates = np.asarray(law.program.rate_ml_per_h, dtype=float)
        self.x_e_mmhg_s = np.zeros(n)

    def reset(self) -> None:
        pass

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.start_s, self.rates, inp.values, active, out.values)
