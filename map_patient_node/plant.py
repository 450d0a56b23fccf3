"""Pump-rate history and the plant (22) step over its delayed input ``u(t - tau(t))``.

The pump holds a constant rate between breakpoints. The history stores the breakpoints as two
parallel Python lists (start time [s], rate [ml/h]) so that the patient's hot path can look rates
up with :func:`bisect.bisect_right` without allocating arrays. Before the first breakpoint the
rate is 0 ml/h (no infusion before the simulation starts).
"""

from __future__ import annotations

import math
from bisect import bisect_right

__all__ = ["PumpHistory", "hermite_crossing", "plant_substep"]


class PumpHistory:
    """Breakpoints ``(start_s, rate_ml_per_h)`` of a piecewise-constant pump rate.

    The rate on ``[times_s[i], times_s[i + 1])`` is ``rates_ml_per_h[i]``; the first entry starts
    at ``-inf`` with rate 0 ml/h so every lookup finds an interval.
    """

    __slots__ = ("times_s", "rates_ml_per_h")

    def __init__(self) -> None:
        self.times_s: list[float] = [-math.inf]
        self.rates_ml_per_h: list[float] = [0.0]

    def __len__(self) -> int:
        return len(self.times_s)

    @property
    def last_rate_ml_per_h(self) -> float:
        """Rate of the most recent breakpoint [ml/h]."""
        return self.rates_ml_per_h[-1]

    def append(self, start_s: float, rate_ml_per_h: float) -> None:
        """Start holding ``rate_ml_per_h`` [ml/h] at ``start_s`` [s].

        A rate equal to the current one adds no breakpoint; a start time equal to the last
        breakpoint's replaces that breakpoint's rate (a zero-length interval is dropped).

        Raises
        ------
        ValueError
            If ``start_s`` is earlier than the last breakpoint (history is append-only).
        """
        last_t = self.times_s[-1]
        if start_s < last_t:
            raise ValueError(f"start_s={start_s!r} is earlier than the last breakpoint {last_t!r}")
        if rate_ml_per_h == self.rates_ml_per_h[-1]:
            return
        if start_s == last_t and len(self.times_s) > 1:
            self.rates_ml_per_h[-1] = rate_ml_per_h
            # merging may make it equal to the previous interval's rate
            if self.rates_ml_per_h[-2] == rate_ml_per_h:
                self.times_s.pop()
                self.rates_ml_per_h.pop()
            return
        self.times_s.append(start_s)
        self.rates_ml_per_h.append(rate_ml_per_h)

    def rate_at(self, s: float) -> float:
        """Pump rate [ml/h] held at time ``s`` [s] (right-continuous)."""
        i = bisect_right(self.times_s, s) - 1
        return self.rates_ml_per_h[i if i > 0 else 0]

    def prune(self, horizon_s: float) -> None:
        """Drop breakpoints no lookup at ``s >= horizon_s`` [s] can reach.

        The interval containing ``horizon_s`` is kept, so :meth:`rate_at` stays exact for every
        ``s >= horizon_s``.
        """
        times = self.times_s
        k = bisect_right(times, horizon_s) - 1
        if k > 0:
            del times[:k]
            del self.rates_ml_per_h[:k]


def hermite_crossing(ta: float, h: float, tau_a: float, tau_b: float, ma: float, mb: float,
                     target: float, lo: float, guess: float) -> float:
    """Solve ``t - tau_H(t) = target`` for the fraction lam in [lo, 1] of a substep.

    ``tau_H`` is the cubic Hermite interpolant of tau on [ta, ta + h] (values ``tau_a``,
    ``tau_b`` [s], scaled slopes ``ma = h tau'_a``, ``mb = h tau'_b`` [s]); ``t - tau_H`` is
    monotone on [lo, 1] and changes sign there. Safeguarded Newton (bisection fallback).
    """
    d = tau_a - tau_b

    def g(lam: float) -> tuple[float, float]:
        l2 = lam * lam
        l3 = l2 * lam
        tau = ((2 * l3 - 3 * l2 + 1) * tau_a + (l3 - 2 * l2 + lam) * ma
               + (3 * l2 - 2 * l3) * tau_b + (l3 - l2) * mb)
        dtau = (6 * l2 - 6 * lam) * d + (3 * l2 - 4 * lam + 1) * ma + (3 * l2 - 2 * lam) * mb
        return ta + lam * h - target - tau, h - dtau

    a, b = lo, 1.0
    ga = g(a)[0]
    lam = guess if a < guess < b else 0.5 * (a + b)
    for _ in range(60):
        val, slope = g(lam)
        if val == 0.0:
            return lam
        if (val < 0.0) == (ga < 0.0):
            a, ga = lam, val
        else:
            b = lam
        step = lam - val / slope if slope != 0.0 else a - 1.0
        lam_new = step if a < step < b else 0.5 * (a + b)
        if abs(lam_new - lam) <= 1e-15:
            return lam_new
        lam = lam_new
    return lam


def plant_substep(history: PumpHistory, ta: float, h: float, tau_a: float, tau_b: float,
                  K_a: float, K_b: float, T_a: float, T_b: float, x: float,
                  dtau_a: float = 0.0, dtau_b: float = 0.0) -> float:
    """Propagate x of (22) over [ta, ta + h]; returns x(ta + h) [mmHg].

    The pump breakpoints crossed by ``s(t) = t - tau(t)`` are the ones between its exact end
    values; each crossing time is first located with tau linear in t, then solved on the cubic
    Hermite interpolant of tau (end values ``tau_a``, ``tau_b`` [s] and slopes ``dtau_a``,
    ``dtau_b`` [s/s], exact since pump steps only occur at substep ends) by
    :func:`hermite_crossing`. Where tau' crosses 1 the substep is first split so that s is
    monotone on every part. Between crossings u(s) is constant and x follows the exact
    exponential with K [mmHg h/ml] and T [s] interpolated linearly at the piece midpoint.
    Exact when K, T, tau are constant (the default slopes 0).

    Parameters
    ----------
    history : pump breakpoints (rates in ml/h).
    ta, h : substep start and length [s].
    tau_a, tau_b : true delay at the substep ends [s].
    K_a, K_b : sensitivity at the ends [mmHg h/ml]; T_a, T_b : lag at the ends [s].
    x : state of (22) at ``ta`` [mmHg].
    dtau_a, dtau_b : slope of the true delay at the ends [s/s].
    """
    times = history.times_s
    rates = history.rates_ml_per_h
    s_a = ta - tau_a
    ds = (ta + h - tau_b) - s_a
    i = bisect_right(times, s_a) - 1
    if i < 0:
        i = 0
    dK, dT = K_b - K_a, T_b - T_a
    if ds == 0.0 and tau_a == tau_b:
        Kv = (K_a + 0.5 * dK) * rates[i]
        return Kv + (x - Kv) * math.exp(-h / (T_a + 0.5 * dT))
    curved = dtau_a != 0.0 or dtau_b != 0.0 or tau_a != tau_b
    ma, mb = h * dtau_a, h * dtau_b
    if curved and (dtau_a > 1.0 or dtau_b > 1.0 or tau_b - tau_a > h):
        # t - tau(t) may reverse inside the substep (tau' > 1): split it where s' = 0,
        # i.e. where the Hermite slope of tau is 1, so every part is monotone.
        d = tau_a - tau_b
        qa, qb, qc = 6 * d + 3 * ma + 3 * mb, -6 * d - 4 * ma - 2 * mb, ma - h
        roots = []
        if qa == 0.0:
            if qb != 0.0:
                roots.append(-qc / qb)
        else:
            disc = qb * qb - 4 * qa * qc
            if disc > 0.0:
                sq = math.sqrt(disc)
                roots += [(-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa)]
        roots = sorted(r for r in roots if 1e-9 < r < 1.0 - 1e-9)
        if roots:
            lam_prev, tp, dp = 0.0, tau_a, dtau_a
            for lam in [*roots, 1.0]:
                if lam < 1.0:
                    l2 = lam * lam
                    l3 = l2 * lam
                    tn = ((2 * l3 - 3 * l2 + 1) * tau_a + (l3 - 2 * l2 + lam) * ma
                          + (3 * l2 - 2 * l3) * tau_b + (l3 - l2) * mb)
                    dn = ((6 * l2 - 6 * lam) * d + (3 * l2 - 4 * lam + 1) * ma
                          + (3 * l2 - 2 * lam) * mb) / h
                else:
                    tn, dn = tau_b, dtau_b
                x = plant_substep(history, ta + lam_prev * h, (lam - lam_prev) * h, tp, tn,
                                        K_a + lam_prev * dK, K_a + lam * dK,
                                        T_a + lam_prev * dT, T_a + lam * dT, x, dp, dn)
                lam_prev, tp, dp = lam, tn, dn
            return x
    up = ds > 0.0
    s_b = s_a + ds
    j = i + 1 if up else i  # next breakpoint crossed
    nt = len(times)
    lam0 = 0.0
    while True:
        if up:
            crossing = j < nt and times[j] < s_b
            rate = rates[j - 1]
        else:
            crossing = j > 0 and times[j] > s_b
            rate = rates[j]
        if crossing:
            target = times[j]
            lam1 = (target - s_a) / ds
            if curved:
                lam1 = hermite_crossing(ta, h, tau_a, tau_b, ma, mb, target, lam0, lam1)
        else:
            lam1 = 1.0
        lm = 0.5 * (lam0 + lam1)
        Kv = (K_a + lm * dK) * rate
        x = Kv + (x - Kv) * math.exp(-(lam1 - lam0) * h / (T_a + lm * dT))
        if not crossing:
            return x
        lam0 = lam1
        j += 1 if up else -1
