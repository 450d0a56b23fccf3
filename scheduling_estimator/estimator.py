"""Online estimation of the scheduling parameters rho = (K, T, tau) of plant (22) (pure core).

It sees what a bedside system sees: the measured MAP [mmHg] with its stamp, and the rate the pump
delivered [ml/h]. Per delay hypothesis an extended Kalman filter on (x, d, alpha, beta) of model
(E1) (:mod:`scheduling_estimator.kernel`), a bank of hypotheses on a delay grid whose
posterior follows a drug-driven Markov chain with IMM mixing, mean drifts from the parameter laws
(24a-c) at the Table I midpoints, a two-mode disturbance detector, a model-free noise estimate,
and sample checks (non-finite, implausible, stale, frozen, gated). docs/estimation.md explains
the design, the traps and the measured accuracy.

Deterministic (the same inputs give the same bits, after :meth:`SchedulingEstimator.reset` too),
constant memory: every array is allocated once.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from map_interfaces.estimation import EstimatorConfig
from map_interfaces.scenario import Scenario
from map_interfaces.values import ESTIMATE_REJECTIONS, SchedulingEstimate

__all__ = ["EstimatorConfig", "SchedulingEstimator", "build_estimator", "estimator_config",
           "source_fingerprint"]

SECONDS_PER_HOUR = 3600.0


def estimator_config(scenario: Scenario) -> EstimatorConfig:
    """The estimator configuration a scenario describes (period, baseline, overrides)."""
    return EstimatorConfig.from_overrides(scenario.control_period_s,
                                          scenario.patient.baseline_map_mmhg,
                                          scenario.scheduling.estimator)


def source_fingerprint() -> str:
    """SHA-256 of the estimator's source (settings, wrapper, kernel): a cached study result
    computed with other code is not reused (scenarios.studies.cohort.task_hash)."""
    import map_interfaces.estimation as settings

    h = hashlib.sha256()
    for path in (Path(settings.__file__), Path(__file__), Path(__file__).with_name("kernel.py")):
        h.update(path.read_bytes())
    return h.hexdigest()


def build_estimator(scenario: Scenario) -> SchedulingEstimator | None:
    """A fresh estimator when the scenario schedules on it (``scheduling.source``), else None."""
    if scenario.scheduling.source != "estimator":
        return None
    return SchedulingEstimator(estimator_config(scenario))


class SchedulingEstimator:
    """Delay bank of extended Kalman filters on (E1): K, T, tau with their uncertainty.

    Call :meth:`update` once per period, in time order, with the sample at ``t_s`` and the rate
    the pump delivered over the period that ended at ``t_s``. :meth:`reset` returns to the priors.
    Constructing the first estimator of a process imports numba and loads the compiled kernel
    (from its cache; compiled once per machine and source version).
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        from scheduling_estimator import kernel  # numba only where an estimator runs

        self._kernel = kernel
        self.config = c = config or EstimatorConfig()
        h = c.sample_period_s
        self._grid = np.asarray(c.delay_grid_s, dtype=float)
        m = self._grid.size
        steps = self._grid / h  # delays in periods: tau_j = (n_j + f_j) h
        n = np.floor(steps + 1e-9)
        self._f = steps - n
        n_int = n.astype(np.int64)
        L = int(n_int.max()) + 3
        self._idx = np.concatenate([L - n_int, L - n_int - 1])  # + head: r_{k-1-n}, r_{k-2-n}
        # prior state and covariance; (alpha, beta) from (K, T) through their Jacobian
        alpha0 = -math.expm1(-h / c.prior_T_s)
        dalpha_dT = -(h / c.prior_T_s ** 2) * math.exp(-h / c.prior_T_s)
        K0 = c.prior_K_mmhg_h_per_ml
        J = np.array([[0.0, dalpha_dT], [alpha0, K0 * dalpha_dT]])
        k = kernel
        self._z0 = np.array([0.0, 0.0, alpha0, K0 * alpha0])
        self._P0 = np.zeros((4, 4))
        self._P0[k.ID, k.ID] = c.prior_bias_sd_mmhg ** 2
        self._P0[k.IA:, k.IA:] = J @ np.diag([c.prior_K_sd_mmhg_h_per_ml ** 2,
                                              c.prior_T_sd_s ** 2]) @ J.T
        self._var_cap = np.diag(self._P0).copy()
        self._var_cap[k.IX] = math.inf
        self._cf = self._constants(c, L)
        self._ci = np.zeros(k.N_CI, dtype=np.int64)
        self._ci[[k.CI_MIX, k.CI_MAX_GATED, k.CI_FROZEN_SAMPLES, k.CI_FROZEN_AFTER, k.CI_HOLD_N,
                  k.CI_QUIET_N, k.CI_L]] = (
            c.mix_every_n, c.max_gated_samples, c.frozen_samples,
            int(math.ceil((c.delay_max_s + 10.0) / h)),
            max(1, int(round(c.disturbance_hold_s / h))),
            int(math.ceil(c.disturbance_quiet_window_s / h)), L)
        self._z = np.empty((4, m))
        self._P = np.empty((4, 4, m))
        self._w = np.empty(m)
        self._buf = np.empty(2 * L)
        self._sf = np.empty(k.N_SF)
        self._si = np.empty(k.N_SI, dtype=np.int64)
        self._ws = np.empty((k.N_WS, m))
        self._out = np.empty(k.N_OUT)
        self.reset()

    @staticmethod
    def _constants(c: EstimatorConfig, buf_len: int) -> np.ndarray:
        """The kernel's float constants (``kernel.C_*``) from the configuration."""
        from scheduling_estimator import kernel as k

        h = c.sample_period_s
        cf = np.zeros(k.N_CF)
        values = {
            k.C_H: h, k.C_EXC_A: math.exp(-h / c.excitation_memory_s),
            k.C_EXC_SCALE: 1.0 / c.excitation_rate_ml_per_h_per_s,
            k.C_NOISE_L: 1.0 - math.exp(-h / c.noise_memory_s),
            k.C_R_FLOOR: c.noise_sd_floor_mmhg ** 2, k.C_FLOOR: c.delay_floor_probability,
            k.C_QUANT2: (c.delay_step_s / math.sqrt(12.0) / h) ** 2,  # grid quantisation
            k.C_TAU_Q2: c.delay_step_s ** 2 / 12.0,
            k.C_QK: c.K_drift_per_sqrt_s ** 2 * h, k.C_QT: c.T_drift_per_sqrt_s ** 2 * h,
            k.C_QD: c.bias_drift_mmhg_per_sqrt_s ** 2 * h,
            k.C_QD_ON: c.bias_manoeuvre_mmhg_per_sqrt_s ** 2 * h,
            k.C_QX: c.effect_noise_mmhg_per_sqrt_s ** 2 * h,
            k.C_P_OFF: min(1.0, h / c.disturbance_hold_s),
            k.C_RBAR_L: 1.0 - math.exp(-h / c.rate_smoothing_s),
            k.C_QUIET_DR: c.disturbance_quiet_rate_change_ml_per_h,
            k.C_P_DIFF: min(0.2, 0.5 * c.delay_diffusion_s2_per_s * h / c.delay_step_s ** 2),
            k.C_RISE: c.delay_rise_s_per_ml / c.delay_step_s / SECONDS_PER_HOUR * h,  # per ml/h
            k.C_T_RISE: c.T_rise_s_per_ml * h / SECONDS_PER_HOUR,  # s of T per (ml/h) period
            k.C_K1: c.K_rate_sensitivity_h_per_ml,
            k.C_GK: -math.expm1(-h / c.K_lag_s),  # ZOH of the K-law lag over one period
            k.C_GATE2: c.innovation_gate_sigma ** 2,
            k.C_GATE_MIN2: c.innovation_gate_min_mmhg ** 2,
            k.C_ALPHA_LO: -math.expm1(-h / c.T_limits_s[1]),
            k.C_ALPHA_HI: -math.expm1(-h / c.T_limits_s[0]),
            k.C_KLO: c.K_limits_mmhg_h_per_ml[0], k.C_KHI: c.K_limits_mmhg_h_per_ml[1],
            k.C_TLO: c.T_limits_s[0], k.C_THI: c.T_limits_s[1],
            k.C_PLAUS_LO: c.plausible_map_mmhg[0], k.C_PLAUS_HI: c.plausible_map_mmhg[1],
            k.C_BASELINE: c.baseline_map_mmhg, k.C_INF_THR: c.infusion_threshold_ml_per_h,
            k.C_ONSET: c.disturbance_onset_probability,
            k.C_KDV: c.K_drift_variance_per_drift, k.C_TDV: c.T_drift_variance_per_drift,
            k.C_KBOX_LO: c.K_box_mmhg_h_per_ml[0], k.C_KBOX_HI: c.K_box_mmhg_h_per_ml[1],
            k.C_TBOX_LO: c.T_box_s[0], k.C_TBOX_HI: c.T_box_s[1],
            k.C_TAUBOX_LO: c.tau_box_s[0], k.C_TAUBOX_HI: c.tau_box_s[1],
        }
        for index, value in values.items():
            cf[index] = value
        return cf

    # --- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the priors: no samples, no rates, all delay mass on 0 s."""
        k, c, m = self._kernel, self.config, self._grid.size
        self._z[:] = self._z0[:, None]
        self._P[:] = self._P0[:, :, None]
        self._w[:] = c.delay_floor_probability
        self._w[0] = 1.0 - c.delay_floor_probability * (m - 1)
        self._buf[:] = 0.0
        sf = self._sf
        sf[:] = 0.0
        sf[k.S_G] = 1.0  # K / k0 under the nominal K law (24a)
        sf[k.S_R] = c.noise_sd_initial_mmhg ** 2
        sf[k.S_Y1] = sf[k.S_Y2] = sf[k.S_Y_LAST] = math.nan
        sf[k.S_QD_USED] = self._cf[k.C_QD]
        sf[k.S_K_MEAN] = c.prior_K_mmhg_h_per_ml  # bank means, for the process-noise Jacobians
        sf[k.S_T_MEAN] = c.prior_T_s
        sf[k.S_LAST_STAMP] = -math.inf
        self._si[:] = 0
        self._si[k.I_K_STARTED] = 1 << 60  # the period the infusion started (never, yet)

    @property
    def delay_grid_s(self) -> np.ndarray:
        """The delay hypotheses [s] (a copy)."""
        return self._grid.copy()

    @property
    def delay_probabilities(self) -> np.ndarray:
        """Posterior probability of each delay hypothesis (a copy)."""
        return self._w.copy()

    @property
    def noise_sd_mmhg(self) -> float:
        """Current estimate of the measurement-noise sd [mmHg]."""
        return math.sqrt(float(self._sf[self._kernel.S_R]))

    def hypothesis_parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-hypothesis (K [mmHg h/ml], T [s], d [mmHg]) point estimates (copies)."""
        k = self._kernel
        a, b = self._z[k.IA], self._z[k.IB]
        return b / a, -self.config.sample_period_s / np.log1p(-a), self._z[k.ID].copy()

    def filter_state(self) -> dict[str, Any]:
        """Copies of the whole state (filters, posterior, rates, scalars), for tests."""
        return {"z": self._z.copy(), "P": self._P.copy(), "w": self._w.copy(),
                "rates": self._buf.copy(), "scalars": self._sf.copy(), "counts": self._si.copy()}

    # --- one period -------------------------------------------------------------------------
    def update(self, t_s: float, map_mmhg: float, rate_ml_per_h: float | None,
               stamp_s: float | None = None) -> SchedulingEstimate:
        """Take the sample at ``t_s`` and the rate delivered over ``[t_s - h, t_s)``.

        Parameters
        ----------
        t_s : time of this period [s] (the caller's clock).
        map_mmhg : measured MAP [mmHg]; NaN, infinite or implausible values get no update.
        rate_ml_per_h : pump rate delivered over the period that ends at ``t_s`` [ml/h]; ignored
            on the first call; None or non-finite (pump status missing): the last known rate.
        stamp_s : the sample's stamp [s] (default ``t_s``); a stamp not newer than the last one
            seen (a re-sent sample) gets no update.
        """
        t = float(t_s)
        code = self._kernel.update(
            self._z, self._P, self._w, self._buf, self._sf, self._si, self._cf, self._ci,
            self._f, self._idx, self._var_cap, self._grid, self._ws, self._out, float(map_mmhg),
            math.nan if rate_ml_per_h is None else float(rate_ml_per_h),
            t if stamp_s is None else float(stamp_s))
        (K, T, tau, K_sd, T_sd, tau_sd, KT, bias, bias_sd, K_cl, T_cl, tau_cl, exc, pi,
         started) = self._out.tolist()
        return SchedulingEstimate(t, K, T, tau, K_sd, T_sd, tau_sd, KT, bias, bias_sd,
                                  K_cl != 0.0, T_cl != 0.0, tau_cl != 0.0, code == 0,
                                  ESTIMATE_REJECTIONS[code], exc, pi, started != 0.0)
