"""Smith-predictor PI: the classical controller for dead-time plants, as a law of the public API.

Plant model (22) with the scheduled estimates: ``x' = -x/T^ + (K^/T^) u(t - tau^)``. The
predictor runs two copies of it on the *delivered* rates (``previous_rate_ml_per_h``): ``x0``
without the delay and ``xd`` with it. The PI acts on the error of the predicted, delay-free
output (Smith, Chem. Eng. Prog. 53 (1957) 217; Astrom and Hagglund, Advanced PID Control, 2006,
section 7.8):

    e = r - (y + x0 - xd),    rate = kp (e + x_e / ti),    x_e' = e (conditional integration)

with ``y``, ``r`` deviations from the baseline MAP. With a perfect model ``y = xd`` and the loop
sees the plant without its delay, so the PI is tuned for the delay-free model (SIMC with
``tau = 0``, Skogestad 2003): ``kp = T^ / (K^ lambda)``, ``ti = min(T^, 4 lambda)``, scheduled on
the estimates; ``lambda`` is the desired closed-loop time constant (**default** 35 s, the SIMC
baseline's ``tau_c``).

Both model copies are propagated exactly over each period (zero-order hold); the delayed copy's
input over ``[t_{k-1}, t_k)`` is the delivered rate history shifted by ``tau^ = d h + f``: the
rate of step ``k-2-d`` for the first ``f`` seconds, then that of step ``k-1-d`` (the same two
weights as the exact sampled loop of :mod:`gain_synthesis.verify`). A non-finite estimate falls
back to the nominal patient (K = 0.5 mmHg h/ml, T = 250 s, tau = 35 s).
"""

from __future__ import annotations

import math
from collections import deque

from lpv_controller_node.law import ControllerConfig, LawInput, LawOutput, saturation
from map_interfaces.errors import ControllerConfigError, check_number


class SmithPredictorPI:
    """Smith-predictor PI scheduled on the estimated K, T and tau (see the module docstring)."""

    name = "smith-pi"

    def __init__(self, config: ControllerConfig, closed_loop_time_constant_s: float = 35.0,
                 nominal_K_mmhg_h_per_ml: float = 0.5, nominal_T_s: float = 250.0,
                 nominal_tau_s: float = 35.0, max_delay_s: float = 140.0) -> None:
        for field, value in (("closed_loop_time_constant_s", closed_loop_time_constant_s),
                             ("nominal_K_mmhg_h_per_ml", nominal_K_mmhg_h_per_ml),
                             ("nominal_T_s", nominal_T_s), ("max_delay_s", max_delay_s)):
            check_number(f"smith-pi.{field}", value, lo=0.0, lo_open=True,
                         error=ControllerConfigError)
        check_number("smith-pi.nominal_tau_s", nominal_tau_s, lo=0.0, error=ControllerConfigError)
        self.config = config
        self.lambda_s = float(closed_loop_time_constant_s)
        self.nominal = (float(nominal_K_mmhg_h_per_ml), float(nominal_T_s), float(nominal_tau_s))
        self.max_delay_s = float(max_delay_s)
        self._history: deque[float] = deque()
        self.reset()

    def reset(self) -> None:
        self.x_e_mmhg_s = 0.0
        self.x0_mmhg = 0.0  # delay-free model
        self.xd_mmhg = 0.0  # delayed model
        n = int(self.max_delay_s / self.config.sample_period_s) + 2
        self._history = deque([0.0] * n, maxlen=n)  # delivered rates, newest last
        self._started = False

    def _model(self, inp: LawInput) -> tuple[float, float, float]:
        est = (inp.K_mmhg_h_per_ml, inp.T_s, inp.tau_s)
        K, T, tau = (v if math.isfinite(v) else n for v, n in zip(est, self.nominal, strict=True))
        return max(K, 1e-3), max(T, 1.0), min(max(tau, 0.0), self.max_delay_s)

    def _gains(self, K: float, T: float) -> tuple[float, float]:
        return T / (K * self.lambda_s), min(T, 4.0 * self.lambda_s)

    def _predict(self, inp: LawInput) -> float:
        """Advance both model copies by the period just delivered; return the Smith correction."""
        K, T, tau = self._model(inp)
        h = inp.sample_period_s
        if self._started:
            self._history.append(inp.previous_rate_ml_per_h)  # u_{k-1}
            a = math.exp(-h / T)
            self.x0_mmhg = a * self.x0_mmhg + K * (1.0 - a) * inp.previous_rate_ml_per_h
            d = int(math.floor(tau / h + 1e-12))
            f = tau - d * h
            u_new = self._history[-1 - d]  # u_{k-1-d}
            u_old = self._history[-2 - d]  # u_{k-2-d}
            w_old = math.exp(-(h - f) / T) - a
            w_new = 1.0 - math.exp(-(h - f) / T)
            self.xd_mmhg = a * self.xd_mmhg + K * (w_old * u_old + w_new * u_new)
        self._started = True
        return self.x0_mmhg - self.xd_mmhg

    def step(self, inp: LawInput) -> LawOutput:
        correction = self._predict(inp)
        base = inp.baseline_map_mmhg
        e = (inp.reference_mmhg - base) - (inp.map_mmhg - base + correction)
        K, T, _ = self._model(inp)
        kp, ti = self._gains(K, T)
        requested = kp * (e + self.x_e_mmhg_s / ti)
        delivered = inp.limits.apply(requested, inp.previous_rate_ml_per_h, inp.sample_period_s)
        sat = saturation(requested, delivered)
        x_e_used = self.x_e_mmhg_s
        if not (self.config.anti_windup and sat * e > 0):
            self.x_e_mmhg_s += inp.sample_period_s * e
        return LawOutput(requested, u_a_ml_per_h=requested, x_e_mmhg_s=x_e_used)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless: ``x_e`` such that the next command is ``rate`` at the current error."""
        base = inp.baseline_map_mmhg
        e = (inp.reference_mmhg - base) - (inp.map_mmhg - base + self.x0_mmhg - self.xd_mmhg)
        kp, ti = self._gains(*self._model(inp)[:2])
        self.x_e_mmhg_s = ti * (rate_ml_per_h / kp - e)
