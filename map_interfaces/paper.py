"""Numbers of the paper that several packages use (Tasoujian et al., arXiv 2004.04282).

Table I: uniform ranges of the coefficients of the parameter laws (24a-c) of the virtual patient,
keyed by the unit-suffixed field names of ``map_patient_node.coefficients.PatientCoefficients``.
Table II: the paper's design parameters (gamma's units are not stated in the paper).
"""

from __future__ import annotations

TABLE_I_RANGES: dict[str, tuple[float, float]] = {
    "a_k_s": (500.0, 600.0),
    "k0_mmhg_h_per_ml": (0.1, 1.0),
    "k1_h_per_ml": (0.002, 0.007),
    "b_T_h_per_ml": (1e-4, 3e-4),
    "a_tau1_s": (5.0, 15.0),
    "a_tau2_s2": (5.0, 15.0),
    "b_tau1_s": (80.0, 120.0),
}

#: Table I midpoints, the nominal patient (rounded so that they are the decimal literals:
#: 0.0045, not 0.0045000000000000005).
TABLE_I_NOMINAL: dict[str, float] = {name: round(0.5 * (lo + hi), 12)
                                     for name, (lo, hi) in TABLE_I_RANGES.items()}

TABLE_II = {"lambda2": 10.45, "lambda3": -0.55, "phi": 0.5, "psi": 1.0, "Lambda": 50.0,
            "Omega": 50.0, "gamma": 33.08}
