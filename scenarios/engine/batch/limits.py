"""Pump limits, saturation and anti-windup, compiled: the pieces the supervisor and every
built-in law kernel share (:mod:`lpv_controller_node.law`, operation by operation)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from lpv_controller_node.law import PumpLimits

# the limits array of the law kernels (limits_array)
L_PERIOD, L_U_MAX, L_SLEW, L_ANTI_WINDUP = range(4)


def limits_array(limits: PumpLimits, period_s: float, anti_windup: bool) -> np.ndarray:
    """``[period, u_max, slew (NaN: none), anti_windup]`` for :func:`apply_limits`."""
    slew = math.nan if limits.max_slew_ml_per_h_per_s is None else limits.max_slew_ml_per_h_per_s
    return np.array([period_s, limits.max_rate_ml_per_h, slew, 1.0 if anti_windup else 0.0])


@njit
def py_min(a: float, b: float) -> float:
    """Python's ``min(a, b)`` (the first unless the second is smaller; NaN as Python does)."""
    return b if b < a else a


@njit
def py_max(a: float, b: float) -> float:
    """Python's ``max(a, b)``."""
    return b if b > a else a


@njit
def apply_limits(rate: float, previous: float, period_s: float, u_max: float,
                 slew: float) -> float:
    """:meth:`PumpLimits.apply` (``slew`` NaN: no slew limit)."""
    if not math.isfinite(rate):
        rate = previous
    if not math.isnan(slew):
        step = slew * period_s
        rate = py_min(py_max(rate, previous - step), previous + step)
    return py_min(py_max(rate, 0.0), u_max)


@njit
def saturation(requested: float, delivered: float) -> int:
    """:func:`lpv_controller_node.law.saturation`."""
    if requested > delivered + 1e-12:
        return 1
    if requested < delivered - 1e-12:
        return -1
    return 0


@njit
def conditional_integration(x_e: float, error: float, h: float, saturation: int,
                            direction: float, anti_windup: bool) -> float:
    """:func:`lpv_controller_node.law.conditional_integration`."""
    if anti_windup and saturation != 0 and saturation * direction * error > 0:
        return x_e
    return x_e + h * error


@njit
def integrating_finish(x_e: float, u: float, requested: float, error: float, direction: float,
                       lim: np.ndarray) -> tuple[float, float]:
    """``_IntegratingLaw._finish`` (lpv, pi): the law's own limits on ``requested`` from its last
    rate ``u``, then conditional integration. Returns the new ``(x_e, u)``."""
    h = lim[L_PERIOD]
    delivered = apply_limits(requested, u, h, lim[L_U_MAX], lim[L_SLEW])
    sat = saturation(requested, delivered)
    return conditional_integration(x_e, error, h, sat, direction, lim[L_ANTI_WINDUP] != 0.0), \
        delivered
