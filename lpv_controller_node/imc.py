"""``lpv-imc``: LPV internal-model control with a delay envelope, certified for a true delay of
up to c times the estimate (c = 2 by default: the paper's 50 % under-estimate).

A predictor (delay-compensating) structure scheduled on rho = (K, T, tau_hat). It keeps two
copies of plant (22) with the scheduled K and T, driven by the two parts of the rate it delivers:

- the **reference path** v_r: a first-order reference model m_r -> r (time constant T_r) and the
  exact ZOH plant inverse (:func:`lpv_controller_node.model_inverse.governed_inverse`), as in
  ``lpv-2dof``; it depends on r and the scheduling only;
- the **disturbance path** v_d = delivered - v_r: it cancels the output disturbance the
  measurement reveals.

With the admissible true delays D = [d_lo, d_hi] = [max(0, min(tau_hat, tau_hat - c_sd sd)),
min(max(c tau_hat, tau_hat + c_sd sd), tau_max)] (the certified ratio c and the estimator's sd:
the caution is where the uncertainty is), at t_k (period h, deviations from MAP_b in mmHg)::

    envelope   x_r,lo/hi <- a x_r,lo/hi + K (1 - a) min/max{v_r(s): s in [t_k-1 - d_hi, t_k - d_lo]}
               a = e^{-h/T}: for a monotone first-order lag, every delay path tau(t) in D keeps
               the reference path's response between the two (no rate assumption needed)
    model      x_d <- a x_d + K (ZOH weights of v_d delayed by tau_m),  tau_m = (d_lo + d_hi)/2
    estimate   z = y - x_d,   d_hat = z - clip(z, x_r,lo, x_r,hi)
               (the part of y that no admissible delay of the reference path explains)
    filter     q = -d_hat through F(s) = (beta s + 1) / (T_d s + 1)^2, beta = 2 T_d + tau_m
               (type 2: 1 - e^{-tau_m s} F(s) has a double zero at 0, so a ramp disturbance
               leaves no steady error)
    inverse    v_d = ZOH inverse of (22) moving the model state m_d to F q;
    pump       v = clip(v_r + v_d) to [0, u_max] and the law's slew limit S

**Certificate** (docs/synthesis.md, "lpv-imc"). With K and T as scheduled (the oracle), the
disturbance path sees the plant only through w = v_d(t - tau(t)) - v_d(t - tau_m): for every delay
path with |tau(t) - tau_m| <= mu and |tau'|, |tau_m'| <= nu < 1, ||w||_2 <= mu / sqrt(1 - nu)
||v_d'||_2 (the argument of the paper's Lemma 1 with a moving nominal delay; mu includes h/2 for
the zero-order hold), and v_d' = -s F(s) phi(w) with phi the dead zone (sector [0, 1]). The
small-gain theorem gives L2 stability if mu ||s F||_inf / sqrt(1 - nu) < 1, and for this F,
||s F||_inf = beta / T_d^2. The law picks the smallest T_d >= T_d,min with
kappa mu beta / (T_d^2 sqrt(1 - nu)) <= 1 (kappa >= 1 the margin), in closed form
T_d = g + sqrt(g^2 + g tau_m), g = kappa mu / sqrt(1 - nu). nu is the derived bound of |dtau/dt|
under the slew limit S (gain_synthesis.derived_bounds, recorded in the design file). The
reference path is outside the loop (it never sees y), and the dead zone keeps the disturbance
path from answering a mismatch that an admissible delay explains, so under a wrong delay inside
D the reference response is not corrected into an overshoot. Not covered: pump saturation (as
for ``lpv-2dof``, a small-signal certificate), K or T errors beyond the small-gain margin left by
kappa, and fast variation of the scheduling (the certificate is for frozen K, T, tau_hat).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

from lpv_controller_node.imc_design import load_imc_design
from lpv_controller_node.law import ControllerConfig, LawInput, LawOutput, PumpLimits
from lpv_controller_node.model_inverse import clamp_scheduling, governed_inverse
from map_interfaces.bounds import T_RANGE_S, TAU_RANGE_S, K_range_mmhg_h_per_ml
from map_interfaces.errors import ControllerConfigError


class LPVIMC:
    """LPV internal-model control with a delay envelope (see the module docstring).

    Parameters
    ----------
    config:
        The scenario's controller config (period, baseline, pump limits).
    design_path:
        An ``lpv-imc`` design file (default: the shipped
        ``lpv_controller_node/data/lpv_imc_design.json``).
    delay_ratio_max, small_gain_margin, reference_time_constant_s, disturbance_filter_min_s,
    delay_sd_factor:
        Override the design file's values (None: keep them). ``delay_ratio_max`` and
        ``small_gain_margin`` are the robustness knobs; the certificate holds for any values the
        file's checks accept.
    """

    name = "lpv-imc"

    def __init__(self, config: ControllerConfig, design_path: str | None = None,
                 delay_ratio_max: float | None = None, small_gain_margin: float | None = None,
                 reference_time_constant_s: float | None = None,
                 disturbance_filter_min_s: float | None = None,
                 delay_sd_factor: float | None = None) -> None:
        if design_path is not None and not Path(design_path).is_file():
            raise ControllerConfigError(f"lpv-imc.design_path: no such file {design_path!r}")
        design = load_imc_design(design_path)
        overrides: dict[str, Any] = {k: v for k, v in (
            ("delay_ratio_max", delay_ratio_max), ("small_gain_margin", small_gain_margin),
            ("reference_time_constant_s", reference_time_constant_s),
            ("disturbance_filter_min_s", disturbance_filter_min_s),
            ("delay_sd_factor", delay_sd_factor)) if v is not None}
        try:  # ImcDesign checks every field
            self.design = replace(design, **overrides)
        except ControllerConfigError as exc:
            raise ControllerConfigError(f"lpv-imc.{exc}") from None
        self.config = config
        slew = self.design.pump_slew_ml_per_h_per_s
        if config.limits.max_slew_ml_per_h_per_s is not None:
            slew = min(slew, config.limits.max_slew_ml_per_h_per_s)
        #: the limits the law applies itself: the scenario's, with the design's slew limit
        self.limits = PumpLimits(config.limits.max_rate_ml_per_h, slew)
        self.K_range_mmhg_h_per_ml = K_range_mmhg_h_per_ml(config.limits.max_rate_ml_per_h)
        n = int(math.ceil(TAU_RANGE_S[1] / config.sample_period_s)) + 3
        self._v_r: deque[float] = deque(maxlen=n)  # reference-path rates, newest last
        self._v_d: deque[float] = deque(maxlen=n)  # disturbance-path rates (delivered - v_r)
        self.reset()

    def reset(self) -> None:
        self._v_r.extend([0.0] * self._v_r.maxlen)  # type: ignore[operator]
        self._v_d.extend([0.0] * self._v_d.maxlen)  # type: ignore[operator]
        self.x_r_lo_mmhg = self.x_r_hi_mmhg = 0.0   # envelope of the reference path's response
        self.x_d_mmhg = 0.0      # the disturbance path's response with the model delay
        self.m_r_mmhg = 0.0      # delay-free model states of the two paths
        self.m_d_mmhg = 0.0
        self.f1_mmhg = self.f2_mmhg = 0.0   # the disturbance filter's two lags
        self.v_r_ml_per_h = 0.0  # the reference path's last rate
        self.d_hat_mmhg = 0.0
        self._started = False

    def _schedule(self, inp: LawInput) -> tuple[float, float, float, bool]:
        K, cK = clamp_scheduling(inp.K_mmhg_h_per_ml, self.K_range_mmhg_h_per_ml,
                                 self.K_range_mmhg_h_per_ml[0])
        T, cT = clamp_scheduling(inp.T_s, T_RANGE_S, T_RANGE_S[0])
        tau, ct = clamp_scheduling(inp.tau_s, TAU_RANGE_S, TAU_RANGE_S[1])
        return K, T, tau, cK or cT or ct

    def _advance(self, delivered: float, K: float, T: float, d_lo: float, d_hi: float,
                 tau_m: float, h: float) -> None:
        """Propagate the envelope, the model and the model states over [t_k-1, t_k)."""
        self._v_r.append(self.v_r_ml_per_h)
        self._v_d.append(delivered - self.v_r_ml_per_h)
        a = math.exp(-h / T)
        # rates whose hold interval meets [t_k-1 - d_hi, t_k - d_lo] (newest = 0 steps back),
        # widened by the delay's own change over the period (nu h)
        margin = self.design.delay_rate_bound * h
        j0 = int(math.floor(max(d_lo - margin, 0.0) / h))
        j1 = min(int(math.ceil((d_hi + margin) / h)), len(self._v_r) - 1)
        window = [self._v_r[-1 - j] for j in range(j0, j1 + 1)]
        self.x_r_lo_mmhg = a * self.x_r_lo_mmhg + K * (1.0 - a) * min(window)
        self.x_r_hi_mmhg = a * self.x_r_hi_mmhg + K * (1.0 - a) * max(window)
        # the disturbance path's response delayed by tau_m: exact ZOH weights of the two rates
        # that the delayed period straddles (as in lpv_controller_node.smith)
        d = int(math.floor(tau_m / h + 1e-12))
        f = tau_m - d * h
        u_new, u_old = self._v_d[-1 - d], self._v_d[-2 - d]
        w_new = 1.0 - math.exp(-(h - f) / T)
        self.x_d_mmhg = a * self.x_d_mmhg + K * (((1.0 - a) - w_new) * u_old + w_new * u_new)
        self.m_d_mmhg = a * self.m_d_mmhg + K * (1.0 - a) * self._v_d[-1]

    def step(self, inp: LawInput) -> LawOutput:
        h = inp.sample_period_s
        K, T, tau, clamped = self._schedule(inp)
        y = inp.map_mmhg - inp.baseline_map_mmhg
        r = inp.reference_mmhg - inp.baseline_map_mmhg
        d_lo, d_hi = self.design.delay_range_s(tau, inp.tau_sd_s)
        tau_m, mu = 0.5 * (d_lo + d_hi), 0.5 * (d_hi - d_lo) + 0.5 * h
        if self._started:
            self._advance(inp.previous_rate_ml_per_h, K, T, d_lo, d_hi, tau_m, h)
        self._started = True
        z = y - self.x_d_mmhg
        self.d_hat_mmhg = z - min(max(z, self.x_r_lo_mmhg), self.x_r_hi_mmhg)
        u_max, slew = self.limits.max_rate_ml_per_h, self.limits.max_slew_ml_per_h_per_s
        # reference path: the reference model toward r, deliverable on its own
        desired_r = self.m_r_mmhg + (1.0 - math.exp(-h / self.design.reference_time_constant_s)) \
            * (r - self.m_r_mmhg)
        v_r, self.m_r_mmhg = governed_inverse(desired_r, self.m_r_mmhg, r, K, T, h,
                                              self.v_r_ml_per_h, u_max, slew)
        self.v_r_ml_per_h = v_r
        # disturbance path: F(s) on q = -d_hat, one period ahead, then the plant inverse
        T_d = self.design.disturbance_filter_s(mu, tau_m)
        alpha = 1.0 - math.exp(-h / T_d)
        f1 = self.f1_mmhg + alpha * (-self.d_hat_mmhg - self.f1_mmhg)
        f2 = self.f2_mmhg + alpha * (self.f1_mmhg - self.f2_mmhg)
        self.f1_mmhg, self.f2_mmhg = f1, f2
        target_d = f2 + (2.0 * T_d + tau_m) * (f1 - f2) / T_d
        a = math.exp(-h / T)
        v_d = (target_d - a * self.m_d_mmhg) / (K * (1.0 - a))
        requested = v_r + v_d
        delivered = self.limits.apply(requested, inp.previous_rate_ml_per_h, h)
        return LawOutput(delivered, u_a_ml_per_h=requested, scheduling_clamped=clamped)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless transfer after the supervisor held ``rate_ml_per_h`` (the law did not see
        those periods): the reference path restarts at the measured MAP, as if the held rate had
        been in place (its history the held rate, its envelope and model state the measured
        deviation), the disturbance path empty, so the disturbance estimate starts at 0."""
        self.reset()
        y = inp.map_mmhg - inp.baseline_map_mmhg
        self._v_r.extend([rate_ml_per_h] * self._v_r.maxlen)  # type: ignore[operator]
        self.v_r_ml_per_h = rate_ml_per_h
        self.x_r_lo_mmhg = self.x_r_hi_mmhg = self.m_r_mmhg = y
        self._started = True
