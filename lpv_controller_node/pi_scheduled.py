"""``pi-scheduled``: a PI re-tuned every period by the SIMC rule on the scheduled K, T and tau.

The classical law given the same scheduling information as the LPV laws (STYLE.md 21). SIMC
(Skogestad, J. Process Control 13 (2003) 291-309) for K e^{-theta s} / (T s + 1)::

    theta = tau_hat + h/2                 effective delay: the estimate plus half the ZOH period
    tau_c = max(c theta, tau_c_min)       closed-loop time constant (c: the tuning knob)
    kp = T / (K (tau_c + theta)),  ti = min(T, 4 (tau_c + theta))

in velocity form, with setpoint weight b on the proportional part (Astrom and Hagglund, Advanced
PID Control, 2006, section 3.4)::

    u_k = u_{k-1} + kp_k [(b r_k - y_k) - (b r_{k-1} - y_{k-1})] + kp_k (h / ti_k) (r_k - y_k)

``u_{k-1}`` is the rate delivered over the last period (after the pump limits and the safety
supervisor), so a gain change moves the rate only through the increment (bumpless) and nothing
winds up at a limit. The knobs:

- ``tau_c_factor`` c (**default** 1.0, SIMC's "tight" tau_c = theta): larger is slower and more
  robust to a delay error;
- ``tau_c_min_s`` (**default** 10 s): the delay is near 0 before the infusion starts (law
  (24c)), so tau_c = c theta alone would fall to 0 and the gain would be huge at the first step;
- ``setpoint_weight`` b in [0, 1] (**default** 0.5): b = 1 is the error-driven PI, b = 0 the I-P
  form (no proportional kick at a reference step).

The defaults are the setting selected on the training cohort (seed 5000) as the best nominal
IAE under the equal-robustness requirement R of docs/comparison.md. A non-finite estimate falls
back to the nominal patient (K = 0.5 mmHg h/ml, T = 250 s, tau = 35 s).
"""

from __future__ import annotations

import math

from lpv_controller_node.law import ControllerConfig, LawInput, LawOutput
from map_interfaces.errors import ControllerConfigError, check_number

#: The nominal patient a non-finite estimate falls back to (K [mmHg h/ml], T [s], tau [s]).
NOMINAL = (0.5, 250.0, 35.0)


def simc_gains(K: float, T: float, theta: float, tau_c: float) -> tuple[float, float]:
    """(kp [ml/h per mmHg], ti [s]) of SIMC for K e^{-theta s} / (T s + 1) (module docstring)."""
    return T / (K * (tau_c + theta)), min(T, 4.0 * (tau_c + theta))


class ScheduledPI:
    """Gain-scheduled SIMC PI in velocity form (see the module docstring)."""

    name = "pi-scheduled"

    def __init__(self, config: ControllerConfig, tau_c_factor: float = 1.0,
                 tau_c_min_s: float = 10.0, setpoint_weight: float = 0.5) -> None:
        check_number("pi-scheduled.tau_c_factor", tau_c_factor, lo=0.0, lo_open=True,
                     error=ControllerConfigError)
        check_number("pi-scheduled.tau_c_min_s", tau_c_min_s, lo=0.0, lo_open=True,
                     error=ControllerConfigError)
        check_number("pi-scheduled.setpoint_weight", setpoint_weight, lo=0.0, hi=1.0,
                     error=ControllerConfigError)
        self.config = config
        self.tau_c_factor = float(tau_c_factor)
        self.tau_c_min_s = float(tau_c_min_s)
        self.setpoint_weight = float(setpoint_weight)
        self.reset()

    def reset(self) -> None:
        self._e_p_prev = math.nan   # b r - y at the last period [mmHg]

    def gains(self, inp: LawInput) -> tuple[float, float]:
        """(kp, ti) for the scheduling point of ``inp`` (non-finite values: the nominal one)."""
        est = (inp.K_mmhg_h_per_ml, inp.T_s, inp.tau_s)
        K, T, tau = (v if math.isfinite(v) else n for v, n in zip(est, NOMINAL, strict=True))
        theta = max(tau, 0.0) + 0.5 * inp.sample_period_s
        tau_c = max(self.tau_c_factor * theta, self.tau_c_min_s)
        return simc_gains(max(K, 1e-3), max(T, 1.0), theta, tau_c)

    def step(self, inp: LawInput) -> LawOutput:
        kp, ti = self.gains(inp)
        base = inp.baseline_map_mmhg
        y, r = inp.map_mmhg - base, inp.reference_mmhg - base
        e_p = self.setpoint_weight * r - y
        if not math.isfinite(self._e_p_prev):
            self._e_p_prev = e_p
        rate = (inp.previous_rate_ml_per_h + kp * (e_p - self._e_p_prev)
                + kp * inp.sample_period_s / ti * (r - y))
        self._e_p_prev = e_p
        return LawOutput(rate, u_a_ml_per_h=rate)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless: the velocity form continues from the delivered rate; forget the old error."""
        self._e_p_prev = math.nan
