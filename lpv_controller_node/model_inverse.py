"""Plant (22) without its delay as the model-based laws use it (pure core).

Shared by ``lpv-2dof`` (:mod:`lpv_controller_node.two_dof`) and ``lpv-imc``
(:mod:`lpv_controller_node.imc`):

- :func:`clamp_scheduling`: a scheduling value moved into its box (the out-of-box policy);
- :func:`governed_inverse`: one step of the exact zero-order-hold inverse of
  x' = -x/T + (K/T) u, i.e. the rate that moves the model state from r_m to a desired value in
  one period, clipped to what the pump can deliver (0 to v_max, the slew limit S, and a braking
  bound so that a slew-limited input can come back to r/K before r_m passes r).
"""

from __future__ import annotations

import math


def clamp_scheduling(value: float, rng: tuple[float, float], fallback: float) -> tuple[float, bool]:
    """``value`` clamped to ``rng`` (``fallback`` if non-finite) and whether it moved."""
    if not math.isfinite(value):
        return fallback, True
    if value < rng[0]:
        return rng[0], True
    if value > rng[1]:
        return rng[1], True
    return value, False


def governed_inverse(desired: float, rm: float, r: float, K: float, T: float, h: float,
                     previous: float, v_max: float, slew: float | None) -> tuple[float, float]:
    """(deliverable rate v [ml/h], next model state [mmHg]) toward ``desired`` (paper (22)).

    ``rm`` the model state and ``r`` its final target [mmHg, deviations], ``K`` [mmHg h/ml],
    ``T`` and ``h`` [s], ``previous`` the last rate of this input [ml/h], ``v_max`` its upper
    limit, ``slew`` S [ml/h per s] or None. The model advances with the deliverable v, so it never
    assumes what the pump cannot do.
    """
    a = math.exp(-h / T)
    v_des = (desired - a * rm) / (K * (1.0 - a))   # exact ZOH inverse of (22), tau = 0
    v_lo, v_hi = 0.0, v_max
    if slew is not None:
        v_lo = max(v_lo, previous - slew * h)
        v_hi = min(v_hi, previous + slew * h)
        # braking: ramping back from v_ss + D (v_ss = r/K) at the slew rate S takes D/S and
        # raises r_m by at most K D^2 / (2 S T) + e D / (S T), e = |r - r_m|; D is the
        # positive root of (K / 2ST) D^2 + (e / ST) D - e = 0
        v_ss, e = r / K, abs(r - rm)
        qa, qb = K / (2.0 * slew * T), e / (slew * T)
        d_max = (-qb + math.sqrt(qb * qb + 4.0 * qa * e)) / (2.0 * qa)
        if r >= rm:
            v_hi = max(min(v_hi, v_ss + d_max), v_lo)
        else:
            v_lo = min(max(v_lo, v_ss - d_max), v_hi)
    v = min(max(v_des, v_lo), v_hi)
    return v, a * rm + K * (1.0 - a) * v
