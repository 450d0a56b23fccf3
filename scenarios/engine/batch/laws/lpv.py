"""``lpv`` batched: the gain-scheduled state feedback of :class:`lpv_controller_node.control.LPVController`
with the gain lookup of :meth:`lpv_controller_node.gain_grid.GainGrid.lookup` (clamped, flagged)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from lpv_controller_node.control import LPVController
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_K,
    IN_MAP,
    IN_REF,
    IN_T_LAG,
    IN_TAU,
    OUT_CLAMPED,
    OUT_RATE,
    OUT_U_A,
    OUT_X_E,
    BatchLawInput,
    BatchLawOutput,
    IntegratingBatch,
)
from scenarios.engine.batch.limits import integrating_finish, py_max, py_min

# constants (prm)
P_A, P_B, P_DC, P_BASELINE = range(4)


@njit
def _axis(axis: np.ndarray, value: float, fallback: float) -> tuple[int, int, float, bool]:
    """One axis of ``GainGrid.lookup``: (lower node, upper node, weight, clamped)."""
    v = value
    clamped = False
    if not math.isfinite(v):
        v, clamped = fallback, True
    lo, hi = axis[0], axis[-1]
    if v < lo or v > hi:
        v, clamped = py_min(py_max(v, lo), hi), True
    n = axis.size
    if n == 1:
        return 0, 0, 0.0, clamped
    i = int(np.searchsorted(axis, v, side="right")) - 1
    i = min(max(i, 0), n - 2)
    w = (v - axis[i]) / (axis[i + 1] - axis[i])
    return i, i + 1, w, clamped


@njit
def lookup(Kax: np.ndarray, Tax: np.ndarray, tax: np.ndarray, g: np.ndarray, K: float, T: float,
           tau: float, gain: np.ndarray) -> bool:
    """``GainGrid.lookup(K, T, tau)``: the trilinear gain into ``gain`` (3,); returns clamped.

    A non-finite coordinate takes the conservative box value (largest K, smallest T, largest
    tau), as the core does."""
    i0, i1, wi, ci = _axis(Kax, K, Kax[-1])
    j0, j1, wj, cj = _axis(Tax, T, Tax[0])
    k0, k1, wk, ck = _axis(tax, tau, tax[-1])
    for m in range(3):
        c00 = g[i0, j0, k0, m] * (1 - wk) + g[i0, j0, k1, m] * wk
        c01 = g[i0, j1, k0, m] * (1 - wk) + g[i0, j1, k1, m] * wk
        c10 = g[i1, j0, k0, m] * (1 - wk) + g[i1, j0, k1, m] * wk
        c11 = g[i1, j1, k0, m] * (1 - wk) + g[i1, j1, k1, m] * wk
        c0 = c00 * (1 - wj) + c01 * wj
        c1 = c10 * (1 - wj) + c11 * wj
        gain[m] = c0 * (1 - wi) + c1 * wi
    return ci or cj or ck


def _entries(fp: str) -> tuple[Any, ...]:
    """The compiled entry points, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def _step(x_e: np.ndarray, u: np.ndarray, Kax: np.ndarray, Tax: np.ndarray, tax: np.ndarray,
              g: np.ndarray, prm: np.ndarray, lim: np.ndarray, inp: np.ndarray, active: np.ndarray,
              out: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        gain = np.empty(3)
        for i in range(x_e.size):
            if not active[i]:
                continue
            y = inp[IN_MAP, i] - prm[P_BASELINE]
            r = inp[IN_REF, i] - prm[P_BASELINE]
            clamped = lookup(Kax, Tax, tax, g, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i], gain)
            k_x, k_u, k_xe = gain[0], gain[1], gain[2]
            u_a = k_x * y + k_u * u[i] + k_xe * x_e[i]
            requested = prm[P_A] * u[i] + prm[P_B] * u_a
            out[OUT_RATE, i], out[OUT_U_A, i], out[OUT_X_E, i] = requested, u_a, x_e[i]
            out[OUT_CLAMPED, i] = 1.0 if clamped else 0.0
            x_e[i], u[i] = integrating_finish(x_e[i], u[i], requested, r - y,
                                              math.copysign(1.0, k_xe), lim)

    @njit(cache=True)
    def _resync(x_e: np.ndarray, u: np.ndarray, Kax: np.ndarray, Tax: np.ndarray, tax: np.ndarray,
                g: np.ndarray, prm: np.ndarray, rate: np.ndarray, inp: np.ndarray,
                mask: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        gain = np.empty(3)
        for i in range(x_e.size):
            if not mask[i]:
                continue
            y = inp[IN_MAP, i] - prm[P_BASELINE]
            lookup(Kax, Tax, tax, g, inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i], gain)
            k_x, k_u, k_xe = gain[0], gain[1], gain[2]
            u[i] = rate[i]
            u_a = rate[i] / prm[P_DC]
            if k_xe != 0:
                x_e[i] = (u_a - k_x * y - k_u * rate[i]) / k_xe

    return _step, _resync


_step, _resync = _entries(FINGERPRINT)


class LPVBatch(IntegratingBatch):
    """``n`` LPV controllers with the gain grid and settings of ``law``."""

    def __init__(self, law: LPVController, n: int) -> None:
        grid = law.gain_grid
        self.axes = tuple(np.ascontiguousarray(a, dtype=float) for a in grid.axes)
        self.gains = np.ascontiguousarray(grid.gains, dtype=float)
        c = law.config
        # the law's own ZOH coefficients of the actuator filter (one source: its constructor)
        self.prm = np.array([law._a, law._b, grid.Omega_per_s / grid.Lambda_per_s,
                             c.baseline_map_mmhg])
        super().__init__(c, n)

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None:
        _step(self.x_e_mmhg_s, self.u_ml_per_h, *self.axes, self.gains, self.prm, self.lim,
              inp.values, active, out.values)

    def resync(self, rate: np.ndarray, inp: BatchLawInput, mask: np.ndarray) -> None:
        _resync(self.x_e_mmhg_s, self.u_ml_per_h, *self.axes, self.gains, self.prm, rate,
                inp.values, mask)
