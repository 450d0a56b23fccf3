"""The estimator's per-period kernel, compiled with numba (pure: numpy, numba; no rclpy).

One call of :func:`update` is one period of :class:`scheduling_estimator.estimator.
SchedulingEstimator`: the time update of every delay hypothesis, the sample checks, the
measurement update with the bank likelihood and the disturbance mode, and the output moments.
Everything lives in preallocated arrays owned by the estimator (hypotheses last):

- ``z`` (4, M): per hypothesis the filter state (x, d, alpha, beta) of model (E1);
- ``P`` (4, 4, M): its covariance; ``w`` (M,): the delay posterior;
- ``buf`` (2 L,): the ring of delivered rates, stored twice so a window never wraps;
- ``sf`` / ``si``: float / integer scalars of the state (indices ``S_*`` / ``I_*``);
- ``cf`` / ``ci``: float / integer constants derived from the configuration (``C_*`` / ``CI_*``);
- ``f``, ``idx``: fractional delays and ring offsets per hypothesis; ``var_cap`` (4,): the prior
  variances each variance is capped at (inf for x); ``grid`` (M,): the delays [s];
- ``ws`` (8, M): scratch; ``out``: the estimate (indices ``O_*``).

Model (E1), per hypothesis tau_j = (n_j + f_j) h, over one period with the rate r_i held on
[t_i, t_i + h):

    x_k = (1 - alpha) x_{k-1} + beta ubar_k,   ubar_k = f r_{k-2-n} + (1 - f) r_{k-1-n}
    d_k = d_{k-1} + v_k,   y_k - MAP_b = x_k + d_k + n_k,   alpha = 1 - exp(-h/T), beta = K alpha

The equations, their reasons and the tuning are in docs/estimation.md;
``tests/scheduling_estimator/reference.py`` is an independent numpy transcription the
kernel is checked against. Compiled with ``cache=True`` (next to this file in ``__pycache__``, or in
numba's user cache when that is not writable), so processes and Dask workers load the machine
code instead of compiling it again. No fastmath: the same inputs give the same bits.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# state order of each hypothesis' filter
IX, ID, IA, IB = 0, 1, 2, 3

# float state (sf)
S_EXC, S_EXC_ACC, S_LAST_RATE, S_RATE_ACC, S_RBAR, S_G, S_DLNK_ACC, S_ABSDLNK_ACC = range(8)
S_R, S_Y1, S_Y2, S_Y_LAST, S_PI, S_QD_USED, S_K_MEAN, S_T_MEAN, S_LAST_STAMP = range(8, 17)
N_SF = 17
# integer state (si)
I_K, I_K_STARTED, I_HEAD, I_SINCE_MOVE, I_N_NOISE, I_REPEATS, I_GATED, I_HOLD = range(8)
I_ACTIVE, I_STARTED = 8, 9
N_SI = 10
# float constants (cf)
(C_H, C_EXC_A, C_EXC_SCALE, C_NOISE_L, C_R_FLOOR, C_FLOOR, C_QUANT2, C_TAU_Q2, C_QK, C_QT,
 C_QD, C_QD_ON, C_QX, C_P_OFF, C_RBAR_L, C_QUIET_DR, C_P_DIFF, C_RISE, C_T_RISE, C_K1, C_GK,
 C_GATE2, C_GATE_MIN2, C_ALPHA_LO, C_ALPHA_HI, C_KLO, C_KHI, C_TLO, C_THI, C_PLAUS_LO,
 C_PLAUS_HI, C_BASELINE, C_INF_THR, C_ONSET, C_KDV, C_TDV, C_KBOX_LO, C_KBOX_HI, C_TBOX_LO,
 C_TBOX_HI, C_TAUBOX_LO, C_TAUBOX_HI) = range(42)
N_CF = 42
# integer constants (ci)
CI_MIX, CI_MAX_GATED, CI_FROZEN_SAMPLES, CI_FROZEN_AFTER, CI_HOLD_N, CI_QUIET_N, CI_L = range(7)
N_CI = 7
# the estimate (out)
(O_K, O_T, O_TAU, O_K_SD, O_T_SD, O_TAU_SD, O_KT_COV, O_BIAS, O_BIAS_SD, O_K_CLAMPED,
 O_T_CLAMPED, O_TAU_CLAMPED, O_EXCITATION, O_DISTURBANCE, O_STARTED) = range(15)
N_OUT = 15
# rejection codes (map_interfaces.values.ESTIMATE_REJECTIONS)
ACCEPTED, NON_FINITE, IMPLAUSIBLE, STALE, FROZEN, GATED = range(6)
N_WS = 8  # scratch rows: e, S, g, nis, PH (4 rows)


@njit(cache=True)
def _add_parameter_noise(P: np.ndarray, q00: float, q01: float, q11: float) -> None:
    """P[(alpha, beta), (alpha, beta)] += Q for every hypothesis."""
    for j in range(P.shape[2]):
        P[IA, IA, j] += q00
        P[IA, IB, j] += q01
        P[IB, IA, j] += q01
        P[IB, IB, j] += q11


@njit(cache=True)
def _interact(z: np.ndarray, P: np.ndarray, w: np.ndarray, sf: np.ndarray, cf: np.ndarray,
              ci: np.ndarray, var_cap: np.ndarray) -> None:
    """Every ``mix_every_n`` periods: parameter random walk, law drifts (24a, b), the delay
    bank's Markov transition with IMM mixing in second moments, projection and variance cap."""
    h = cf[C_H]
    n_mix = ci[CI_MIX]
    m = z.shape[1]
    rate_sum = sf[S_RATE_ACC]
    sf[S_RATE_ACC] = 0.0
    am = -math.expm1(-h / sf[S_T_MEAN])
    da = math.log1p(-am) * (1.0 - am)  # T dalpha/dT at the bank mean
    kda = sf[S_K_MEAN] * da
    # random walk of (ln K, ln T) over the last periods, scaled by the mean excitation
    exc = min(1.0, sf[S_EXC_ACC] / n_mix * cf[C_EXC_SCALE])
    sf[S_EXC_ACC] = 0.0
    if exc > 0.0:
        bm = sf[S_K_MEAN] * am
        qK = cf[C_QK] * exc * n_mix
        qT = cf[C_QT] * exc * n_mix
        _add_parameter_noise(P, qT * da * da, qT * da * kda, qK * bm * bm + qT * kda * kda)
    # K drift of law (24a) with the nominal k1, a_k: beta scaled, its variance grown
    if sf[S_DLNK_ACC] != 0.0:
        scale = math.exp(sf[S_DLNK_ACC])
        grow = cf[C_KDV] * sf[S_ABSDLNK_ACC]
        for j in range(m):
            z[IB, j] *= scale
            P[IB, IB, j] += z[IB, j] * z[IB, j] * grow
        sf[S_DLNK_ACC] = 0.0
        sf[S_ABSDLNK_ACC] = 0.0
    if rate_sum > 0.0:
        # T drift of law (24b): T += c_T dV, i.e. alpha -> alpha (1 - alpha dT / h), K kept
        if cf[C_T_RISE] > 0.0:
            dT = cf[C_T_RISE] * rate_sum
            c = dT / h
            for j in range(m):
                fj = 1.0 - z[IA, j] * c
                z[IA, j] *= fj
                z[IB, j] *= fj
            qT = cf[C_TDV] * dT / sf[S_T_MEAN]
            if qT > 0.0:
                _add_parameter_noise(P, qT * da * da, qT * da * kda, qT * kda * kda)
        _mix(z, P, w, min(0.45, cf[C_RISE] * rate_sum + cf[C_P_DIFF] * n_mix),
             min(0.45, cf[C_P_DIFF] * n_mix), cf[C_FLOOR] * n_mix)
    # projection onto the physical limits of K (alpha is kept in range each period)
    for j in range(m):
        a = z[IA, j]
        b = max(z[IB, j], cf[C_KLO] * a)
        z[IB, j] = min(b, cf[C_KHI] * a)
    # cap each variance at its prior (rows and columns scaled: P stays >= 0)
    sc = np.empty(4)
    for j in range(m):
        for i in range(4):
            sc[i] = math.sqrt(min(1.0, var_cap[i] / max(P[i, i, j], 1e-300)))
        for i in range(4):
            for k in range(4):
                P[i, k, j] = P[i, k, j] * sc[i] * sc[k]


@njit(cache=True)
def _mix(z: np.ndarray, P: np.ndarray, w: np.ndarray, up: float, dn: float, eps: float) -> None:
    """The delay bank's transition: flows into each hypothesis (stay, from below, from above, a
    jump from anywhere), each destination's filter mixed from its sources in second moments
    (A = P + z z^T mixes linearly)."""
    m = z.shape[1]
    A = np.empty((4, 4, m))
    for j in range(m):
        for i in range(4):
            for k in range(4):
                A[i, k, j] = z[i, j] * z[k, j] + P[i, k, j]
    zbar = np.zeros(4)
    Abar = np.zeros((4, 4))
    for j in range(m):
        for i in range(4):
            zbar[i] += z[i, j] * w[j]
            for k in range(4):
                Abar[i, k] += A[i, k, j] * w[j]
    fs = np.empty(m)
    zn = np.empty((4, m))
    An = np.empty((4, 4, m))
    stay = 1.0 - up - dn
    for j in range(m):
        fs[j] = w[j] * stay
    fs[0] += dn * w[0]
    fs[m - 1] += up * w[m - 1]
    for j in range(m):
        for i in range(4):
            zn[i, j] = z[i, j] * fs[j]
            for k in range(4):
                An[i, k, j] = A[i, k, j] * fs[j]
    for j in range(1, m):  # up: from j - 1
        fb = up * w[j - 1]
        for i in range(4):
            zn[i, j] += z[i, j - 1] * fb
            for k in range(4):
                An[i, k, j] += A[i, k, j - 1] * fb
        fs[j] += fb
    if dn > 0.0:
        for j in range(m - 1):  # down: from j + 1
            fa = dn * w[j + 1]
            for i in range(4):
                zn[i, j] += z[i, j + 1] * fa
                for k in range(4):
                    An[i, k, j] += A[i, k, j + 1] * fa
            fs[j] += fa
    total = 0.0
    for j in range(m):
        for i in range(4):
            zn[i, j] += eps * zbar[i]
            for k in range(4):
                An[i, k, j] += eps * Abar[i, k]
        fs[j] += eps
        inv = 1.0 / fs[j]
        for i in range(4):
            z[i, j] = zn[i, j] * inv
        for i in range(4):
            for k in range(4):
                P[i, k, j] = An[i, k, j] * inv - z[i, j] * z[k, j]
        total += fs[j]
    for j in range(m):
        w[j] = fs[j] / total


@njit(cache=True)
def _predict(z: np.ndarray, P: np.ndarray, w: np.ndarray, buf: np.ndarray, sf: np.ndarray,
             si: np.ndarray, cf: np.ndarray, ci: np.ndarray, f: np.ndarray, idx: np.ndarray,
             var_cap: np.ndarray, r: float) -> None:
    """Time update over one period: rate history, excitation, law drifts, EKF prediction."""
    h = cf[C_H]
    exc = sf[S_EXC]
    exc += (1.0 - cf[C_EXC_A]) * (abs(r - sf[S_LAST_RATE]) / h - exc)
    sf[S_EXC] = exc
    sf[S_EXC_ACC] += exc
    sf[S_LAST_RATE] = r
    L = ci[CI_L]
    head = si[I_HEAD] + 1
    if head == L:
        head = 0
    si[I_HEAD] = head
    buf[head] = r
    buf[head + L] = r
    if si[I_STARTED] == 0 and r >= cf[C_INF_THR]:
        si[I_STARTED] = 1
        si[I_K_STARTED] = si[I_K]
    sf[S_RATE_ACC] += r
    dev = r - sf[S_RBAR]
    si[I_SINCE_MOVE] = 0 if abs(dev) > cf[C_QUIET_DR] else si[I_SINCE_MOVE] + 1
    sf[S_RBAR] += cf[C_RBAR_L] * dev
    if cf[C_K1] > 0.0:  # nominal K law (24a): G' = (exp(-k1 u) - G) / a_k, K = k0 G
        G = sf[S_G]
        G1 = G + (math.exp(-cf[C_K1] * r) - G) * cf[C_GK]
        dl = math.log(G1 / G)
        sf[S_G] = G1
        sf[S_DLNK_ACC] += dl
        sf[S_ABSDLNK_ACC] += abs(dl)
    if si[I_K] % ci[CI_MIX] == 0:
        _interact(z, P, w, sf, cf, ci, var_cap)
    m = z.shape[1]
    quant2, qx = cf[C_QUANT2], cf[C_QX]
    for j in range(m):
        r0 = buf[idx[j] + head]  # r_{k-1-n_j}
        dr = r0 - buf[idx[m + j] + head]  # - r_{k-2-n_j}
        ubar = r0 - f[j] * dr  # (1 - f) r0 + f r1
        x, alpha, beta = z[IX, j], z[IA, j], z[IB, j]
        # F = I + e_x g^T, g = (-alpha, 0, -x, ubar); P <- F P F^T = P + e_x v^T + v e_x^T
        # + (g.v) e_x e_x^T with v = P g
        g0, g2, g3 = -alpha, -x, ubar
        v0 = P[0, 0, j] * g0 + P[0, 2, j] * g2 + P[0, 3, j] * g3
        v1 = P[1, 0, j] * g0 + P[1, 2, j] * g2 + P[1, 3, j] * g3
        v2 = P[2, 0, j] * g0 + P[2, 2, j] * g2 + P[2, 3, j] * g3
        v3 = P[3, 0, j] * g0 + P[3, 2, j] * g2 + P[3, 3, j] * g3
        sv = g0 * v0 + g2 * v2 + g3 * v3
        P[IX, 0, j] += v0
        P[IX, 1, j] += v1
        P[IX, 2, j] += v2
        P[IX, 3, j] += v3
        P[0, IX, j] += v0
        P[1, IX, j] += v1
        P[2, IX, j] += v2
        P[3, IX, j] += v3
        # process noise of x: delay-grid quantisation of the delayed rate change (the true
        # delay lies between grid points: ~step/sqrt(12) error in the switching time)
        q = dr * beta
        q = q * q * quant2 + sv
        if qx > 0.0:
            q += qx
        P[IX, IX, j] += q
        z[IX, j] = x + (beta * ubar + g0 * x)  # x <- (1 - alpha) x + beta ubar
    qd = cf[C_QD_ON] if si[I_ACTIVE] != 0 else cf[C_QD]
    sf[S_QD_USED] = qd
    for j in range(m):
        P[ID, ID, j] += qd


@njit(cache=True)
def _noise_update(sf: np.ndarray, si: np.ndarray, cf: np.ndarray, y: float) -> None:
    """Measurement-noise variance from the second difference of consecutive valid samples:
    var(y_k - 2 y_{k-1} + y_{k-2}) = 6 sigma^2 (model-free; terms clipped at 25 R)."""
    y1, y2 = sf[S_Y1], sf[S_Y2]
    if not (math.isnan(y1) or math.isnan(y2)):
        d2 = y - 2.0 * y1 + y2
        R = sf[S_R]
        n = si[I_N_NOISE] + 1  # running mean until the EWMA memory is reached
        si[I_N_NOISE] = n
        q = min(d2 * d2 / 6.0, 25.0 * R) if n > 10 else d2 * d2 / 6.0
        lam = cf[C_NOISE_L] if n * cf[C_NOISE_L] > 1.0 else 1.0 / n
        sf[S_R] = max(cf[C_R_FLOOR], R + lam * (q - R))
    sf[S_Y2] = y1
    sf[S_Y1] = y


@njit(cache=True)
def _innovations(z: np.ndarray, P: np.ndarray, R: float, y_dev: float, ws: np.ndarray) -> int:
    """e, S, g = e/S, nis = e g and PH = P H^T (H = (1, 1, 0, 0)) into ``ws``; argmin of nis."""
    jb = 0
    for j in range(z.shape[1]):
        e = y_dev - (z[IX, j] + z[ID, j])
        for i in range(4):
            ws[4 + i, j] = P[IX, i, j] + P[ID, i, j]
        S = ws[4 + IX, j] + ws[4 + ID, j] + R
        g = e / S
        ws[0, j], ws[1, j], ws[2, j], ws[3, j] = e, S, g, e * g
        if ws[3, j] < ws[3, jb]:
            jb = j
    return jb


@njit(cache=True)
def _correct(z: np.ndarray, P: np.ndarray, w: np.ndarray, sf: np.ndarray, si: np.ndarray,
             cf: np.ndarray, ci: np.ndarray, y_dev: float, ws: np.ndarray) -> bool:
    """Measurement update of every hypothesis with y - MAP_b; False when the sample is gated."""
    m = z.shape[1]
    jb = _innovations(z, P, sf[S_R], y_dev, ws)
    best = ws[3, jb]
    step = False
    if best > cf[C_GATE2]:
        eb = ws[0, jb]
        if eb * eb > cf[C_GATE_MIN2]:
            if si[I_GATED] < ci[CI_MAX_GATED]:
                si[I_GATED] += 1
                return False
            # a level that persists is no artefact but a step of the output: re-open the
            # variance of d by the step, and take it as a disturbance
            for j in range(m):
                P[ID, ID, j] += eb * eb
            _innovations(z, P, sf[S_R], y_dev, ws)
            step = True
    si[I_GATED] = 0
    # disturbance mode: two-mode posterior on the most probable hypothesis' innovation
    jw = 0
    for j in range(m):
        if w[j] > w[jw]:
            jw = j
    ew = ws[0, jw]
    base = ws[1, jw] - sf[S_QD_USED]
    Sq = base + cf[C_QD]
    Sa = base + cf[C_QD_ON]
    lq = -0.5 * (ew * ew / Sq + math.log(Sq))
    la = -0.5 * (ew * ew / Sa + math.log(Sa))
    active = si[I_ACTIVE] != 0
    gate_open = si[I_STARTED] != 0 and si[I_SINCE_MOVE] >= ci[CI_QUIET_N]
    p_on = cf[C_ONSET] if gate_open else 0.0
    pi = sf[S_PI] * (1.0 - cf[C_P_OFF]) + (1.0 - sf[S_PI]) * p_on
    if pi > 0.0:
        if la > lq:
            pa = pi
            pq = (1.0 - pi) * math.exp(lq - la)
        else:
            pa = pi * math.exp(la - lq)
            pq = 1.0 - pi
        post = pa / (pa + pq)
        # while the pump is moving a surprise is a model error, not a disturbance onset
        sf[S_PI] = post if gate_open or active or post < pi else pi
    else:
        sf[S_PI] = 0.0
    if step:
        sf[S_PI] = 1.0
    if sf[S_PI] > 0.5:
        si[I_HOLD] = ci[CI_HOLD_N]  # hysteresis: stay in the mode hold_s after the evidence
    elif si[I_HOLD] > 0:
        si[I_HOLD] -= 1
    si[I_ACTIVE] = 1 if si[I_HOLD] > 0 else 0
    if si[I_ACTIVE] != 0:
        # d-only (Schmidt) update: x, alpha, beta considered; no delay evidence
        for j in range(m):
            S = ws[1, j]
            Gd = ws[4 + ID, j] / S
            z[ID, j] += Gd * ws[0, j]
            for i in range(4):
                P[ID, i, j] -= Gd * ws[4 + i, j]
            for i in range(4):
                P[i, ID, j] -= ws[4 + i, j] * Gd
            P[ID, ID, j] += S * Gd * Gd
        return True
    total = 0.0
    for j in range(m):
        S, g = ws[1, j], ws[2, j]
        for i in range(4):
            z[i, j] += ws[4 + i, j] * g
        rs = 1.0 / math.sqrt(S)
        for i in range(4):
            ws[4 + i, j] *= rs
        for i in range(4):
            for k in range(4):
                P[i, k, j] -= ws[4 + i, j] * ws[4 + k, j]
        # bank likelihood: w_j *= N(e_j; 0, S_j), scaled by the best hypothesis' exp term
        lik = math.exp((ws[3, j] - best) * -0.5) * rs
        ws[3, j] = lik
        w[j] *= lik
        total += w[j]
    if total > 1e-250:  # the usual case
        for j in range(m):
            w[j] /= total
    else:  # every probable hypothesis failed: restart from the likelihood alone
        total = 0.0
        for j in range(m):
            total += ws[3, j]
        for j in range(m):
            w[j] = ws[3, j] / total
    for j in range(m):
        w[j] = max(w[j], 1e-300)  # no exact zeros: a ratio stays defined
        z[IA, j] = min(max(z[IA, j], cf[C_ALPHA_LO]), cf[C_ALPHA_HI])  # T finite and > 0
    return True


@njit(cache=True)
def _box(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@njit(cache=True)
def _estimate(z: np.ndarray, P: np.ndarray, w: np.ndarray, sf: np.ndarray, si: np.ndarray,
              cf: np.ndarray, grid: np.ndarray, out: np.ndarray) -> None:
    """Bank mean and covariance of (K, T, d, tau): K = beta/alpha, T = -h/ln(1 - alpha), with
    the delta-method covariance at the bank mean plus the spread between hypotheses."""
    h = cf[C_H]
    Km = Tm = dm = taum = KK = KT = TT = dd = tt = Pdd = Paa = Pab = Pbb = 0.0
    for j in range(z.shape[1]):
        wj = w[j]
        K = z[IB, j] / z[IA, j]
        T = -h / math.log1p(-z[IA, j])
        d = z[ID, j]
        wK, wT, wd, wtau = K * wj, T * wj, d * wj, grid[j] * wj
        Km += wK
        Tm += wT
        dm += wd
        taum += wtau
        KK += wK * K
        KT += wK * T
        TT += wT * T
        dd += wd * d
        tt += wtau * grid[j]
        Pdd += P[ID, ID, j] * wj
        Paa += P[IA, IA, j] * wj
        Pab += P[IA, IB, j] * wj
        Pbb += P[IB, IB, j] * wj
    am = -math.expm1(-h / Tm)
    L = math.log1p(-am)
    gKa, gKb = -Km / am, 1.0 / am
    gTa = -h / (L * L * (1.0 - am))
    K_var = KK - Km * Km + gKa * gKa * Paa + 2.0 * gKa * gKb * Pab + gKb * gKb * Pbb
    T_var = TT - Tm * Tm + gTa * gTa * Paa
    d_var = dd - dm * dm + Pdd
    tau_var = tt - taum * taum + cf[C_TAU_Q2]
    sf[S_K_MEAN] = _box(Km, cf[C_KLO], cf[C_KHI])
    sf[S_T_MEAN] = _box(Tm, cf[C_TLO], cf[C_THI])
    Kp = _box(Km, cf[C_KBOX_LO], cf[C_KBOX_HI])
    Tp = _box(Tm, cf[C_TBOX_LO], cf[C_TBOX_HI])
    taup = _box(taum, cf[C_TAUBOX_LO], cf[C_TAUBOX_HI])
    exc = sf[S_EXC] * cf[C_EXC_SCALE]
    out[O_K], out[O_T], out[O_TAU] = Kp, Tp, taup
    out[O_K_SD] = math.sqrt(K_var) if K_var > 0.0 else 0.0
    out[O_T_SD] = math.sqrt(T_var) if T_var > 0.0 else 0.0
    out[O_TAU_SD] = math.sqrt(tau_var) if tau_var > 0.0 else 0.0
    out[O_KT_COV] = KT - Km * Tm + gTa * (gKa * Paa + gKb * Pab)
    out[O_BIAS] = dm
    out[O_BIAS_SD] = math.sqrt(d_var) if d_var > 0.0 else 0.0
    out[O_K_CLAMPED] = 1.0 if Kp != Km else 0.0
    out[O_T_CLAMPED] = 1.0 if Tp != Tm else 0.0
    out[O_TAU_CLAMPED] = 1.0 if taup != taum else 0.0
    out[O_EXCITATION] = exc if exc < 1.0 else 1.0
    out[O_DISTURBANCE] = 1.0 if si[I_ACTIVE] != 0 else sf[S_PI]
    out[O_STARTED] = 1.0 if si[I_STARTED] != 0 else 0.0


@njit(cache=True)
def update(z: np.ndarray, P: np.ndarray, w: np.ndarray, buf: np.ndarray, sf: np.ndarray,
           si: np.ndarray, cf: np.ndarray, ci: np.ndarray, f: np.ndarray, idx: np.ndarray,
           var_cap: np.ndarray, grid: np.ndarray, ws: np.ndarray, out: np.ndarray, y: float,
           rate: float, stamp: float) -> int:
    """One period: the rate delivered over [t - h, t) (NaN: the last known), the sample ``y``
    [mmHg] with its ``stamp`` [s]; the estimate into ``out``; returns the rejection code."""
    if si[I_K] > 0:
        _predict(z, P, w, buf, sf, si, cf, ci, f, idx, var_cap,
                 sf[S_LAST_RATE] if not math.isfinite(rate) else max(rate, 0.0))
    si[I_K] += 1
    code = ACCEPTED
    if not math.isfinite(y):
        code = NON_FINITE
    elif not cf[C_PLAUS_LO] <= y <= cf[C_PLAUS_HI]:
        code = IMPLAUSIBLE
    elif not stamp > sf[S_LAST_STAMP]:
        code = STALE
    elif y == sf[S_Y_LAST] and si[I_K] - si[I_K_STARTED] > ci[CI_FROZEN_AFTER]:
        si[I_REPEATS] += 1
        if si[I_REPEATS] >= ci[CI_FROZEN_SAMPLES]:
            code = FROZEN
    if code == ACCEPTED:
        if y != sf[S_Y_LAST]:
            si[I_REPEATS] = 0
        sf[S_LAST_STAMP] = stamp
        _noise_update(sf, si, cf, y)
        if not _correct(z, P, w, sf, si, cf, ci, y - cf[C_BASELINE], ws):
            code = GATED
    if math.isfinite(y):
        sf[S_Y_LAST] = y
    if code != ACCEPTED:
        sf[S_Y1] = sf[S_Y2] = math.nan
    _estimate(z, P, w, sf, si, cf, grid, out)
    return code
