"""What the virtual cohort does against the design assumptions, and closed-loop step metrics.

* :func:`cohort_rates`: patients ``0..n-1`` of the Table-I cohort (``patient.kind: cohort``,
  seeded by the scenario seed) run in a closed loop (default: the PI baseline of
  ``paper_tracking``, a representative infusion profile that does not depend on the gains under
  study); per patient the largest |dK/dt|, |dT/dt|, |dtau/dt| of the *true* scheduling parameters
  (finite differences at the 1 s control period) and their ranges, compared with the design rate
  bounds and the design box.
* :func:`tracking_metrics`: IAE and per-step settling times of one scenario for a controller.

Only :mod:`scenarios.engine.closed_loop`, :mod:`map_interfaces.scenario` and
:mod:`scenarios.engine.metrics` are used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lpv_controller_node.gain_grid import GainGrid


@dataclass(frozen=True)
class PatientExposure:
    """Largest parameter rates and ranges of one patient's run (units in the names)."""

    patient: int
    k0_mmhg_h_per_ml: float
    max_abs_dK_dt_per_s: float
    max_abs_dT_dt_s_per_s: float
    max_abs_dtau_dt_s_per_s: float
    K_range: tuple[float, float]
    T_range_s: tuple[float, float]
    tau_range_s: tuple[float, float]


def _max_rate(x: np.ndarray, t: np.ndarray) -> float:
    return float(np.max(np.abs(np.diff(x) / np.diff(t)))) if x.size > 1 else 0.0


def cohort_rates(n_patients: int = 50, scenario: str = "paper_tracking", controller: str = "pi",
                 gain_grid: GainGrid | None = None) -> list[PatientExposure]:
    """Run ``n_patients`` cohort patients and record their parameter rates and ranges."""
    from map_interfaces.scenario import load_scenario, parse_scenario
    from map_patient_node.step import patient_coefficients
    from scenarios.engine.closed_loop import simulate

    base = load_scenario(scenario)
    out = []
    for i in range(n_patients):
        data = base.model_dump()
        data["patient"] = {**data["patient"], "kind": "cohort", "cohort_index": i}
        sc = parse_scenario(data, source=f"{base.name}[patient {i}]")
        res = simulate(sc, controller, gain_grid=gain_grid)
        t = np.asarray([r.t_s for r in res.records])
        K = np.asarray([r.K_mmhg_h_per_ml for r in res.records])
        T = np.asarray([r.T_s for r in res.records])
        tau = np.asarray([r.tau_s for r in res.records])
        k0 = float(patient_coefficients(sc).k0_mmhg_h_per_ml)
        out.append(PatientExposure(i, k0, _max_rate(K, t), _max_rate(T, t), _max_rate(tau, t),
                                   (float(K.min()), float(K.max())),
                                   (float(T.min()), float(T.max())),
                                   (float(tau.min()), float(tau.max()))))
    return out


def rate_summary(rows: list[PatientExposure], bounds: tuple[float, float, float],
                 box: tuple[tuple[float, float], ...]) -> dict[str, Any]:
    """Fractions of patients exceeding each rate bound and leaving the design box."""
    names = ("dK_dt_mmhg_h_per_ml_per_s", "dT_dt_s_per_s", "dtau_dt_s_per_s")
    vals = [np.array([r.max_abs_dK_dt_per_s for r in rows]),
            np.array([r.max_abs_dT_dt_s_per_s for r in rows]),
            np.array([r.max_abs_dtau_dt_s_per_s for r in rows])]
    rates = {}
    for name, v, b in zip(names, vals, bounds, strict=True):
        rates[name] = {"bound": b, "median": float(np.median(v)),
                       "p90": float(np.percentile(v, 90)), "max": float(v.max()),
                       "fraction_exceeding": float(np.mean(v > b)),
                       "patients_exceeding": [r.patient for r, x in zip(rows, v, strict=True)
                                              if x > b]}
    (k_lo, k_hi), (t_lo, t_hi), (d_lo, d_hi) = box

    def leaves(r: PatientExposure) -> list[str]:
        why = []
        if r.K_range[0] < k_lo or r.K_range[1] > k_hi:
            why.append("K")
        if r.T_range_s[0] < t_lo or r.T_range_s[1] > t_hi:
            why.append("T")
        if r.tau_range_s[0] < d_lo or r.tau_range_s[1] > d_hi:
            why.append("tau")
        return why

    out_box = {r.patient: leaves(r) for r in rows if leaves(r)}
    return {"n_patients": len(rows), "rates": rates,
            "leave_box": {"fraction": len(out_box) / max(len(rows), 1),
                          "by_parameter": {p: sum(1 for w in out_box.values() if p in w)
                                           for p in ("K", "T", "tau")},
                          "patients": {str(k): v for k, v in out_box.items()}}}


@dataclass(frozen=True)
class TrackingMetrics:
    controller: str
    iae_mmhg_s: float
    settling_times_s: tuple[float, ...]
    time_in_band_fraction: float


def tracking_metrics(controller: str, gain_grid: GainGrid | None = None,
                     scenario: str = "paper_tracking") -> TrackingMetrics:
    """IAE [mmHg s] and per-step settling times [s] (2 mmHg band) of one scenario run."""
    from map_interfaces.scenario import load_scenario
    from scenarios.engine.closed_loop import simulate
    from scenarios.engine.metrics import compute_metrics

    sc = load_scenario(scenario)
    res = simulate(sc, controller, gain_grid=gain_grid)
    rec = res.records
    t = np.asarray([r.t_s for r in rec])
    y = np.asarray([r.map_true_mmhg + r.output_disturbance_mmhg for r in rec])
    ref = np.asarray([r.reference_mmhg for r in rec])
    u = np.asarray([r.infusion_ml_per_h for r in rec])
    m = compute_metrics(t, y, ref, u, [r.mode for r in rec], period_s=sc.control_period_s,
                        max_rate_ml_per_h=sc.controller.limits.max_rate_ml_per_h)
    return TrackingMetrics(controller, float(m.iae_mmhg_s),
                           tuple(float(s.settling_time_s) for s in m.steps),
                           float(m.time_in_band_fraction))
