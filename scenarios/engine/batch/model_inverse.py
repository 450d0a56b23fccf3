"""Plant (22) without its delay as the model-based law kernels use it, compiled: the scheduling
clamp and the governed ZOH inverse of :mod:`lpv_controller_node.model_inverse`, operation by
operation, shared by the ``lpv-2dof`` and ``lpv-imc`` kernels (as the Python module is shared by
the two laws)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from scenarios.engine.batch.limits import py_max, py_min

#: the scheduling box at the start of a kernel's constants array (:func:`schedule`)
B_KLO, B_KHI, B_TLO, B_THI, B_TAULO, B_TAUHI = range(6)


@njit
def clamp_scheduling(value: float, lo: float, hi: float, fallback: float) -> tuple[float, bool]:
    """:func:`lpv_controller_node.model_inverse.clamp_scheduling` (``rng`` = ``(lo, hi)``)."""
    if not math.isfinite(value):
        return fallback, True
    if value < lo:
        return lo, True
    if value > hi:
        return hi, True
    return value, False


@njit
def schedule(box: np.ndarray, K: float, T: float, tau: float) -> tuple[float, float, float, bool]:
    """The ``_schedule`` of ``LPV2DOF`` and ``LPVIMC``: (K, T, tau) clamped into the box
    ``box[B_*]`` (non-finite: the smallest K, the smallest T, the largest tau) and whether any
    moved."""
    K, cK = clamp_scheduling(K, box[B_KLO], box[B_KHI], box[B_KLO])
    T, cT = clamp_scheduling(T, box[B_TLO], box[B_THI], box[B_TLO])
    tau, ct = clamp_scheduling(tau, box[B_TAULO], box[B_TAUHI], box[B_TAUHI])
    return K, T, tau, cK or cT or ct


@njit
def governed_inverse(desired: float, rm: float, r: float, K: float, T: float, h: float,
                     previous: float, v_max: float, slew: float) -> tuple[float, float]:
    """:func:`lpv_controller_node.model_inverse.governed_inverse` (``slew`` NaN: None)."""
    a = math.exp(-h / T)
    v_des = (desired - a * rm) / (K * (1.0 - a))
    v_lo, v_hi = 0.0, v_max
    if not math.isnan(slew):
        v_lo = py_max(v_lo, previous - slew * h)
        v_hi = py_min(v_hi, previous + slew * h)
        v_ss, e = r / K, abs(r - rm)
        qa, qb = K / (2.0 * slew * T), e / (slew * T)
        d_max = (-qb + math.sqrt(qb * qb + 4.0 * qa * e)) / (2.0 * qa)
        if r >= rm:
            v_hi = py_max(py_min(v_hi, v_ss + d_max), v_lo)
        else:
            v_lo = py_min(py_max(v_lo, v_ss - d_max), v_hi)
    v = py_min(py_max(v_des, v_lo), v_hi)
    return v, a * rm + K * (1.0 - a) * v
