"""``lpv-2dof``: band-scheduled certified LPV feedback plus a scheduled reference path.

Two degrees of freedom: the feedback is the Theorem 2 design of :mod:`gain_synthesis.band_design`
(one normalized gain per band of the delay estimate tau_hat); the reference path (reference
model, plant-inverse feedforward, delayed model output for the integrator) depends only on the
reference and the scheduling signals, never on the measurement, so the loop seen by the feedback
is the certified one with extra exogenous inputs (docs/synthesis.md, "lpv-2dof").

Sampled law at t_k (period h), deviations from MAP_b in mmHg, rates in ml/h::

    band      i_k = band of tau_hat_k (up at a_{i+1}, down only below a_i - H)
    model     r*  = r_m,k + (1 - e^{-h/T_m}) (r_k - r_m,k)       (order 2: two lags of T_m/2)
    ff        v_ff,k = clip((r* - a_k r_m,k) / (K_k (1 - a_k)), deliverable interval),
              a_k = e^{-h/T_k}: the exact ZOH inverse of (22) without delay; the interval is
              0 <= v_ff <= alpha u_max, the slew limit S, and a braking bound on |v_ff - r/K|
              (reference governor, so that r_m never passes r)
              r_m,k+1 = a_k r_m,k + K_k (1 - a_k) v_ff,k   (nominal response to v_ff)
    y_m,k   = r_m(t_k - c_ref tau_c,k)                           (linear interpolation)
              tau_c,k = min(tau_hat_k + c_sd sd(tau_hat_k), tau_max): a cautious delay
              (tau_c = tau_hat on the oracle, whose sd is 0)
    fb      v_fb,k = (T_k / K_k) [kn_x (y_k - y_m,k) + kn_e x_e,k]   (plant-inverse scaling)
    integr. x_e,k+1 = x_e,k + h (y_m,k - y_k), frozen while the pump is saturated in the
            direction the error pushes; rescaled by kn_e,old / kn_e,new on a band change
            (the integral action kn_e x_e is continuous: bumpless switch)
    pump    v_k = clip(v_ff,k + v_fb,k) to [0, u_max] and the law's slew limit S

The slew limit S (``pump_slew_ml_per_h_per_s`` of the design file, 2 ml/h per s) is part of the
certificate: it bounds |dtau/dt| below 1 (gain_synthesis.derived_bounds).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import replace
from pathlib import Path
from typing import Any

from lpv_controller_node.law import (
    ControllerConfig,
    LawInput,
    LawOutput,
    PumpLimits,
    conditional_integration,
    saturation,
)
from lpv_controller_node.model_inverse import clamp_scheduling, governed_inverse
from lpv_controller_node.two_dof_design import (
    ReferencePath,
    load_two_dof_design,
)
from map_interfaces.errors import ControllerConfigError


class LPV2DOF:
    """Two-degree-of-freedom LPV law (see the module docstring).

    Parameters
    ----------
    config:
        The scenario's controller config (period, baseline, pump limits, anti-windup).
    design_path:
        An ``lpv-2dof`` design file (default: the shipped one,
        ``lpv_controller_node/data/lpv_2dof_design.json``).
    model_time_constant_s, ref_delay_factor, ff_headroom, model_order, feedforward, delay_sd_factor:
        Override the design file's reference path (None: keep it). The feedback and its
        certificate do not depend on them.
    """

    name = "lpv-2dof"

    def __init__(self, config: ControllerConfig, design_path: str | None = None,
                 model_time_constant_s: float | None = None,
                 ref_delay_factor: float | None = None, ff_headroom: float | None = None,
                 model_order: int | None = None, feedforward: bool | None = None,
                 delay_sd_factor: float | None = None) -> None:
        if design_path is not None and not Path(design_path).is_file():
            raise ControllerConfigError(f"lpv-2dof.design_path: no such file {design_path!r}")
        design = load_two_dof_design(design_path)
        overrides: dict[str, Any] = {k: v for k, v in (("model_time_constant_s", model_time_constant_s),
                                       ("ref_delay_factor", ref_delay_factor),
                                       ("ff_headroom", ff_headroom),
                                       ("model_order", model_order),
                                       ("feedforward", feedforward),
                                       ("delay_sd_factor", delay_sd_factor)) if v is not None}
        try:  # ReferencePath checks every field
            reference = replace(design.reference, **overrides)
        except ControllerConfigError as exc:
            raise ControllerConfigError(f"lpv-2dof.{exc}") from None
        self.design = design
        self.reference: ReferencePath = reference
        self.config = config
        slew = design.pump_slew_ml_per_h_per_s
        if config.limits.max_slew_ml_per_h_per_s is not None:
            slew = (config.limits.max_slew_ml_per_h_per_s if slew is None
                    else min(slew, config.limits.max_slew_ml_per_h_per_s))
        #: the pump limits the law applies itself: the scenario's, with the design's slew limit
        self.limits = PumpLimits(config.limits.max_rate_ml_per_h, slew)
        self.reset()

    def reset(self) -> None:
        self.x_e_mmhg_s = 0.0
        self.band_index = 0
        self.r_m_mmhg = math.nan        # reference model state (deviation)
        self.r_f_mmhg = math.nan        # first lag of the order-2 model
        self.model_ff_ml_per_h = 0.0   # the reference model's input (its slew memory)
        self.last_y_m_mmhg = 0.0
        self._model_t_s: list[float] = []
        self._model_mmhg: list[float] = []

    # --- scheduling -------------------------------------------------------------------------
    def _schedule(self, inp: LawInput) -> tuple[float, float, float, bool]:
        s = self.design.scheduling
        K, cK = clamp_scheduling(inp.K_mmhg_h_per_ml, s.K_range_mmhg_h_per_ml, s.K_range_mmhg_h_per_ml[0])
        T, cT = clamp_scheduling(inp.T_s, s.T_range_s, s.T_range_s[0])
        tau, ct = clamp_scheduling(inp.tau_s, s.tau_range_s, s.tau_range_s[1])
        return K, T, tau, cK or cT or ct

    def band_of(self, tau_hat_s: float) -> int:
        """Band for ``tau_hat_s`` from the current one: up at the next lower edge, down only
        below the current lower edge minus the hysteresis."""
        i, b = self.band_index, self.design.bands
        while i + 1 < len(b) and tau_hat_s >= b[i + 1].tau_hat_lo_s:
            i += 1
        while i > 0 and tau_hat_s < b[i].tau_hat_lo_s - self.design.scheduling.hysteresis_s:
            i -= 1
        return i

    def _delayed_model(self, t_s: float, delay_s: float) -> float:
        """r_m at t - delay (linear interpolation of the stored samples, held at the ends)."""
        ts, vs = self._model_t_s, self._model_mmhg
        if len(ts) > 4096:  # keep the last 3 tau_max + 10 s
            keep = bisect_right(ts, t_s - self.design.scheduling.tau_range_s[1] * 3.0 - 10.0)
            del ts[:keep], vs[:keep]
        target = t_s - delay_s
        j = bisect_right(ts, target)
        if j == 0:
            return vs[0]
        if j >= len(ts):
            return vs[-1]
        t0, t1 = ts[j - 1], ts[j]
        return vs[j - 1] + (vs[j] - vs[j - 1]) * (target - t0) / (t1 - t0)

    # --- reference path ---------------------------------------------------------------------
    def _cautious_tau(self, tau: float, inp: LawInput) -> float:
        """tau_c = min(tau_hat + c_sd sd(tau_hat), tau_max); tau_hat itself when sd = 0."""
        c_sd, sd = self.reference.delay_sd_factor, inp.tau_sd_s
        if not (sd > 0.0 and c_sd > 0.0):
            return tau
        return min(tau + c_sd * sd, self.design.scheduling.tau_range_s[1])

    def _feedforward(self, r: float, K: float, T: float, h: float, previous_ff: float
                     ) -> tuple[float, float]:
        """(deliverable feedforward v_ff [ml/h], next reference-model state r_m [mmHg])."""
        ref = self.reference
        rm = self.r_m_mmhg
        if ref.model_order == 2:
            c2 = 1.0 - math.exp(-2.0 * h / ref.model_time_constant_s)
            self.r_f_mmhg += c2 * (r - self.r_f_mmhg)
            desired = rm + c2 * (self.r_f_mmhg - rm)
        else:
            desired = rm + (1.0 - math.exp(-h / ref.model_time_constant_s)) * (r - rm)
        return governed_inverse(desired, rm, r, K, T, h, previous_ff,
                                ref.ff_headroom * self.limits.max_rate_ml_per_h,
                                self.limits.max_slew_ml_per_h_per_s)

    # --- the law ----------------------------------------------------------------------------
    def step(self, inp: LawInput) -> LawOutput:
        h = inp.sample_period_s
        K, T, tau, clamped = self._schedule(inp)
        y = inp.map_mmhg - inp.baseline_map_mmhg
        r = inp.reference_mmhg - inp.baseline_map_mmhg
        if not math.isfinite(self.r_m_mmhg):
            self.r_m_mmhg = self.r_f_mmhg = r
        rm = self.r_m_mmhg
        v_model, rm_next = self._feedforward(r, K, T, h, self.model_ff_ml_per_h)
        v_ff = v_model if self.reference.feedforward else 0.0  # the model moves either way
        if self._model_t_s and inp.t_s <= self._model_t_s[-1]:
            self._model_t_s.pop(), self._model_mmhg.pop()
        self._model_t_s.append(inp.t_s)
        self._model_mmhg.append(rm)
        y_m = self._delayed_model(inp.t_s, self.reference.ref_delay_factor * self._cautious_tau(tau, inp))
        old, new = self.band_index, self.band_of(tau)
        bands = self.design.bands
        if new != old and bands[new].kn_e_per_s2 != 0.0:
            self.x_e_mmhg_s *= bands[old].kn_e_per_s2 / bands[new].kn_e_per_s2
        self.band_index = new
        g = bands[new]
        v_fb = (T / K) * (g.kn_x_per_s * (y - y_m) + g.kn_e_per_s2 * self.x_e_mmhg_s)
        requested = v_ff + v_fb
        delivered = self.limits.apply(requested, inp.previous_rate_ml_per_h, h)
        sat = saturation(requested, delivered)
        x_e_used = self.x_e_mmhg_s
        self.x_e_mmhg_s = conditional_integration(self.x_e_mmhg_s, y_m - y, h, sat, 1.0,
                                                  self.config.anti_windup)
        self.r_m_mmhg = rm_next
        self.model_ff_ml_per_h, self.last_y_m_mmhg = v_model, y_m
        return LawOutput(delivered, u_a_ml_per_h=requested, x_e_mmhg_s=x_e_used,
                         scheduling_clamped=clamped)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless transfer: the reference model restarts at the measurement and x_e is chosen
        so that the feedback alone continues ``rate``."""
        K, T, _, _ = self._schedule(inp)
        y = inp.map_mmhg - inp.baseline_map_mmhg
        self.r_m_mmhg = self.r_f_mmhg = y
        g = self.design.bands[self.band_index]
        if g.kn_e_per_s2 != 0.0:
            self.x_e_mmhg_s = (rate_ml_per_h * K / T) / g.kn_e_per_s2
