"""The physical bounds and the pump limit: each written once, read by every package (pure).

What the virtual patient's laws (24a-c) and the pump allow, and the scheduling box that follows
(STYLE.md 18: a bound, a box or a limit is written once). Readers:

* the scenario format (:mod:`map_interfaces.scenario`: ``PatientSpec``, ``LimitsSpec``,
  ``PumpSpec`` defaults), hence the patient, the pump and the controllers' limits;
* the controller law's :class:`lpv_controller_node.law.PumpLimits` default;
* the scheduling estimator's box (:class:`map_interfaces.estimation.EstimatorConfig`);
* the ``lpv-2dof`` synthesis (:mod:`gain_synthesis.derived_bounds`), whose design file carries
  the box the law clamps its scheduling to.

Why a module of its own: the scenario format imports the estimator's settings, so neither can
hold what both read, and :mod:`map_interfaces.paper` holds the paper's numbers, while the pump
limit and the T law's offset are this project's defaults (DESIGN.md sections 3 and 5).

The scheduling box. Law (24b) is T = sat[T_min, T_max](T0 + b_T integral u dt) with b_T >= 0
and u >= 0, so T lies in [T_min, T_max] for every offset T0 (with T0 >= T_min it never goes below
T0, but the printed law has T0 = 0, and an estimator is not told T0): the box's T range is
[T_min, T_max]. Law (24a) keeps K in :func:`K_range_mmhg_h_per_ml`; the delay is saturated to
[0, tau_max].
"""

from __future__ import annotations

import math

from map_interfaces.paper import TABLE_I_RANGES

#: MAP_b: the hypotensive patient's baseline MAP [mmHg] (**default**, DESIGN.md section 2, model
#: (22)); the scenario's ``patient.baseline_map_mmhg`` overrides it.
BASELINE_MAP_MMHG = 70.0
#: u_max: the pump's upper rate limit [ml/h] (**default**, DESIGN.md section 5); the lower is 0.
MAX_RATE_ML_PER_H = 120.0
#: T0: offset of the T law (24b) [s] (**default**, DESIGN.md section 3; 0 is the printed law).
T0_S = 150.0
#: Saturation of the T law (24b) [s] (the paper's sat[100, 400]).
T_MIN_S = 100.0
T_MAX_S = 400.0
#: tau_max: saturation of the transport delay [s] (**default**; the paper's tau box [0, 70]).
TAU_MAX_S = 70.0

#: T range of the scheduling box [s]: every offset T0 keeps T in [T_min, T_max] (docstring).
T_RANGE_S = (T_MIN_S, T_MAX_S)
#: tau range of the scheduling box [s].
TAU_RANGE_S = (0.0, TAU_MAX_S)


def K_range_mmhg_h_per_ml(max_rate_ml_per_h: float = MAX_RATE_ML_PER_H) -> tuple[float, float]:
    """K range of every Table-I patient under any pump history 0 <= u <= u_max (law (24a)).

    a_k K' + K = k0 exp(-k1 u), K(0) = k0: the target lies in [k0 e^{-k1 u_max}, k0] and K starts
    at k0, so the first-order lag keeps K in [k0_min e^{-k1_max u_max}, k0_max] [mmHg h/ml].
    """
    k0_lo, k0_hi = TABLE_I_RANGES["k0_mmhg_h_per_ml"]
    return (k0_lo * math.exp(-TABLE_I_RANGES["k1_h_per_ml"][1] * max_rate_ml_per_h), k0_hi)
