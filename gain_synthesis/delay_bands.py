"""Delay bands of the ``lpv-2dof`` design: what each band's certificate must cover.

A band is selected by the scheduled delay estimate tau_hat at the controller's decision times,
with hysteresis H on the way down. Its certificate must cover, at *plant* time t, every
admissible value of the total loop delay d(t) = tau(t) + (ZOH sawtooth in [0, h)) and of the
gain drift rho(t) = theta2(t) / theta2(t - d(t)) (the gain applied at t was computed at the
decision time t - d(t)). With the derived bounds of :mod:`gain_synthesis.derived_bounds`:

* estimate model: tau_true in [c_lo tau_hat, c_hi tau_hat] at decision times, capped at
  tau_max; ``exact``: c_lo = c_hi = 1; ``relative``: c_lo = 1, c_hi = 2 (an estimate tau_hat
  covers a true delay up to 2 tau_hat, the paper's 50 % under-estimate);
* drift between decision time and plant time (window d): tau rises by at most
  s (u_max,s d + min(W, S_s Z_g2 d)) (the second term only with the controller's slew limit S,
  see gain_synthesis.derived_bounds) and drops by at most W_s = s W, W = u_max,s g2_range, s the largest
  delay scale of the true law covered (2 for ``relative``);
* hysteresis H = W (law units) + margin: the estimate never drops more than W below its running
  maximum (tau_law = nondecreasing integral + term of range W), so the band index never
  decreases: at most (number of bands - 1) switches, and band i is in use only while
  tau_hat in [a_i - H, a_{i+1}];
=> transport delay at plant time tau in [max(0, c_lo (a_i - H) - min(W_s, s S_s Z_g2 d_hi)),
   d_hi - h], total delay d = tau + sawtooth <= d_hi, d_hi the smallest solution of
   d_hi = min(tau_max, c_hi a_{i+1} + s u_max,s d_hi + min(W_s, s S_s Z_g2 d_hi)) + h;
   |tau'| <= nu = s (||g||_1 u_max,s + b_max S_s Z_g) (gain_synthesis.derived_bounds), < 1 with a slew limit
   rho in [exp(r_lo d_hi), exp(r_hi d_hi)], r_lo, r_hi the bounds of d ln(K/T)/dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gain_synthesis.band_design import BandSpec, Weights
from gain_synthesis.derived_bounds import SECONDS_PER_HOUR, DerivedBounds
from map_interfaces.paper import TABLE_I_RANGES


@dataclass(frozen=True)
class BandPlan:
    """How the tau_hat axis is cut and what the estimates may be wrong by."""

    edges_s: tuple[float, ...]          # tau_hat band edges [s], first 0, last tau_max
    c_hi: float = 2.0                   # true delay up to c_hi * tau_hat [-]
    c_lo: float = 1.0                   # true delay at least c_lo * tau_hat [-]
    delay_scale_max: float = 2.0        # largest true-law scale covered (drift terms) [-]
    hysteresis_margin_s: float = 0.5    # added to the drop bound W [s]
    slew_ml_per_h_per_s: float | None = None   # controller slew limit (tightens the drift)

    def __post_init__(self) -> None:
        e = self.edges_s
        if len(e) < 2 or e[0] != 0.0 or any(b <= a for a, b in zip(e, e[1:], strict=False)):
            raise ValueError(f"edges_s: increasing band edges starting at 0 required, got {e}")
        if not self.c_hi >= self.c_lo > 0.0:
            raise ValueError(f"c_hi, c_lo: need c_hi >= c_lo > 0, got {self.c_hi}, {self.c_lo}")


def hysteresis_s(bounds: DerivedBounds, plan: BandPlan) -> float:
    """H = W (estimate = law, drop bound of the tau law) + margin [s]."""
    w_law = bounds.tau_drop_max_s / bounds.delay_scale
    return w_law + plan.hysteresis_margin_s


def _d_hi(tau_dec_hi: float, Ws: float, rate: float, g2_rate: float, h: float,
          tau_max: float) -> float:
    """Smallest d with d >= min(tau_max, tau_dec_hi + rate d + min(Ws, g2_rate d)) + h
    (fixed point of the window-rise bound; monotone iteration from above)."""
    d = tau_max + h
    for _ in range(200):
        nd = min(tau_max, tau_dec_hi + rate * d + min(Ws, g2_rate * d)) + h
        if abs(nd - d) < 1e-9:
            break
        d = nd
    return d


def band_specs(bounds: DerivedBounds, plan: BandPlan, weights: Weights | list[Weights]
               ) -> list[BandSpec]:
    """One :class:`BandSpec` per band of ``plan`` (see the module docstring); theta1 = 1/T
    covers the box's T range ``bounds.T_range_s``, its rate |T'|/T^2 <= dT_max / T_lo^2."""
    us = bounds.u_max_ml_per_h / SECONDS_PER_HOUR
    s = plan.delay_scale_max
    w_law = bounds.tau_drop_max_s / bounds.delay_scale
    Ws = s * w_law
    rate = s * us
    H = hysteresis_s(bounds, plan)
    h = bounds.sample_period_s
    tau_max = bounds.tau_range_s[1]
    T_lo, T_hi = bounds.T_range_s
    th1 = (1.0 / T_hi, 1.0 / T_lo)
    th1_rate = bounds.dT_dt_max_s_per_s / T_lo ** 2
    g2_rate = math.inf  # rise rate of the G2 term [s/s] (finite only with a slew limit)
    nu = None           # |tau'| bound of the true delay (None: unknown -> F = 2 single channel)
    if plan.slew_ml_per_h_per_s is not None:
        g2_rate = s * plan.slew_ml_per_h_per_s / SECONDS_PER_HOUR * bounds.norms.g2_zoh_sum
        nu = s * (bounds.norms.g_l1 * us + TABLE_I_RANGES["b_tau1_s"][1] * plan.slew_ml_per_h_per_s
                  / SECONDS_PER_HOUR * bounds.norms.g_zoh_sum)
    out = []
    e = plan.edges_s
    ws = weights if isinstance(weights, list) else [weights] * (len(e) - 1)
    for i in range(len(e) - 1):
        a = max(0.0, e[i] - H) if i > 0 else 0.0
        b = e[i + 1]
        d_hi = _d_hi(min(plan.c_hi * b, tau_max), Ws, rate, g2_rate, h, tau_max)
        tau_lo = max(0.0, plan.c_lo * a - min(Ws, g2_rate * d_hi))
        rho = bounds.theta2_ratio_range(d_hi)
        out.append(BandSpec(name=f"band{i}", tau_hat_range_s=(a, b),
                            tau_range_s=(tau_lo, d_hi - h), rho_range=rho,
                            theta1_range_per_s=th1, theta1_rate_per_s2=th1_rate,
                            nu_tau=nu, h_s=h, weights=ws[i]))
    return out
