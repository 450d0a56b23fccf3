"""Design box and rate bounds of ``lpv-2dof`` derived from the laws (24a-c), Table I and the pump.

Every bound holds for every patient whose coefficients lie in Table I, any pump history with
0 <= u <= u_max, and (24b) with any offset T0 (T0 = 0: printed law). u_max, the T law's
saturation and tau_max come from the contract (:mod:`map_interfaces.bounds`, written once), and
the box (K, T, tau ranges) is the one the design file carries as its scheduling box: the law
clamps to it, the band certificates cover it (theta1 = 1/T range and rate, the drift of K/T), and
the report judges the visited ranges against it. Derivations (u in ml/h unless stated; the tau law
takes u in ml/s, u_s = u / 3600):

K (24a), a_k K' + K = k0 exp(-k1 u), K(0) = k0.
  The target k0 exp(-k1 u) lies in [k0 e^{-k1 u_max}, k0] and K starts at k0, so K stays in that
  interval (a first-order lag of a signal inside an interval stays inside it).
  => K in [k0_min e^{-k1_max u_max}, k0_max] (:func:`map_interfaces.bounds.K_range_mmhg_h_per_ml`).
  |K'| = |k0 e^{-k1 u} - K| / a_k <= k0 (1 - e^{-k1 u_max}) / a_k
  => |K'| <= k0_max (1 - e^{-k1_max u_max}) / a_k_min.
  Relative rate K'/K = (k0 e^{-k1 u} / K - 1) / a_k and k0 e^{-k1 u} / K in [e^{-k1 u_max},
  e^{k1 u_max}] => K'/K in [(e^{-k1_max u_max} - 1) / a_k_min, (e^{k1_max u_max} - 1) / a_k_min].
T (24b), T = sat[T_min, T_max](T0 + b_T int u dt).
  T in [T_lo, T_hi] = [T_min, T_max] for every T0 (the box's T range; [max(T_min, T0), T_max]
  would be tighter for T0 > T_min, but the printed law has T0 = 0 and the law is scheduled by
  estimates in [T_min, T_max], see map_interfaces.bounds); T' = b_T u (0 when saturated)
  => 0 <= T' <= b_T_max u_max; T'/T in [0, b_T_max u_max / T_lo].
tau (24c), a2 tau''' + a1 tau'' + tau' = b u_s' + u_s, tau = sat[0, tau_max](scale * tau_law).
  tau_law = int u_s dt + G2 u_s with G2(s) = (b - a1 - a2 s) / (a2 s^2 + a1 s + 1)
  (partial fractions of (b s + 1) / (s (a2 s^2 + a1 s + 1))).
  The integral is non-decreasing (u >= 0); for 0 <= u_s <= u_max,s the second term lies in
  [-u_max,s N2, u_max,s P2] with P2, N2 the integrals of the positive and negative parts of the
  impulse response g2 of G2. Hence
  * over any window of length L, tau_law rises by at most u_max,s (L + (P2 + N2))... precisely
    tau_law(t + L) - tau_law(t) <= u_max,s L + u_max,s (P2 + N2), and
  * it never drops by more than W = u_max,s (P2 + N2) below its running maximum (used as the
    band-switching hysteresis).
  Rate: tau' = G u_s + b G u_s', G(s) = 1 / (a2 s^2 + a1 s + 1), impulse response g.
  * with a slew limit (ZOH steps |du| <= S h): |tau'| <= ||g||_1 u_max,s + b_max S_s Z_g,
    Z_g = max over the phase phi of h sum_k |g(phi + k h)| (the ZOH version of ||g||_1);
  * with the slew limit the G2 term of tau_law rises by at most S_s Z_g2 L over a window L
    (Z_g2 likewise for g2), so a window rise is <= u_max,s L + min(W, S_s Z_g2 L);
  * zero-order-hold pump without slew limit (steps |du| <= u_max every h seconds):
    |b G u'| <= b_max u_max,s sup_t sum_k |g(t - k h)| <= b_max u_max,s (||g||_1 / h + max|g|).
  All norms are maximized over Table I (a1, a2 in [5, 15], b in [80, 120]) on a grid that includes
  the corners; the saturation only lowers |tau'|. The true delay is scale * tau_law (scale = 2 in
  paper_delay_underestimate), so every tau bound is multiplied by the scale.
Scheduling ratio theta2 = K / T: d ln theta2 / dt = K'/K - T'/T, in
  [(e^{-k1_max u_max} - 1)/a_k_min - b_T_max u_max / T_lo, (e^{k1_max u_max} - 1)/a_k_min].
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.linalg import expm

from map_interfaces.bounds import MAX_RATE_ML_PER_H, T_RANGE_S, TAU_MAX_S, K_range_mmhg_h_per_ml
from map_interfaces.paper import TABLE_I_RANGES

SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class ImpulseNorms:
    """Norms of the impulse responses of the tau law's factors, maximized over Table I."""

    g_l1: float            # max ||g||_1, g of 1/(a2 s^2 + a1 s + 1) [-]
    g_max: float           # max sup|g| [1/s]
    g2_pos: float          # max integral of g2+ , g2 of (b - a1 - a2 s)/(a2 s^2 + a1 s + 1) [s]
    g2_neg: float          # max integral of g2-  [s]
    g2_range: float        # max (int g2+ + int g2-) [s]
    g_zoh_sum: float       # max over phase of h sum_k |g(phi + k h)|  [-]
    g2_zoh_sum: float      # max over phase of h sum_k |g2(phi + k h)| [s]
    argmax: dict[str, tuple[float, float, float]]


def _impulses(a1: np.ndarray, a2: np.ndarray, numerators: list[tuple[np.ndarray, np.ndarray]],
              t_end_s: float, dt_s: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Impulse responses of (n1 s + n0)/(a2 s^2 + a1 s + 1) for a batch of (a1, a2), exact
    zero-input stepping of the controllable realization (x' = A x, x(0) = [0, 1], g = C x)."""
    m = a1.size
    A = np.zeros((m, 2, 2))
    A[:, 0, 1] = 1.0
    A[:, 1, 0] = -1.0 / a2
    A[:, 1, 1] = -a1 / a2
    E = np.stack([expm(Ai * dt_s) for Ai in A])
    t = np.arange(0.0, t_end_s, dt_s)
    X = np.zeros((t.size, m, 2))
    x = np.zeros((m, 2))
    x[:, 1] = 1.0
    for i in range(t.size):
        X[i] = x
        x = np.einsum("mij,mj->mi", E, x)
    outs = [(X[:, :, 0] * n0 + X[:, :, 1] * n1) / a2 for n1, n0 in numerators]
    return t, outs


def _zoh_sum(g: np.ndarray, dt_s: float, h_s: float) -> np.ndarray:
    """max over the phase phi in [0, h) of h sum_k |g(phi + k h)| (per column of ``g``)."""
    m = int(round(h_s / dt_s))
    n = (g.shape[0] // m) * m
    a = np.abs(g[:n]).reshape(n // m, m, -1)
    return h_s * np.max(np.sum(a, axis=0), axis=0)


@functools.cache  # ~2 s, and the same for every delay scale and slew limit
def impulse_norms(points_per_axis: int = 11, t_end_s: float = 400.0, dt_s: float = 0.01,
                  h_s: float = 1.0) -> ImpulseNorms:
    """L1 / sup norms of the tau-law impulse responses, maximized over a Table I grid
    (``points_per_axis`` values of a1 and a2 each, b at its ends and midpoint)."""
    a1g, a2g, bg = np.meshgrid(np.linspace(*TABLE_I_RANGES["a_tau1_s"], points_per_axis),
                               np.linspace(*TABLE_I_RANGES["a_tau2_s2"], points_per_axis),
                               np.linspace(*TABLE_I_RANGES["b_tau1_s"], 3), indexing="ij")
    a1, a2, b = a1g.ravel(), a2g.ravel(), bg.ravel()
    t, (g, g2) = _impulses(a1, a2, [(np.zeros_like(a1), np.ones_like(a1)), (-a2, b - a1)],
                           t_end_s, dt_s)
    vals = {"g_l1": np.trapezoid(np.abs(g), t, axis=0), "g_max": np.max(np.abs(g), axis=0),
            "g2_pos": np.trapezoid(np.clip(g2, 0.0, None), t, axis=0),
            "g2_neg": np.trapezoid(np.clip(-g2, 0.0, None), t, axis=0)}
    vals["g2_range"] = vals["g2_pos"] + vals["g2_neg"]
    vals["g_zoh_sum"] = _zoh_sum(g, dt_s, h_s)
    vals["g2_zoh_sum"] = _zoh_sum(g2, dt_s, h_s)
    out = {k: float(np.max(v)) for k, v in vals.items()}
    arg = {k: (float(a1[int(np.argmax(v))]), float(a2[int(np.argmax(v))]),
               float(b[int(np.argmax(v))])) for k, v in vals.items()}
    return ImpulseNorms(out["g_l1"], out["g_max"], out["g2_pos"], out["g2_neg"],
                        out["g2_range"], out["g_zoh_sum"], out["g2_zoh_sum"], arg)


@dataclass(frozen=True)
class DerivedBounds:
    """Design box and rate bounds for every Table-I patient (see the module docstring)."""

    u_max_ml_per_h: float
    delay_scale: float
    K_range_mmhg_h_per_ml: tuple[float, float]
    dK_dt_max: float                                  # [mmHg h/ml per s]
    dlnK_dt_range_per_s: tuple[float, float]
    T_range_s: tuple[float, float]                    # the box's T range [T_lo, T_hi]
    dT_dt_max_s_per_s: float
    dlnT_dt_max_per_s: float
    dln_theta2_dt_range_per_s: tuple[float, float]
    tau_range_s: tuple[float, float]
    tau_drop_max_s: float                              # W, below the running maximum
    tau_rise_offset_s: float                           # rise over L <= rate_s L + offset
    tau_sustained_rate_s_per_s: float                  # u_max,s * scale
    dtau_dt_max_zoh_s_per_s: float                     # no slew limit, ZOH pump, period h
    dtau_dt_max_slew_s_per_s: float | None             # with the slew limit
    slew_ml_per_h_per_s: float | None
    sample_period_s: float
    norms: ImpulseNorms

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    def theta2_ratio_range(self, window_s: float) -> tuple[float, float]:
        """Range of theta2(t) / theta2(t - L) for 0 <= L <= window_s (theta2 = K / T)."""
        lo, hi = self.dln_theta2_dt_range_per_s
        return (math.exp(min(lo, 0.0) * window_s), math.exp(max(hi, 0.0) * window_s))


def derive_bounds(u_max_ml_per_h: float = MAX_RATE_ML_PER_H,
                  T_range_s: tuple[float, float] = T_RANGE_S, tau_max_s: float = TAU_MAX_S,
                  delay_scale: float = 1.0, sample_period_s: float = 1.0,
                  slew_ml_per_h_per_s: float | None = None,
                  norms: ImpulseNorms | None = None) -> DerivedBounds:
    """All bounds of the module docstring for the given pump, box and patient-law options
    (``T_range_s``: the box's T range; every rate bound relative to T uses its low end)."""
    tab = TABLE_I_RANGES
    ak_min = tab["a_k_s"][0]
    k0_hi = tab["k0_mmhg_h_per_ml"][1]
    k1_hi = tab["k1_h_per_ml"][1]
    bT_hi = tab["b_T_h_per_ml"][1]
    b_hi = tab["b_tau1_s"][1]
    um = u_max_ml_per_h
    e_dn = math.exp(-k1_hi * um)
    K_range = K_range_mmhg_h_per_ml(um)
    dK = k0_hi * (1.0 - e_dn) / ak_min
    dlnK = ((e_dn - 1.0) / ak_min, (math.exp(k1_hi * um) - 1.0) / ak_min)
    T_lo = T_range_s[0]
    dT = bT_hi * um
    dlnT = dT / T_lo
    nrm = norms or impulse_norms()
    us = um / SECONDS_PER_HOUR
    h = sample_period_s
    zoh = delay_scale * (nrm.g_l1 * us + b_hi * us * (nrm.g_l1 / h + nrm.g_max))
    slew = None
    if slew_ml_per_h_per_s is not None:
        # ZOH pump with steps |du| <= S h: |b G u'| <= b_max S_s sup_phi h sum_k |g(phi + k h)|
        slew = delay_scale * (nrm.g_l1 * us
                              + b_hi * slew_ml_per_h_per_s / SECONDS_PER_HOUR * nrm.g_zoh_sum)
    return DerivedBounds(
        u_max_ml_per_h=um, delay_scale=delay_scale,
        K_range_mmhg_h_per_ml=K_range, dK_dt_max=dK, dlnK_dt_range_per_s=dlnK,
        T_range_s=(T_lo, T_range_s[1]), dT_dt_max_s_per_s=dT, dlnT_dt_max_per_s=dlnT,
        dln_theta2_dt_range_per_s=(dlnK[0] - dlnT, dlnK[1]),
        tau_range_s=(0.0, tau_max_s),
        tau_drop_max_s=delay_scale * us * nrm.g2_range,
        tau_rise_offset_s=delay_scale * us * nrm.g2_range,
        tau_sustained_rate_s_per_s=delay_scale * us,
        dtau_dt_max_zoh_s_per_s=zoh, dtau_dt_max_slew_s_per_s=slew,
        slew_ml_per_h_per_s=slew_ml_per_h_per_s, sample_period_s=h, norms=nrm)
