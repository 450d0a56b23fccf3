"""Independent numpy transcription of the scheduling estimator (test reference only).

The product runs one implementation, the numba kernel of ``scheduling_estimator``.
This file is the vectorised numpy form of the same equations, written first (research branch
``estimator``, commit 3b5f569), against which the estimator was designed and tuned; the tests
check that the compiled kernel reproduces it to ~1e-12 on recorded runs. Equations and their
reasons: docs/estimation.md and the kernel's docstrings.
"""

from __future__ import annotations

import math

import numpy as np

from map_interfaces.estimation import EstimatorConfig
from map_interfaces.values import SchedulingEstimate
from scheduling_estimator.estimator import SchedulingEstimator

SECONDS_PER_HOUR = 3600.0
IX, ID, IA, IB = 0, 1, 2, 3


class ReferenceEstimator:

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config or EstimatorConfig()
        c = self.config
        h = c.sample_period_s
        self._h = h
        self._grid = np.asarray(c.delay_grid_s, dtype=float)
        m = self._grid.size
        self._m = m
        steps = self._grid / h  # delays in periods: tau_j = (n_j + f_j) h
        n = np.floor(steps + 1e-9)
        self._f = steps - n
        self._n = n.astype(np.int64)
        L = int(self._n.max()) + 3
        self._buf_len = L
        self._idx01 = np.concatenate([L - self._n, L - self._n - 1])  # + head: r_{k-1-n}, r_{k-2-n}
        # prior state and covariance; (alpha, beta) from (K, T) through their Jacobian
        alpha0 = -math.expm1(-h / c.prior_T_s)
        dalpha_dT = -(h / c.prior_T_s ** 2) * math.exp(-h / c.prior_T_s)
        K0 = c.prior_K_mmhg_h_per_ml
        J = np.array([[0.0, dalpha_dT], [alpha0, K0 * dalpha_dT]])
        Pab = J @ np.diag([c.prior_K_sd_mmhg_h_per_ml ** 2, c.prior_T_sd_s ** 2]) @ J.T
        self._z0 = np.array([0.0, 0.0, alpha0, K0 * alpha0])
        self._P0 = np.zeros((4, 4))
        self._P0[ID, ID] = c.prior_bias_sd_mmhg ** 2
        self._P0[IA:, IA:] = Pab
        self._var_cap = np.diag(self._P0).copy()[:, None]
        self._var_cap[IX] = np.inf
        self._gate2 = c.innovation_gate_sigma ** 2
        self._gate_min2 = c.innovation_gate_min_mmhg ** 2
        self._alpha_lo = -math.expm1(-h / c.T_limits_s[1])
        self._alpha_hi = -math.expm1(-h / c.T_limits_s[0])
        self._Klo, self._Khi = c.K_limits_mmhg_h_per_ml
        self._plaus_lo, self._plaus_hi = c.plausible_map_mmhg
        self._exc_a = math.exp(-h / c.excitation_memory_s)
        self._exc_scale = 1.0 / c.excitation_rate_ml_per_h_per_s
        self._noise_l = 1.0 - math.exp(-h / c.noise_memory_s)
        self._R_floor = c.noise_sd_floor_mmhg ** 2
        self._floor = c.delay_floor_probability
        self._quant2 = (c.delay_step_s / math.sqrt(12.0) / h) ** 2  # grid quantisation
        self._tau_q2 = c.delay_step_s ** 2 / 12.0
        self._qK = c.K_drift_per_sqrt_s ** 2 * h
        self._qT = c.T_drift_per_sqrt_s ** 2 * h
        self._qd = c.bias_drift_mmhg_per_sqrt_s ** 2 * h
        self._qd_on = c.bias_manoeuvre_mmhg_per_sqrt_s ** 2 * h
        self._qx = c.effect_noise_mmhg_per_sqrt_s ** 2 * h
        self._p_off = min(1.0, h / c.disturbance_hold_s)
        self._hold_n = max(1, int(round(c.disturbance_hold_s / h)))
        self._frozen_after = int(math.ceil((c.delay_max_s + 10.0) / h))
        self._rbar_l = 1.0 - math.exp(-h / c.rate_smoothing_s)
        self._quiet_n = int(math.ceil(c.disturbance_quiet_window_s / h))
        self._quiet_dr = c.disturbance_quiet_rate_change_ml_per_h
        self._p_diff = min(0.2, 0.5 * c.delay_diffusion_s2_per_s * h / c.delay_step_s ** 2)
        self._rise = c.delay_rise_s_per_ml / c.delay_step_s / SECONDS_PER_HOUR * h  # per ml/h
        self._T_rise = c.T_rise_s_per_ml * h / SECONDS_PER_HOUR  # s of T per (ml/h) period
        self._k1 = c.K_rate_sensitivity_h_per_ml
        self._gK = -math.expm1(-h / c.K_lag_s)  # ZOH of the K-law lag over one period
        self.reset()

    # --- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        c = self.config
        m = self._m
        self._z = np.repeat(self._z0[:, None], m, axis=1)  # (4, M): x, d, alpha, beta
        self._P = np.repeat(self._P0[:, :, None], m, axis=2)  # (4, 4, M)
        self._w = np.full(m, self._floor)
        self._w[0] = 1.0 - self._floor * (m - 1)
        self._rates = np.zeros(2 * self._buf_len)  # ring of delivered rates, stored twice
        self._head = 0
        self._g = np.zeros((4, m))  # F = I + e_x g^T
        self._Zp = np.empty((4, m))  # per hypothesis (K, T, d, tau)
        self._Zp[3] = self._grid
        self._Qp = np.zeros((2, 2, 1))
        self._last_stamp = -math.inf
        self._last_rate = 0.0
        self._started = False
        self._k = 0
        self._k_started = 1 << 60  # period the infusion started (never, yet)
        self._exc = 0.0  # EWMA of |dr/dt| [ml/h per s]
        self._exc_acc = 0.0
        self._rate_acc = 0.0
        self._rbar = 0.0  # EWMA of the rate (disturbance-onset gate)
        self._since_move = 0  # periods since the rate last deviated from it
        self._R = c.noise_sd_initial_mmhg ** 2
        self._y1 = self._y2 = math.nan  # the last two valid samples (noise estimate)
        self._n_noise = 0
        self._y_last = math.nan  # last finite sample and how often it repeated (frozen monitor)
        self._repeats = 0
        self._gated = 0
        self._pi = 0.0  # probability of the disturbance mode
        self._hold = 0  # periods left in the disturbance mode
        self._active = False
        self._qd_used = self._qd
        self._G = 1.0  # K / k0 under the nominal K law (24a)
        self._dlnK_acc = 0.0
        self._absdlnK_acc = 0.0
        self._K_mean = c.prior_K_mmhg_h_per_ml  # bank means, for the process-noise Jacobians
        self._T_mean = c.prior_T_s

    @property
    def delay_grid_s(self) -> np.ndarray:
        return self._grid.copy()

    @property
    def delay_probabilities(self) -> np.ndarray:
        return self._w.copy()

    @property
    def noise_sd_mmhg(self) -> float:
        return math.sqrt(self._R)

    def hypothesis_parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b = self._z[IA], self._z[IB]
        return b / a, -self._h / np.log1p(-a), self._z[ID].copy()

    # --- one period ---------------------------------------------------------------------------
    def update(self, t_s: float, map_mmhg: float, rate_ml_per_h: float | None,
               stamp_s: float | None = None) -> SchedulingEstimate:
        if self._k > 0:
            r = self._last_rate if rate_ml_per_h is None or not math.isfinite(rate_ml_per_h) \
                else max(float(rate_ml_per_h), 0.0)
            self._predict(r)
        self._k += 1
        stamp = float(t_s if stamp_s is None else stamp_s)
        y = float(map_mmhg)  # a numpy scalar would make every scalar operation below 5x slower
        rejection = ""
        if not math.isfinite(y):
            rejection = "non_finite"
        elif not self._plaus_lo <= y <= self._plaus_hi:
            rejection = "implausible"
        elif not stamp > self._last_stamp:
            rejection = "stale"
        elif y == self._y_last and self._k - self._k_started > self._frozen_after:
            self._repeats += 1
            if self._repeats >= self.config.frozen_samples:
                rejection = "frozen"
        if not rejection:
            if y != self._y_last:
                self._repeats = 0
            self._last_stamp = stamp
            self._noise_update(y)
            if not self._correct(y - self.config.baseline_map_mmhg):
                rejection = "gated"
        if math.isfinite(y):
            self._y_last = y
        if rejection:
            self._y1 = self._y2 = math.nan
        return self._estimate(t_s, not rejection, rejection)

    def _noise_update(self, y: float) -> None:
        y1 = self._y1
        if not (math.isnan(y1) or math.isnan(self._y2)):
            d2 = y - 2.0 * y1 + self._y2
            R = self._R
            n = self._n_noise + 1  # running mean until the EWMA memory is reached
            self._n_noise = n
            q = min(d2 * d2 / 6.0, 25.0 * R) if n > 10 else d2 * d2 / 6.0
            lam = self._noise_l if n * self._noise_l > 1.0 else 1.0 / n
            self._R = max(self._R_floor, R + lam * (q - R))
        self._y2 = y1
        self._y1 = y

    def _predict(self, r: float) -> None:
        h = self._h
        self._exc += (1.0 - self._exc_a) * (abs(r - self._last_rate) / h - self._exc)
        self._exc_acc += self._exc
        self._last_rate = r
        head = self._head + 1
        L = self._buf_len
        if head == L:
            head = 0
        self._head = head
        buf = self._rates
        buf[head] = r  # the ring is stored twice, so that a window never wraps
        buf[head + L] = r
        if not self._started and r >= self.config.infusion_threshold_ml_per_h:
            self._started = True
            self._k_started = self._k
        self._rate_acc += r
        dev = r - self._rbar
        self._since_move = 0 if abs(dev) > self._quiet_dr else self._since_move + 1
        self._rbar += self._rbar_l * dev
        if self._k1 > 0.0:  # nominal K law (24a): G' = (exp(-k1 u) - G) / a_k, K = k0 G
            G = self._G
            G1 = G + (math.exp(-self._k1 * r) - G) * self._gK
            dl = math.log(G1 / G)
            self._G = G1
            self._dlnK_acc += dl
            self._absdlnK_acc += abs(dl)
        if self._k % self.config.mix_every_n == 0:
            self._interact()
        z = self._z
        P = self._P
        m = self._m
        r01 = buf.take(self._idx01 + head)  # (r_{k-1-n_j}, r_{k-2-n_j}) for all j
        r0 = r01[:m]
        dr = r0 - r01[m:]
        g = self._g  # F = I + e_x g^T, g = (-alpha, 0, -x, ubar)
        ubar = g[IB]
        np.multiply(self._f, dr, out=ubar)
        np.subtract(r0, ubar, out=ubar)  # ubar = (1 - f) r0 + f r1
        np.negative(z[IA], out=g[IX])
        np.negative(z[IX], out=g[IA])
        # P <- F P F^T = P + e_x v^T + v e_x^T + (g.v) e_x e_x^T, v = P g
        v = np.einsum("ijm,jm->im", P, g)
        sv = np.einsum("im,im->m", g, v)
        P[IX] += v
        P[:, IX] += v
        # process noise of x: delay-grid quantisation of the delayed rate change (the true delay
        # lies between grid points: ~step/sqrt(12) error in the switching time) and model error
        dr *= z[IB]
        dr *= dr
        dr *= self._quant2
        dr += sv
        if self._qx > 0.0:
            dr += self._qx
        P[IX, IX] += dr
        # x <- (1 - alpha) x + beta ubar
        dx = z[IB] * ubar
        x = z[IX]
        dx += g[IX] * x
        x += dx
        self._qd_used = self._qd_on if self._active else self._qd
        P[ID, ID] += self._qd_used

    def _interact(self) -> None:
        c = self.config
        h = self._h
        n_mix = c.mix_every_n
        z = self._z
        P = self._P
        rate_sum = self._rate_acc
        self._rate_acc = 0.0
        am = -math.expm1(-h / self._T_mean)
        da = math.log1p(-am) * (1.0 - am)  # T dalpha/dT at the bank mean
        kda = self._K_mean * da
        # random walk of (ln K, ln T) over the last periods, scaled by the mean excitation
        exc = min(1.0, self._exc_acc / n_mix * self._exc_scale)
        self._exc_acc = 0.0
        if exc > 0.0:
            bm = self._K_mean * am
            qK = self._qK * exc * n_mix
            qT = self._qT * exc * n_mix
            Qp = self._Qp
            Qp[0, 0, 0] = qT * da * da
            Qp[0, 1, 0] = Qp[1, 0, 0] = qT * da * kda
            Qp[1, 1, 0] = qK * bm * bm + qT * kda * kda
            P[IA:, IA:] += Qp
        # K drift of law (24a) with the nominal k1, a_k: beta scaled, its variance grown
        if self._dlnK_acc != 0.0:
            z[IB] *= math.exp(self._dlnK_acc)
            bb = z[IB] * z[IB]
            bb *= c.K_drift_variance_per_drift * self._absdlnK_acc
            P[IB, IB] += bb
            self._dlnK_acc = 0.0
            self._absdlnK_acc = 0.0
        if rate_sum > 0.0:
            # T drift of law (24b): T += c_T dV, i.e. alpha -> alpha (1 - alpha dT / h), K kept
            if self._T_rise > 0.0:
                dT = self._T_rise * rate_sum
                f = 1.0 - z[IA] * (dT / h)
                z[IA] *= f
                z[IB] *= f
                qT = c.T_drift_variance_per_drift * dT / self._T_mean
                if qT > 0.0:
                    Qp = self._Qp
                    Qp[0, 0, 0] = qT * da * da
                    Qp[0, 1, 0] = Qp[1, 0, 0] = qT * da * kda
                    Qp[1, 1, 0] = qT * kda * kda
                    P[IA:, IA:] += Qp
            # delay bank: flows into each hypothesis: stay, from below (up), from above (down),
            # and a jump from anywhere (the probability floor), then IMM mixing of the filters in
            # second moments (A = P + z z^T mixes linearly)
            up = min(0.45, self._rise * rate_sum + self._p_diff * n_mix)
            dn = min(0.45, self._p_diff * n_mix)
            eps = self._floor * n_mix
            w = self._w
            A = z[:, None, :] * z[None, :, :]
            A += P
            zbar = z @ w
            Abar = A @ w
            fs = w * (1.0 - up - dn)
            fs[0] += dn * w[0]
            fs[-1] += up * w[-1]
            zn = z * fs
            An = A * fs
            fb = up * w[:-1]
            zn[:, 1:] += z[:, :-1] * fb
            An[:, :, 1:] += A[:, :, :-1] * fb
            fs[1:] += fb
            if dn > 0.0:
                fa = dn * w[1:]
                zn[:, :-1] += z[:, 1:] * fa
                An[:, :, :-1] += A[:, :, 1:] * fa
                fs[:-1] += fa
            zn += eps * zbar[:, None]
            An += eps * Abar[:, :, None]
            fs += eps
            inv = 1.0 / fs
            np.multiply(zn, inv, out=z)
            An *= inv
            np.multiply(z[:, None, :], z[None, :, :], out=P)
            np.subtract(An, P, out=P)
            np.divide(fs, fs.sum(), out=w)
        # estimate projection onto the physical limits of K (alpha is kept in range each period)
        a = z[IA]
        np.clip(z[IB], self._Klo * a, self._Khi * a, out=z[IB])
        # cap each variance at its prior (rows and columns scaled: P stays >= 0)
        dg = np.diagonal(P, axis1=0, axis2=1).T  # (4, M)
        sc = np.sqrt(np.minimum(1.0, self._var_cap / np.maximum(dg, 1e-300)))
        P *= sc[:, None, :]
        P *= sc[None, :, :]

    def _correct(self, y_dev: float) -> bool:
        z = self._z
        P = self._P
        e = z[IX] + z[ID]
        np.subtract(y_dev, e, out=e)  # innovation
        PH = P[IX] + P[ID]  # P H^T, H = (1, 1, 0, 0): (4, M)
        S = PH[IX] + PH[ID]
        S += self._R
        g = e / S
        nis = e * g
        jb = int(nis.argmin())
        best = float(nis[jb])
        step = False
        if best > self._gate2:
            eb = float(e[jb])
            if eb * eb > self._gate_min2:
                if self._gated < self.config.max_gated_samples:
                    self._gated += 1
                    return False
                # a level that persists is no artefact but a step of the output (a transducer
                # offset, a sudden disturbance): re-open the variance of d by the step, and take
                # it as a disturbance (d absorbs it, the parameters do not)
                P[ID, ID] += eb * eb
                PH = P[IX] + P[ID]
                S = PH[IX] + PH[ID]
                S += self._R
                g = e / S
                nis = e * g
                step = True
        self._gated = 0
        w = self._w
        # disturbance mode: two-mode posterior on the most probable hypothesis' innovation
        jw = int(w.argmax())
        ew = float(e[jw])
        base = float(S[jw]) - self._qd_used
        Sq = base + self._qd
        Sa = base + self._qd_on
        lq = -0.5 * (ew * ew / Sq + math.log(Sq))
        la = -0.5 * (ew * ew / Sa + math.log(Sa))
        c = self.config
        gate_open = self._started and self._since_move >= self._quiet_n
        p_on = c.disturbance_onset_probability if gate_open else 0.0
        pi = self._pi * (1.0 - self._p_off) + (1.0 - self._pi) * p_on
        if pi > 0.0:
            if la > lq:
                pa = pi
                pq = (1.0 - pi) * math.exp(lq - la)
            else:
                pa = pi * math.exp(la - lq)
                pq = 1.0 - pi
            post = pa / (pa + pq)
            # while the pump is moving a surprise is a model error, not a disturbance onset: the
            # mode cannot switch on then (once on, the evidence keeps it on)
            self._pi = post if gate_open or self._active or post < pi else pi
        else:
            self._pi = 0.0
        if step:
            self._pi = 1.0
        if self._pi > 0.5:
            self._hold = self._hold_n  # hysteresis: stay in the mode hold_s after the evidence
        elif self._hold > 0:
            self._hold -= 1
        self._active = self._hold > 0
        if self._active:
            # disturbance: update d only (Schmidt update: x, alpha, beta are considered, not
            # estimated: the residual goes to the disturbance, the drug effect follows its
            # model), and no delay evidence: the data are dominated by the disturbance
            Gd = PH[ID] / S
            z[ID] += Gd * e
            P[ID] -= Gd * PH
            P[:, ID] -= PH * Gd
            P[ID, ID] += S * Gd * Gd
            return True
        z += PH * g
        rs = 1.0 / np.sqrt(S)
        PH *= rs
        P -= PH[:, None, :] * PH[None, :, :]
        # bank likelihood: w_j *= N(e_j; 0, S_j), scaled by the best hypothesis' exp term
        nis -= best
        nis *= -0.5
        lik = np.exp(nis, out=nis)
        lik *= rs
        w *= lik
        total = float(np.add.reduce(w))
        if total > 1e-250:  # the usual case
            w /= total
        else:  # every probable hypothesis failed: restart from the likelihood alone
            np.divide(lik, float(np.add.reduce(lik)), out=w)
        np.maximum(w, 1e-300, out=w)  # no exact zeros: a ratio stays defined
        a = z[IA]  # keep T finite and > 0 (the full projection runs in _interact)
        np.maximum(a, self._alpha_lo, out=a)
        np.minimum(a, self._alpha_hi, out=a)
        return True

    def _estimate(self, t_s: float, accepted: bool, rejection: str) -> SchedulingEstimate:
        c = self.config
        h = self._h
        z = self._z
        w = self._w
        Zp = self._Zp  # per hypothesis (K, T, d, tau)
        a = z[IA]
        np.divide(z[IB], a, out=Zp[0])
        np.log1p(np.negative(a, out=Zp[1]), out=Zp[1])
        np.divide(-h, Zp[1], out=Zp[1])
        Zp[2] = z[ID]
        wZ = Zp * w
        Km, Tm, dm, taum = np.add.reduce(wZ, axis=1).tolist()
        (KK, KT, _, _), (_, TT, _, _), (_, _, dd, _), (_, _, _, tt) = (wZ @ Zp.T).tolist()
        # bank-mean covariance of (x, d, alpha, beta) for the within-hypothesis part
        Pm = (self._P.reshape(16, self._m) @ w).tolist()
        Pdd, Paa, Pab, Pbb = Pm[5], Pm[10], Pm[11], Pm[15]
        # delta method at the bank mean: K = beta/alpha, T = -h / ln(1 - alpha)
        am = -math.expm1(-h / Tm)
        L = math.log1p(-am)
        gKa, gKb = -Km / am, 1.0 / am
        gTa = -h / (L * L * (1.0 - am))
        K_var = KK - Km * Km + gKa * gKa * Paa + 2.0 * gKa * gKb * Pab + gKb * gKb * Pbb
        T_var = TT - Tm * Tm + gTa * gTa * Paa
        KT_cov = KT - Km * Tm + gTa * (gKa * Paa + gKb * Pab)
        d_var = dd - dm * dm + Pdd
        tau_var = tt - taum * taum + self._tau_q2
        Klo, Khi = self._Klo, self._Khi
        self._K_mean = Klo if Km < Klo else (Khi if Km > Khi else Km)
        Tlo, Thi = c.T_limits_s
        self._T_mean = Tlo if Tm < Tlo else (Thi if Tm > Thi else Tm)
        Kb, Tb, taub = c.K_box_mmhg_h_per_ml, c.T_box_s, c.tau_box_s
        Kp = Kb[0] if Km < Kb[0] else (Kb[1] if Km > Kb[1] else Km)
        Tp = Tb[0] if Tm < Tb[0] else (Tb[1] if Tm > Tb[1] else Tm)
        taup = taub[0] if taum < taub[0] else (taub[1] if taum > taub[1] else taum)
        exc = self._exc * self._exc_scale
        return SchedulingEstimate(t_s, Kp, Tp, taup, math.sqrt(K_var) if K_var > 0.0 else 0.0,
                        math.sqrt(T_var) if T_var > 0.0 else 0.0,
                        math.sqrt(tau_var) if tau_var > 0.0 else 0.0, KT_cov, dm,
                        math.sqrt(d_var) if d_var > 0.0 else 0.0, Kp != Km, Tp != Tm,
                        taup != taum, accepted, rejection, exc if exc < 1.0 else 1.0,
                        1.0 if self._active else self._pi, self._started)


# --- the product's state from the reference's (step-by-step comparisons) ---------------------
_SCALARS = ("_exc", "_exc_acc", "_last_rate", "_rate_acc", "_rbar", "_G", "_dlnK_acc",
            "_absdlnK_acc", "_R", "_y1", "_y2", "_y_last", "_pi", "_qd_used", "_K_mean",
            "_T_mean", "_last_stamp")
_COUNTS = ("_k", "_k_started", "_head", "_since_move", "_n_noise", "_repeats", "_gated",
           "_hold", "_active", "_started")


def copy_state(reference: ReferenceEstimator, est: SchedulingEstimator) -> None:
    """Put the reference's state into a ``SchedulingEstimator`` (its kernel's arrays)."""
    from scheduling_estimator import kernel as k

    est._z[:] = reference._z
    est._P[:] = reference._P
    est._w[:] = reference._w
    est._buf[:] = reference._rates
    sf, si = est._sf, est._si
    for name, index in zip(_SCALARS, (k.S_EXC, k.S_EXC_ACC, k.S_LAST_RATE, k.S_RATE_ACC,
                                      k.S_RBAR, k.S_G, k.S_DLNK_ACC, k.S_ABSDLNK_ACC, k.S_R,
                                      k.S_Y1, k.S_Y2, k.S_Y_LAST, k.S_PI, k.S_QD_USED,
                                      k.S_K_MEAN, k.S_T_MEAN, k.S_LAST_STAMP), strict=True):
        sf[index] = getattr(reference, name)
    for name, index in zip(_COUNTS, (k.I_K, k.I_K_STARTED, k.I_HEAD, k.I_SINCE_MOVE,
                                     k.I_N_NOISE, k.I_REPEATS, k.I_GATED, k.I_HOLD, k.I_ACTIVE,
                                     k.I_STARTED), strict=True):
        si[index] = int(getattr(reference, name))
