"""A complete control law in under 60 lines: a PI on the MAP error, with anti-windup.

The testbed calls ``MinimalPI(config, **params)`` once, then ``step`` every control period; it
clips the returned rate to the pump limits and reports what was delivered next period.

    map-testbed simulate paper_tracking --controller examples/minimal_law.py:MinimalPI \\
        --law-param kp=6.0 --out results/minimal_pi
"""

from __future__ import annotations

from lpv_controller_node.law import ControllerConfig, LawInput, LawOutput


class MinimalPI:
    """PI on the MAP error, conditional-integration anti-windup (kp [ml/h per mmHg], ti [s])."""

    name = "minimal-pi"

    def __init__(self, config: ControllerConfig, kp: float = 7.0, ti_s: float = 250.0) -> None:
        if not (kp > 0 and ti_s > 0):
            raise ValueError(f"kp and ti_s must be positive, got kp={kp!r}, ti_s={ti_s!r}")
        self.kp, self.ti_s = float(kp), float(ti_s)
        self.reset()

    def reset(self) -> None:
        self.x_e_mmhg_s = 0.0  # integral of the error [mmHg s]

    def step(self, inp: LawInput) -> LawOutput:
        e = inp.reference_mmhg - inp.map_mmhg
        rate = self.kp * (e + self.x_e_mmhg_s / self.ti_s)
        held = min(max(rate, 0.0), inp.limits.max_rate_ml_per_h)
        x_e = self.x_e_mmhg_s
        if not ((rate > held and e > 0) or (rate < held and e < 0)):  # would not wind up
            self.x_e_mmhg_s = x_e + inp.sample_period_s * e
        return LawOutput(rate, u_a_ml_per_h=rate, x_e_mmhg_s=x_e)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless return from a fallback: continue from the rate being delivered."""
        e = inp.reference_mmhg - inp.map_mmhg
        self.x_e_mmhg_s = self.ti_s * (rate_ml_per_h / self.kp - e)
