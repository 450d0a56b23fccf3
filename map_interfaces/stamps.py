"""Sim-time stamps as integer nanoseconds (pure).

Step ``k`` is stamped ``t_k = k h`` as ``k * h_ns`` nanoseconds, so matching by stamp is exact;
the float ``t_s = k * h`` the cores see is computed from ``k`` the same way the in-process loop
computes it.
"""

from __future__ import annotations

import math

#: ``builtin_interfaces/Time.sec`` is an int32: stamps must stay below 2**31 s.
MAX_STAMP_NS = 2**31 * 1_000_000_000


def period_ns(period_s: float) -> int:
    """The control period as integer nanoseconds (stamps are ``k * period_ns``)."""
    return int(round(period_s * 1e9))


def stamp_to_s(ns: int, period_s: float, period_ns_: int) -> float:
    """Seconds of a stamp, computed as ``k * h`` when it is a step time (as the cores do)."""
    if period_ns_ > 0 and ns % period_ns_ == 0:
        return (ns // period_ns_) * period_s
    return ns * 1e-9


def s_to_stamp(t_s: float, period_s: float, period_ns_: int) -> int:
    """Inverse of :func:`stamp_to_s` (integer ns; exact for step times ``k * h``)."""
    if not math.isfinite(t_s):
        return -1
    k = round(t_s / period_s)
    if k * period_s == t_s:
        return int(k) * period_ns_
    return int(round(t_s * 1e9))
