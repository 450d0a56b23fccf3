"""A user law with a batched step: the trial steps all its patients at once (numpy, no numba).

``BatchedMinimalPI`` is ``examples/minimal_law.py``'s PI with one more method, ``batched(n)``:
the same law for ``n`` patients, stepped over a patient axis by the batched engine (protocol:
docs/controllers.md, "Batched laws"). ``MinimalPIBatch.step`` does the same arithmetic as
``MinimalPI.step`` in the same order, so a trial gives the same rows on the batched and on the
per-run engine (tests/scenarios/studies/test_trial.py).

    map-testbed trial --patients 1000 --controllers examples/batched_law.py:BatchedMinimalPI,pi \\
        --law-param kp=6.0 --out results/minimal_pi_trial
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling example, as a file law
from minimal_law import MinimalPI  # noqa: E402


class BatchedMinimalPI(MinimalPI):
    """``MinimalPI`` that also offers its batched form."""

    def batched(self, n_patients: int) -> MinimalPIBatch:
        return MinimalPIBatch(self.kp, self.ti_s, n_patients)


class MinimalPIBatch:
    """``MinimalPI`` over a patient axis: ``step`` touches only the ``active`` patients."""

    def __init__(self, kp: float, ti_s: float, n: int) -> None:
        self.kp, self.ti_s = kp, ti_s
        self.x_e_mmhg_s = np.zeros(n)  # read by the engine for rows where the supervisor holds

    def reset(self) -> None:
        self.x_e_mmhg_s[:] = 0.0

    def step(self, inp, active, out) -> None:  # type: ignore[no-untyped-def]
        a = active
        e = inp.reference_mmhg[a] - inp.map_mmhg[a]
        x_e = self.x_e_mmhg_s[a]
        rate = self.kp * (e + x_e / self.ti_s)
        held = np.minimum(np.maximum(rate, 0.0), inp.limits.max_rate_ml_per_h)
        winds_up = ((rate > held) & (e > 0)) | ((rate < held) & (e < 0))
        self.x_e_mmhg_s[a] = np.where(winds_up, x_e, x_e + inp.sample_period_s * e)
        out.rate_ml_per_h[a] = rate
        out.u_a_ml_per_h[a] = rate
        out.x_e_mmhg_s[a] = x_e

    def resync(self, rate_ml_per_h, inp, mask) -> None:  # type: ignore[no-untyped-def]
        e = inp.reference_mmhg[mask] - inp.map_mmhg[mask]
        self.x_e_mmhg_s[mask] = self.ti_s * (rate_ml_per_h[mask] / self.kp - e)
