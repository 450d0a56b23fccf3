"""A user law with a batched step: the trial steps all its patients at once (numpy, no numba).

``KScaledPI`` is a PI whose gain is divided by the scheduled sensitivity K (``kp = kn / K``). Its
``step`` is the per-patient law every path uses (the per-run engine, the ROS controller node);
``batched(n)`` returns the same law for ``n`` patients, stepped over a patient axis by the
batched engine (protocol: docs/controllers.md, "Batched laws"). Both do the same arithmetic in
the same order, so a trial gives the same rows either way (tests/scenarios/studies/test_trial.py).

    map-testbed trial --patients 1000 --controllers examples/batched_law.py:KScaledPI,pi \\
        --law-param kn=3.5 --out results/kscaled_trial
"""

from __future__ import annotations

import numpy as np

from lpv_controller_node.law import ControllerConfig, LawInput, LawOutput


class KScaledPI:
    """PI with gain kn / K_hat on the MAP error (kn [ml/h per mmHg * mmHg h/ml], ti [s])."""

    name = "k-scaled-pi"

    def __init__(self, config: ControllerConfig, kn: float = 3.5, ti_s: float = 250.0) -> None:
        if not (kn > 0 and ti_s > 0):
            raise ValueError(f"kn and ti_s must be positive, got kn={kn!r}, ti_s={ti_s!r}")
        self.kn, self.ti_s = float(kn), float(ti_s)
        self.reset()

    def reset(self) -> None:
        self.x_e_mmhg_s = 0.0

    def step(self, inp: LawInput) -> LawOutput:
        e = inp.reference_mmhg - inp.map_mmhg
        kp = self.kn / max(inp.K_mmhg_h_per_ml, 0.05)
        rate = kp * (e + self.x_e_mmhg_s / self.ti_s)
        held = min(max(rate, 0.0), inp.limits.max_rate_ml_per_h)
        x_e = self.x_e_mmhg_s
        if not ((rate > held and e > 0) or (rate < held and e < 0)):  # would not wind up
            self.x_e_mmhg_s = x_e + inp.sample_period_s * e
        return LawOutput(rate, u_a_ml_per_h=rate, x_e_mmhg_s=x_e)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        e = inp.reference_mmhg - inp.map_mmhg
        kp = self.kn / max(inp.K_mmhg_h_per_ml, 0.05)
        self.x_e_mmhg_s = self.ti_s * (rate_ml_per_h / kp - e)

    def batched(self, n_patients: int) -> KScaledPIBatch:
        """This law for ``n_patients`` patients at once (the batched-law protocol)."""
        return KScaledPIBatch(self.kn, self.ti_s, n_patients)


class KScaledPIBatch:
    """``KScaledPI`` over a patient axis: ``step`` touches only the ``active`` patients."""

    def __init__(self, kn: float, ti_s: float, n: int) -> None:
        self.kn, self.ti_s = kn, ti_s
        self.x_e_mmhg_s = np.zeros(n)  # read by the engine for rows where the supervisor holds

    def reset(self) -> None:
        self.x_e_mmhg_s[:] = 0.0

    def step(self, inp, active, out) -> None:  # type: ignore[no-untyped-def]
        a = active
        e = inp.reference_mmhg[a] - inp.map_mmhg[a]
        kp = self.kn / np.maximum(inp.K_mmhg_h_per_ml[a], 0.05)
        x_e = self.x_e_mmhg_s[a]
        rate = kp * (e + x_e / self.ti_s)
        held = np.minimum(np.maximum(rate, 0.0), inp.limits.max_rate_ml_per_h)
        winds_up = ((rate > held) & (e > 0)) | ((rate < held) & (e < 0))
        self.x_e_mmhg_s[a] = np.where(winds_up, x_e, x_e + inp.sample_period_s * e)
        out.rate_ml_per_h[a] = rate
        out.u_a_ml_per_h[a] = rate
        out.x_e_mmhg_s[a] = x_e

    def resync(self, rate_ml_per_h, inp, mask) -> None:  # type: ignore[no-untyped-def]
        e = inp.reference_mmhg[mask] - inp.map_mmhg[mask]
        kp = self.kn / np.maximum(inp.K_mmhg_h_per_ml[mask], 0.05)
        self.x_e_mmhg_s[mask] = self.ti_s * (rate_ml_per_h[mask] / kp - e)
