"""The batched-law protocol: what a control law offers to be stepped over a patient axis.

A batched law steps ``n`` patients at once. Each period the batched loop
(:mod:`scenarios.engine.batch.loop`) fills one :class:`BatchLawInput` (one entry per patient:
the same values a per-patient law receives in its :class:`~lpv_controller_node.law.LawInput`)
and calls ``step(inp, active, out)``; the law writes its request into :class:`BatchLawOutput` for
the patients where ``active`` is true and leaves the state of the others alone (the safety
supervisor holds their rate this period, exactly as it would not call a per-patient law). The
loop then applies the pump limits, the supervisor's bookkeeping and the patient's step, as the
per-run engine does around :meth:`lpv_controller_node.law.LawRunner.step`.

Protocol (duck-typed; docs/controllers.md, "Batched laws", is the user's page):

- ``reset()``: every patient back to the law's initial state;
- ``step(inp, active, out)``: one period for the patients ``active`` (bool array ``(n,)``);
- optional ``resync(rate_ml_per_h, inp, mask)``: bumpless transfer of the patients ``mask`` to
  ``rate_ml_per_h`` (an ``(n,)`` array), as :meth:`~lpv_controller_node.law.LawRunner.resync`;
- optional ``x_e_mmhg_s``: an ``(n,)`` array of the law's integrators (recorded in rows where the
  supervisor holds the rate; 0 when absent).

A law class offers its batched form with a method ``batched(n_patients)`` on its instances
(built as ``Class(config, **params)``, so the batched form has the same settings). The built-in
laws' batched forms are compiled kernels (:mod:`scenarios.engine.batch.laws`), registered in
:data:`BUILTIN_BATCHED` by law name: a new built-in law adds one module there and one line here.
A law with no batched form runs per patient (:func:`batched_law` returns None).
"""

from __future__ import annotations

import importlib
import math
from typing import Any, Protocol

import numpy as np

from lpv_controller_node.law import ControllerConfig, PumpLimits
from scenarios.engine.batch.limits import limits_array

#: built-in law name -> ``module:Class`` of its batched form, ``Class(law, n_patients)`` with the
#: per-patient law instance (its settings have one source: the per-patient law's constructor)
BUILTIN_BATCHED = {
    "lpv": "scenarios.engine.batch.laws.lpv:LPVBatch",
    "pi": "scenarios.engine.batch.laws.pi:PIBatch",
    "manual": "scenarios.engine.batch.laws.manual:ManualBatch",
    "smith-pi": "scenarios.engine.batch.laws.smith_pi:SmithPIBatch",
    "pi-scheduled": "scenarios.engine.batch.laws.pi_scheduled:ScheduledPIBatch",
    "lpv-2dof": "scenarios.engine.batch.laws.lpv_2dof:LPV2DOFBatch",
    "lpv-imc": "scenarios.engine.batch.laws.lpv_imc:LPVIMCBatch",
}

# rows of the input array
(IN_T, IN_MAP, IN_REF, IN_K, IN_T_LAG, IN_TAU, IN_PREV, IN_K_SD, IN_T_SD, IN_TAU_SD) = range(10)
N_IN = 10
# rows of the output array
OUT_RATE, OUT_U_A, OUT_X_E, OUT_CLAMPED = range(4)
N_OUT = 4


class BatchLawInput:
    """One period's input of ``n`` patients: rows of one ``(10, n)`` array (``values``).

    Per patient (arrays ``(n,)``): ``t_s`` (the sample's stamp), ``map_mmhg`` (accepted by the
    supervisor), ``reference_mmhg``, ``K_mmhg_h_per_ml``, ``T_s``, ``tau_s`` (the scheduling
    values), ``previous_rate_ml_per_h`` (delivered over the last period), ``K_sd_mmhg_h_per_ml``,
    ``T_sd_s``, ``tau_sd_s`` (0 on the oracle). Shared: ``limits``, ``sample_period_s``,
    ``baseline_map_mmhg``. Entries of inactive patients are undefined.
    """

    def __init__(self, n: int, config: ControllerConfig) -> None:
        self.values = np.zeros((N_IN, n))
        v = self.values
        (self.t_s, self.map_mmhg, self.reference_mmhg, self.K_mmhg_h_per_ml, self.T_s,
         self.tau_s, self.previous_rate_ml_per_h, self.K_sd_mmhg_h_per_ml, self.T_sd_s,
         self.tau_sd_s) = (v[j] for j in range(N_IN))
        self.limits: PumpLimits = config.limits
        self.sample_period_s = config.sample_period_s
        self.baseline_map_mmhg = config.baseline_map_mmhg


class BatchLawOutput:
    """What a batched law writes for its active patients: rows of one ``(4, n)`` array.

    ``rate_ml_per_h`` (the request; the loop clips it to the pump limits, a non-finite request
    holds the previous rate), ``u_a_ml_per_h`` and ``x_e_mmhg_s`` (recorded; NaN when not
    given), ``scheduling_clamped`` (nonzero: the law moved the scheduling point into its box).
    Before each step the loop sets the active patients' entries to these defaults (NaN, NaN,
    NaN, 0), as :class:`~lpv_controller_node.law.LawOutput` has them.
    """

    def __init__(self, n: int) -> None:
        self.values = np.zeros((N_OUT, n))
        v = self.values
        self.rate_ml_per_h, self.u_a_ml_per_h, self.x_e_mmhg_s, self.scheduling_clamped = (
            v[j] for j in range(N_OUT))
        self.clear()

    def clear(self) -> None:
        self.values[:OUT_CLAMPED] = math.nan
        self.values[OUT_CLAMPED] = 0.0


class BatchedLaw(Protocol):
    """The protocol of a batched law (see the module docstring)."""

    def reset(self) -> None: ...

    def step(self, inp: BatchLawInput, active: np.ndarray, out: BatchLawOutput) -> None: ...


def batched_law(name: str, law: Any, n_patients: int) -> BatchedLaw | None:
    """The batched form of the per-patient ``law`` (built-in kernel, or its ``batched``), or None."""
    target = BUILTIN_BATCHED.get(name)
    if target is not None:
        module, _, attr = target.partition(":")
        factory = getattr(importlib.import_module(module), attr)
        batch: BatchedLaw = factory(law, n_patients)
        return batch
    make = getattr(law, "batched", None)
    if callable(make):
        user: BatchedLaw = make(n_patients)
        return user
    return None


class IntegratingBatch:
    """The per-patient state of the lpv and pi kernels (``_IntegratingLaw``): the integrator
    ``x_e_mmhg_s`` and the law's own last rate ``u_ml_per_h``, with the law's pump limits."""

    def __init__(self, config: ControllerConfig, n: int) -> None:
        self.lim = limits_array(config.limits, config.sample_period_s, config.anti_windup)
        self.x_e_mmhg_s, self.u_ml_per_h = np.zeros(n), np.zeros(n)

    def reset(self) -> None:
        self.x_e_mmhg_s[:] = 0.0
        self.u_ml_per_h[:] = 0.0
