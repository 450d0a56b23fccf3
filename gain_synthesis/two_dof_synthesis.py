"""The ``lpv-2dof`` design pipeline: derived bounds -> delay bands -> certified gains -> file.

Steps (``map-testbed synthesize-2dof``, regenerates ``lpv_controller_node/data/lpv_2dof_design.json``):

1. bounds of the box and the rates from (24a-c), Table I and the pump (:mod:`derived_bounds`);
2. one :class:`~gain_synthesis.band_design.BandSpec` per band of tau_hat (:mod:`delay_bands`);
3. the min-gamma Theorem 2 design of every band, numpy re-checked (:func:`design_band`);
4. the widest delay range each shipped gain is still certified on (:func:`extend_band`), the
   shipped certificate;
5. the largest certified drift interval of each gain (:func:`rho_margin`, the K policy);
6. independent frozen checks of every band (:func:`verify_band`): the exact 1 s sampled loop
   (:func:`gain_synthesis.verify.sampled_spectral_radius`) on a grid of K, T and constant delays
   across the certified range, the continuous delay loop's rightmost root and its frozen
   H-infinity norm against the certified gamma.

:class:`TwoDofSettings` holds the choices; its defaults are those selected on the training
cohort seed 1000 (docs/synthesis.md, "Selection"). The reference path's defaults are those of
:class:`lpv_controller_node.two_dof_design.ReferencePath` (one source); u_max, the T box and
tau_max come from :mod:`map_interfaces.bounds` through :func:`derive_bounds`.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from gain_synthesis.band_design import (
    BandDesign,
    BandSpec,
    Weights,
    design_band,
    extend_band,
    rho_margin,
)
from gain_synthesis.delay_bands import BandPlan, band_specs, hysteresis_s
from gain_synthesis.derived_bounds import derive_bounds
from gain_synthesis.gain_file import software_versions
from gain_synthesis.verify import (
    hinf_sweep,
    rightmost_root,
    sampled_spectral_radius,
    sweep_frequencies,
)
from lpv_controller_node.two_dof_design import FILE_KIND, SCHEMA_VERSION, ReferencePath
from map_interfaces.bounds import TAU_MAX_S

#: Fields of :class:`DerivedBounds` that are the box: the file keeps them once, in ``scheduling``.
BOX_FIELDS = ("K_range_mmhg_h_per_ml", "T_range_s", "tau_range_s")


@dataclass(frozen=True)
class TwoDofSettings:
    """The design choices (defaults: selected on training seed 1000, docs/synthesis.md)."""

    band_edges_s: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, TAU_MAX_S)
    c_hi: float = 1.25                       # true delay covered up to c_hi * tau_hat
    slew_ml_per_h_per_s: float = 2.0         # the law's slew limit
    weights: Weights = field(default_factory=Weights)
    #: the law's reference path (the file's ``reference``; defaults: ReferencePath's)
    reference: ReferencePath = field(default_factory=ReferencePath)


def band_certificate(d: BandDesign) -> dict[str, Any]:
    """File record of one band certificate (where it holds and with which multipliers)."""
    b, c = d.band, d.certificate
    return {"tau_range_s": list(b.tau_range_s), "d_range_s": list(b.d_range_s),
            "delay_channel_range_s": list(b.delay_range_s), "tau_n_s": b.tau_n_s,
            "mu_s": b.mu_s, "nu_tau": b.nu_tau, "F": b.F, "sawtooth_channel": b.split,
            "h_q_s": b.h_q_s, "h_s": b.h_s, "rho_range": list(b.rho_range),
            "theta1_range_per_s": list(b.theta1_range_per_s),
            "theta1_rate_per_s2": b.theta1_rate_per_s2, "weights": asdict(b.weights),
            "gamma": d.gamma if math.isfinite(d.gamma) else "inf",
            "lambda2_s": d.lambda2_s, "lambda3": d.lambda3, "kappa": d.kappa, "path": d.path,
            "numpy_recheck": None if c is None else {
                "outcome": c.outcome.value, "max_lmi_eig": c.max_lmi_eig,
                "min_pos_eig": c.min_pos_eig, "n_lmis": c.n_lmis, "where": c.where},
            "n_solves": d.n_solves, "elapsed_s": d.elapsed_s}


def _frozen_loop(kn: np.ndarray, theta1: float, w: Weights
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A0, A1, B1, C, D) of the frozen continuous band loop (normalized, rho = 1)."""
    A0 = np.array([[-theta1, 0.0], [-1.0, 0.0]])
    A1 = np.array([[kn[0], kn[1]], [0.0, 0.0]])
    B1 = np.array([[0.0, 1.0], [1.0, 0.0]])
    C = np.array([[0.0, w.phi_e], [-w.phi_x, 0.0], [w.psi * kn[0], w.psi * kn[1]]])
    D = np.array([[0.0, 0.0], [w.phi_x, 0.0], [0.0, 0.0]])
    return A0, A1, B1, C, D


def verify_band(band: BandSpec, gain_normalized: np.ndarray, gamma: float,
                K_range: tuple[float, float], n_points: int = 3, n_delays: int = 5
                ) -> dict[str, Any]:
    """Independent frozen checks of one band (module docstring, step 6).

    The sampled loop is :func:`gain_synthesis.verify.sampled_matrix` with k_u = 0 and the paper's
    fast actuator filter (Lambda = Omega = 50 rad/s: the pump rate is (1 - e^-50) times the
    command, i.e. the ZOH pump of the law).
    """
    kn = np.asarray(gain_normalized, float)
    th_lo, th_hi = band.theta1_range_per_s
    tau_lo, tau_hi = band.tau_range_s
    h = band.h_s
    radius, root, hinf = 0.0, -math.inf, 0.0
    w = sweep_frequencies(2000, (-6.0, 1.0))
    for K in np.linspace(K_range[0], K_range[1], n_points):
        for theta1 in np.linspace(th_lo, th_hi, n_points):
            T = 1.0 / theta1
            k_phys = np.array([T / K * kn[0], 0.0, T / K * kn[1]])
            for tau in np.linspace(tau_lo, tau_hi, n_delays):
                radius = max(radius, sampled_spectral_radius(k_phys, K, T, tau, h, 50.0, 50.0))
    for theta1 in np.linspace(th_lo, th_hi, n_points):
        A0, A1, B1, C, D = _frozen_loop(kn, theta1, band.weights)
        for tau in np.linspace(tau_lo, tau_hi, n_delays):
            if tau > 0:
                rr = rightmost_root(A0, A1, tau)
                root = max(root, rr.rightmost_chebyshev_per_s, rr.rightmost_newton_per_s)
            else:
                root = max(root, float(np.max(np.linalg.eigvals(A0 + A1).real)))
            hinf = max(hinf, hinf_sweep(A0, A1, B1, C, D, tau, w)[0])
    return {"band": band.name, "sampled_radius_max": radius, "sampled_stable": radius < 1.0,
            "rightmost_root_max_per_s": root, "continuous_stable": root < 0.0,
            "frozen_hinf_max": hinf, "gamma": gamma, "hinf_below_gamma": hinf <= gamma,
            "grid": {"K": n_points, "T": n_points, "delays": n_delays}}


@dataclass(frozen=True)
class TwoDofRun:
    """Result of :func:`run_two_dof_synthesis`: the file document, status and wall time."""

    document: dict[str, Any]
    ok: bool
    elapsed_s: float


def run_two_dof_synthesis(settings: TwoDofSettings | None = None, *, margins: bool = True,
                          log: Callable[[str], None] | None = None) -> TwoDofRun:
    """Run the pipeline of the module docstring; ``margins=False`` skips step 5 (quick runs)."""
    s = settings or TwoDofSettings()
    say = log or (lambda _msg: None)
    t0 = time.perf_counter()
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")  # re-checked in numpy
    bounds = derive_bounds(slew_ml_per_h_per_s=s.slew_ml_per_h_per_s)
    plan = BandPlan(s.band_edges_s, c_hi=s.c_hi, delay_scale_max=max(s.c_hi, 1.0),
                    slew_ml_per_h_per_s=s.slew_ml_per_h_per_s)
    K_range = bounds.K_range_mmhg_h_per_ml
    bands, verification, ok = [], [], True
    specs = band_specs(bounds, plan, s.weights)
    for spec in specs:
        d = design_band(spec)
        say(f"{spec.name}: tau_hat {spec.tau_hat_range_s[0]:.1f}-{spec.tau_hat_range_s[1]:.1f} s,"
            f" d {spec.d_range_s[0]:.1f}-{spec.d_range_s[1]:.1f} s, gamma {d.gamma:.4g}, "
            f"{d.elapsed_s:.1f} s")
        if not math.isfinite(d.gamma):
            ok = False
            bands.append({"name": spec.name, "design_certificate": band_certificate(d)})
            continue
        shipped = extend_band(d, bounds.dln_theta2_dt_range_per_s, bounds.tau_range_s[1])
        say(f"  shipped certificate: tau {shipped.band.tau_range_s[0]:.1f}-"
            f"{shipped.band.tau_range_s[1]:.1f} s, gamma {shipped.gamma:.4g}")
        rec: dict[str, Any] = {
            "name": spec.name, "tau_hat_lo_s": s.band_edges_s[len(bands)],
            "tau_hat_hi_s": s.band_edges_s[len(bands) + 1],
            "tau_hat_in_use_s": list(spec.tau_hat_range_s),
            "kn_x_per_s": float(d.gain_normalized[0]),
            "kn_e_per_s2": float(d.gain_normalized[1]),
            "certificate": band_certificate(shipped), "design_certificate": band_certificate(d)}
        if margins:
            rec["rho_margin"] = list(rho_margin(d))
            say(f"  rho certified in {rec['rho_margin']} (needed {list(spec.rho_range)})")
        for which, dd in (("design", d), ("shipped", shipped)):
            v = verify_band(dd.band, d.gain_normalized, dd.gamma, K_range)
            v["certificate"] = which
            ok &= bool(v["sampled_stable"] and v["continuous_stable"] and v["hinf_below_gamma"])
            verification.append(v)
        bands.append(rec)
    elapsed = time.perf_counter() - t0
    doc = {
        "schema_version": SCHEMA_VERSION, "kind": FILE_KIND,
        "certified_loop": "sampled-1s-zoh",
        "certified_loop_note": (
            "Each band certificate bounds the L2 gain of the 1 s sampled loop that runs: ZOH "
            "pump, Euler integrator in the controller, time-varying transport delay and ZOH "
            "sawtooth as separate small-gain channels, gain drift rho = theta2(t)/theta2(t_k) "
            "over the loop delay, theta1 = 1/T and its rate; whole box by convexity (vertices)."),
        "bands": bands,
        "reference": asdict(s.reference),
        # the box: the law's clamp and what every band certificate covers (its one copy)
        "scheduling": {"K_range_mmhg_h_per_ml": list(K_range),
                       "T_range_s": list(bounds.T_range_s),
                       "tau_range_s": list(bounds.tau_range_s),
                       "hysteresis_s": hysteresis_s(bounds, plan)},
        "pump_slew_ml_per_h_per_s": s.slew_ml_per_h_per_s,
        "bounds": {k: v for k, v in bounds.to_dict().items() if k not in BOX_FIELDS},
        "plan": asdict(plan),
        "selection": {**{k: v for k, v in asdict(s).items() if k != "reference"},
                      "training_seed": 1000,
                      "note": "chosen on the training cohort seed 1000 (docs/synthesis.md); the "
                              "reference path chosen is the file's reference"},
        "verification": verification,
        "provenance": {"software": software_versions(), "command": " ".join(sys.argv),
                       "synthesis_time_s": elapsed},
    }
    return TwoDofRun(doc, ok, elapsed)
