"""What both designs (gridded and polytopic) do to ship a gain: from a design gain to the file.

* :func:`implementation_gain`: the quasi-static equivalent with k_u = 0 that the 1 s sampled
  controller can realize (see :mod:`gain_synthesis.gridded`);
* :func:`closed_loop_checks`: frozen roots (two methods), sampled radius and frozen H-inf norm;
* :func:`build_gain_grid`: the :class:`~lpv_controller_node.gain_grid.GainGrid` over (K, T, tau);
* the records every file carries: :func:`provenance` (with :func:`software_versions`),
  :func:`gamma_record`, :func:`delay_record`, :func:`box_record`, :func:`certificate_summary`,
  and :func:`finite_or_str` for numbers that may be infinite (JSON has no inf).
"""

from __future__ import annotations

import datetime as _dt
import math
import platform
import sys
from typing import Any

import numpy as np

from gain_synthesis.certify import Certificate
from gain_synthesis.config import SynthesisConfig
from gain_synthesis.gridded import Rho, Theorem2Setup
from gain_synthesis.model import physical_gamma_lower_bound
from gain_synthesis.verify import closed_loop as cl_matrices
from gain_synthesis.verify import hinf_frozen, rightmost_root, sampled_spectral_radius
from lpv_controller_node.gain_grid import GainGrid

IMPLEMENTATION_RULE = "k' = k Lambda/(Lambda - Omega k_u) on (x, x_e), k_u' = 0"


def finite_or_str(x: float) -> float | str:
    """``x`` as a float if finite, else its string (``"inf"``): JSON has no infinity."""
    return float(x) if math.isfinite(x) else str(x)


def implementation_gain(K_phys: np.ndarray, Lambda: float, Omega: float) -> np.ndarray:
    """Quasi-static equivalent with k_u = 0: u = Omega (k_x x + k_xe x_e) / (Lambda - Omega k_u)."""
    k = np.asarray(K_phys, dtype=float).reshape(1, 3)
    factor = Lambda / (Lambda - Omega * k[0, 1])
    out = k * factor
    out[0, 1] = 0.0
    return out


def build_gain_grid(cfg: SynthesisConfig, gains: dict[Rho, np.ndarray], setup: Theorem2Setup,
                    certificate: str, design: dict[str, Any], verification: dict[str, Any],
                    provenance: dict[str, Any]) -> GainGrid:
    """Gain grid over (K, T, tau); with tau-independent gains the tau axis is the box edges."""
    axes = setup.grid.axes
    K_ax, T_ax = np.asarray(axes[0]), np.asarray(axes[1])
    tau_box = cfg.box[2]
    tau_ax = np.asarray(axes[2]) if cfg.model.tau_dependence else np.asarray(tau_box)
    G = np.zeros((len(K_ax), len(T_ax), len(tau_ax), 3))
    for i, K in enumerate(K_ax):
        for j, T in enumerate(T_ax):
            for k, tau in enumerate(tau_ax):
                key = (float(K), float(T), float(tau) if cfg.model.tau_dependence
                       else float(axes[2][0]))
                G[i, j, k] = gains[key].reshape(3)
    c = cfg.constants()
    return GainGrid(K_axis_mmhg_h_per_ml=K_ax, T_axis_s=T_ax, tau_axis_s=tau_ax, gains=G,
                    Lambda_per_s=c.Lambda_per_s, Omega_per_s=c.Omega_per_s,
                    certificate=certificate, design=design, verification=verification,
                    provenance=provenance)


def constant_gains(setup: Theorem2Setup, gain: np.ndarray) -> dict[Rho, np.ndarray]:
    """The same gain at every design point (exact everywhere under multilinear interpolation)."""
    return {rho: np.asarray(gain).reshape(1, 3) for _i, rho, _s in setup.points()}


def closed_loop_checks(cfg: SynthesisConfig, grid: GainGrid, gamma: float) -> dict[str, Any]:
    """Frozen roots (two methods), sampled radius and frozen H-inf norm across box and delays."""
    v = cfg.model.verification
    c = cfg.constants()
    h = cfg.model.implementation.sample_period_s
    (k_lo, k_hi), (t_lo, t_hi), _ = cfg.box
    Ks = sorted(set(np.linspace(k_lo, k_hi, 2 * len(grid.K_axis_mmhg_h_per_ml) - 1).tolist()))
    Ts = sorted(set(np.linspace(t_lo, t_hi, 2 * len(grid.T_axis_s) - 1).tolist()))
    rows = []
    worst_root, worst_rad, worst_hinf, worst_gap = -math.inf, 0.0, 0.0, 0.0
    for K in Ks:
        for T in Ts:
            for tau in v.delays_s:
                g = grid.lookup(K, T, tau).gain
                A0, A1, _, _ = cl_matrices(g, K, T, c)
                rr = rightmost_root(A0, A1, tau, v.chebyshev_nodes)
                rad = sampled_spectral_radius(g, K, T, tau, h, c.Lambda_per_s, c.Omega_per_s)
                hn, wpk = hinf_frozen(g, K, T, tau, c, v.n_freq)
                worst_root = max(worst_root, rr.rightmost_chebyshev_per_s)
                worst_gap = max(worst_gap, abs(rr.rightmost_chebyshev_per_s
                                               - rr.rightmost_newton_per_s))
                worst_rad = max(worst_rad, rad)
                worst_hinf = max(worst_hinf, hn)
                rows.append([K, T, tau, rr.rightmost_chebyshev_per_s, rr.rightmost_newton_per_s,
                             rad, hn, wpk])
    return {
        "points": "K x T at grid nodes and midpoints, delays " + str(list(v.delays_s)),
        "columns": ["K", "T_s", "tau_s", "root_chebyshev_per_s", "root_newton_per_s",
                    "sampled_spectral_radius", "hinf_frozen", "hinf_peak_rad_per_s"],
        "rows": rows,
        "continuous_stable": bool(worst_root < 0),
        "worst_rightmost_root_per_s": worst_root,
        "max_root_method_gap_per_s": worst_gap,
        "sampled_period_s": h,
        "sampled_stable": bool(worst_rad < 1),
        "worst_sampled_spectral_radius": worst_rad,
        "max_frozen_hinf": worst_hinf,
        "gamma_certified": gamma,
        "hinf_below_gamma": bool(worst_hinf <= gamma),
    }


def checks_pass(checks: dict[str, Any]) -> bool:
    """All three closed-loop checks of :func:`closed_loop_checks` passed."""
    return bool(checks["continuous_stable"] and checks["sampled_stable"]
                and checks["hinf_below_gamma"])


def certificate_summary(c: Certificate | None) -> dict[str, Any]:
    """The file's record of a numpy certificate (``not_certified`` if there is none)."""
    if c is None:
        return {"outcome": "not_certified"}
    out: dict[str, Any] = {"outcome": c.outcome.value, "gamma": finite_or_str(c.gamma),
                           "max_lmi_eig": finite_or_str(c.max_lmi_eig),
                           "min_pos_eig": finite_or_str(c.min_pos_eig)}
    if c.n_points is not None:
        out["n_points"] = c.n_points
    out["n_lmis"] = c.n_lmis
    if c.where is not None:
        out["where"] = c.where
    return out


def gamma_record(cfg: SynthesisConfig) -> dict[str, Any]:
    """What gamma refers to (units of z and w) and the physical lower bound sqrt(2) psi / K_min."""
    c = cfg.constants()
    bound = physical_gamma_lower_bound(c.psi, cfg.box[0][0]) * c.Lambda_per_s / c.Omega_per_s
    return {"gamma_refers_to": f"z = [phi x_e, psi u_a], x_e in mmHg * ({c.xe_time_unit_s} s), "
                               "w = [r, d_o] in mmHg, u_a in ml/h",
            "xe_time_unit_s": c.xe_time_unit_s,
            "gamma_lower_bound_sqrt2_psi_over_Kmin": bound}


def box_record(cfg: SynthesisConfig) -> dict[str, list[float]]:
    """The (K, T, tau) box with units in the keys."""
    return {"K_mmhg_h_per_ml": list(cfg.box[0]), "T_s": list(cfg.box[1]),
            "tau_s": list(cfg.box[2])}


def delay_record(cfg: SynthesisConfig, setup: Theorem2Setup) -> dict[str, Any]:
    """Delay data of (19) (tau_n, mu, nu_tau, F of (8)) and the performance weights."""
    m, c = cfg.model, cfg.constants()
    return {"tau_n_s": m.tau_n_s, "mu_s": m.mu_s, "nu_tau": m.nu_tau, "F_nu_tau": setup.F,
            "weights": {"phi": c.phi, "psi": c.psi}}


def software_versions() -> dict[str, str]:
    """Versions of Python and of the numerical stack that produced a file."""
    import clarabel
    import cvxpy
    import scipy

    return {"python": sys.version.split()[0], "numpy": np.__version__, "scipy": scipy.__version__,
            "cvxpy": cvxpy.__version__, "clarabel": getattr(clarabel, "__version__", "?"),
            "platform": platform.platform()}


def provenance(cfg: SynthesisConfig, command: str, elapsed_s: float,
               **extra: Any) -> dict[str, Any]:
    """Provenance record of a gain-grid file: software, command, time, config, elapsed time."""
    return {"software": software_versions(), "command": command,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "config": cfg.raw, "elapsed_s": elapsed_s, **extra}
