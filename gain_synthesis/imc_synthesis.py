"""The ``lpv-imc`` design: its delay-rate bound, its certificate and independent frozen checks.

``map-testbed synthesize-imc`` regenerates ``lpv_controller_node/data/lpv_imc_design.json``:

1. nu, the bound of |dtau/dt| of the true delay under the law's slew limit S, for a true delay up
   to ``delay_ratio_max`` times the law (:func:`gain_synthesis.derived_bounds.derive_bounds`
   with ``delay_scale = delay_ratio_max``); the certificate needs nu < 1;
2. the small-gain condition of :mod:`lpv_controller_node.imc` checked on the frequency axis
   (||s F||_inf from a dense sweep against its closed form beta / T_d^2);
3. independent frozen checks: the exact 1 s sampled loop of the disturbance path (plant with a
   constant true delay, the law's model, filter and plant inverse, the dead zone inactive: its
   linear worst case) has spectral radius < 1 at every (T, tau_hat, true delay in
   [d_lo, d_hi]) of a grid; the same loop is also checked with K wrong by the factors in
   ``K_TOLD`` (the law told K x 0.7 and x 1.4: robustness beyond the certificate, recorded, not
   required);
4. the largest true/estimated delay ratio at which the frozen loop is still stable, per tau_hat
   (how conservative the certificate is).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from gain_synthesis.derived_bounds import derive_bounds
from gain_synthesis.gain_file import software_versions
from lpv_controller_node.imc_design import ImcDesign
from map_interfaces.bounds import T_RANGE_S

TAU_HAT_GRID_S = (0.0, 2.0, 5.0, 10.0, 20.0, 35.0, 50.0, 70.0)
T_GRID_S = (T_RANGE_S[0], 250.0, T_RANGE_S[1])
K_TOLD = (0.7, 1.4)  # scheduled K / true K of the robustness records (issue 21's mis-scaling)


def delay_rate_bound(design: ImcDesign) -> float:
    """nu: the derived |dtau/dt| bound under the law's slew limit at delay scale c (step 1)."""
    b = derive_bounds(slew_ml_per_h_per_s=design.pump_slew_ml_per_h_per_s,
                      delay_scale=design.delay_ratio_max)
    assert b.dtau_dt_max_slew_s_per_s is not None
    return float(b.dtau_dt_max_slew_s_per_s)


def loop_gain(mu_s: float, tau_m_s: float, T_d_s: float, nu: float, n_freq: int = 4000) -> float:
    """mu ||s F||_inf / sqrt(1 - nu) from a frequency sweep (step 2; < 1 certifies)."""
    w = np.logspace(-5, 3, n_freq)
    s = 1j * w
    F = ((2.0 * T_d_s + tau_m_s) * s + 1.0) / (T_d_s * s + 1.0) ** 2
    return float(mu_s * np.max(np.abs(s * F)) / math.sqrt(1.0 - nu))


def _zoh_weights(delay_s: float, h: float, T: float) -> tuple[int, float, float]:
    """(whole periods d, weight of u_{k-d-1}, weight of u_{k-d}) of a delayed ZOH input."""
    d = int(math.floor(delay_s / h + 1e-12))
    f = delay_s - d * h
    a = math.exp(-h / T)
    w_new = 1.0 - math.exp(-(h - f) / T)
    return d, (1.0 - a) - w_new, w_new


def sampled_loop_radius(design: ImcDesign, T_s: float, tau_hat_s: float, tau_true_s: float,
                        K_ratio: float = 1.0, h: float = 1.0) -> float:
    """Spectral radius of the frozen sampled disturbance-path loop (step 3).

    State [x, x_d, m_d, f1, f2, u_{k-1}, ..., u_{k-N}] in the normalized units K_model = 1 (the
    loop does not depend on K when the model's K is the plant's; ``K_ratio`` = K_true/K_model).
    At t_k the law computes u_k from the state (d_hat = x - x_d, the two filter lags one period
    ahead, the ZOH inverse of the model state), then the plant, the delayed model and the
    delay-free model advance with u_k (:mod:`lpv_controller_node.imc`).
    """
    d_lo, d_hi = design.delay_range_s(tau_hat_s)
    tau_m, mu = 0.5 * (d_lo + d_hi), 0.5 * (d_hi - d_lo) + 0.5 * h
    T_d = design.disturbance_filter_s(mu, tau_m)
    beta, alpha, a = 2.0 * T_d + tau_m, 1.0 - math.exp(-h / T_d), math.exp(-h / T_s)
    dp, wp_old, wp_new = _zoh_weights(tau_true_s, h, T_s)
    dm, wm_old, wm_new = _zoh_weights(tau_m, h, T_s)
    N = max(dp, dm) + 2
    X, XD, MD, F1, F2, U0 = 0, 1, 2, 3, 4, 5  # U0 + j holds u_{k-1-j}
    n = U0 + N
    # u_k = c . state: d_hat = x - x_d; f1+ = f1 + alpha (-d_hat - f1); f2+ = f2 + alpha (f1 - f2)
    f1p = np.zeros(n)
    f1p[F1] = 1.0 - alpha
    f1p[X] -= alpha
    f1p[XD] += alpha
    f2p = np.zeros(n)
    f2p[F2], f2p[F1] = 1.0 - alpha, alpha
    target = f2p + (beta / T_d) * (f1p - f2p)
    c = target.copy()
    c[MD] -= a
    c /= (1.0 - a)                     # ZOH inverse with K_model = 1
    A = np.zeros((n, n))

    def u_row(j: int) -> np.ndarray:   # u_{k-j} as a row of the state (j = 0: the new input)
        if j == 0:
            return c
        row = np.zeros(n)
        row[U0 + j - 1] = 1.0
        return row

    A[X] = K_ratio * (wp_old * u_row(dp + 1) + wp_new * u_row(dp))
    A[X, X] += a
    A[XD] = wm_old * u_row(dm + 1) + wm_new * u_row(dm)
    A[XD, XD] += a
    A[MD] = (1.0 - a) * c
    A[MD, MD] += a
    A[F1], A[F2] = f1p, f2p
    A[U0] = c
    for j in range(1, N):
        A[U0 + j, U0 + j - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def stability_ratio(design: ImcDesign, T_s: float, tau_hat_s: float, ratio_max: float = 8.0
                    ) -> float:
    """Largest true/estimated delay ratio up to which the frozen loop stays stable (step 4)."""
    if tau_hat_s <= 0.0:
        return math.inf
    for ratio in np.arange(1.0, ratio_max + 1e-9, 0.05):
        if sampled_loop_radius(design, T_s, tau_hat_s, float(ratio) * tau_hat_s) >= 1.0:
            return float(ratio) - 0.05
    return math.inf


def verify(design: ImcDesign, n_delays: int = 7) -> tuple[list[dict[str, Any]], bool]:
    """Steps 2-4 on the grids of this module: one record per tau_hat, and whether all pass."""
    records, ok = [], True
    for tau_hat in TAU_HAT_GRID_S:
        d_lo, d_hi = design.delay_range_s(tau_hat)
        tau_m, mu = 0.5 * (d_lo + d_hi), 0.5 * (d_hi - d_lo) + 0.5
        T_d = design.disturbance_filter_s(mu, tau_m)
        gain = loop_gain(mu, tau_m, T_d, design.delay_rate_bound)
        closed = mu * (2.0 * T_d + tau_m) / T_d**2 / math.sqrt(1.0 - design.delay_rate_bound)
        radius = max(sampled_loop_radius(design, T, tau_hat, tau)
                     for T in T_GRID_S for tau in np.linspace(d_lo, d_hi, n_delays))
        k_radius = {f"K_told_{kt:g}": max(sampled_loop_radius(design, T, tau_hat, tau, 1.0 / kt)
                                          for T in T_GRID_S
                                          for tau in np.linspace(d_lo, d_hi, n_delays))
                    for kt in K_TOLD}
        ratio = stability_ratio(design, T_GRID_S[0], tau_hat)
        rec = {"tau_hat_s": tau_hat, "delay_range_s": [d_lo, d_hi], "model_delay_s": tau_m,
               "mu_s": mu, "disturbance_filter_s": T_d, "loop_gain": gain,
               "loop_gain_closed_form": closed, "sampled_radius_max": radius, **k_radius,
               # null: stable at every ratio up to 8 tried (or tau_hat = 0)
               "stable_delay_ratio_at_T_min": ratio if math.isfinite(ratio) else None}
        ok &= bool(gain <= 1.0 / design.small_gain_margin + 1e-6 and radius < 1.0)
        records.append(rec)
    return records, ok


def run_imc_synthesis(design: ImcDesign | None = None) -> tuple[ImcDesign, bool, float]:
    """Steps 1-4: the design with its derived nu, verification and provenance; ok; wall time."""
    t0 = time.perf_counter()
    d = design or ImcDesign()
    d = replace(d, delay_rate_bound=delay_rate_bound(d))
    records, ok = verify(d)
    elapsed = time.perf_counter() - t0
    prov = {"software": software_versions(), "command": " ".join(sys.argv),
            "synthesis_time_s": elapsed,
            "delay_rate_bound_source": (
                "gain_synthesis.derived_bounds.derive_bounds(slew_ml_per_h_per_s="
                f"{d.pump_slew_ml_per_h_per_s:g}, delay_scale={d.delay_ratio_max:g})"
                ".dtau_dt_max_slew_s_per_s")}
    return replace(d, verification=records, provenance=prov), ok, elapsed
