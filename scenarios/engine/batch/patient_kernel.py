"""The virtual patient, compiled: plant (22) over its delayed pump history and the laws (24a-c).

A transcription of :class:`map_patient_node.patient.Patient` (``measure``, ``advance``,
``_advance_laws``), :class:`map_patient_node.plant.PumpHistory`,
:func:`map_patient_node.plant.plant_substep` and :func:`map_patient_node.plant.hermite_crossing`,
operation by operation and in the same order (no fastmath, no reassociation), so one patient
stepped here gives the same bits as the per-run engine's (``tests/scenarios/engine/batch``).
Keep the two in step: a change of the core's arithmetic must be made here too (the equivalence
tests fail otherwise).

State of one patient (rows of arrays over the patient axis):

- ``pf`` (``F_*``): time [s], x [mmHg], infused integral [ml s/h], tau-law state z1..z3, K,
  the delay scale in force;
- ``pc`` (``C_*``): constants (the tau-law ZOH matrix of the substep, the K-law factor, the
  Table I coefficients, the T and tau saturations, the baseline, the noise sd, the substep);
- the pump history: breakpoint times and rates in a buffer (``ht``, ``hr``) with ``hi`` = (start,
  count); its first entry starts at ``-inf`` with rate 0, as :class:`PumpHistory`'s.

What the compiled patient does not model (the trial runs such scenarios per patient instead,
:func:`unsupported`): frozen parameters (``constant_parameters``) and an unbounded delay
(``tau_max_s: null``, whose history is never pruned).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from functools import lru_cache

import numpy as np
from numba import njit

from map_interfaces.scenario import Scenario
from map_patient_node.coefficients import PatientCoefficients, cohort_member, seed_sequence_rngs
from map_patient_node.patient import Patient, PatientConfig
from map_patient_node.step import noise_rng, patient_config

# float state (pf)
F_T, F_X, F_INTEGRAL, F_Z1, F_Z2, F_Z3, F_K, F_SCALE = range(8)
N_PF = 8
# constants (pc): tau-law ZOH (9 + 3), K-law factor, coefficients, saturations, noise, substep
(C_A00, C_A01, C_A02, C_A10, C_A11, C_A12, C_A20, C_A21, C_A22, C_B0, C_B1, C_B2, C_EK,
 C_K0, C_K1, C_BT, C_A2, C_BTAU, C_TAU_IN, C_T0, C_TMIN, C_TMAX, C_TAU_MAX, C_BASELINE,
 C_INTENSITY, C_SIGMA, C_HSUB, C_NSUB, C_DELAY_BOUND, C_PRUNE_MARGIN) = range(30)
N_PC = 30
# history bookkeeping (hi)
H_START, H_COUNT = 0, 1


def unsupported(scenario: Scenario) -> str | None:
    """Why the compiled patient cannot run ``scenario`` (None: it can)."""
    spec = scenario.patient
    if spec.constant_parameters is not None:
        return "patient.constant_parameters (frozen K, T, tau)"
    if spec.tau_max_s is None:
        return "patient.tau_max_s: null (an unbounded delay keeps an unbounded pump history)"
    return None


def history_capacity(cfg: PatientConfig, period_s: float) -> int:
    """Buffer length of the pump history: twice the breakpoints a pruned history can hold."""
    if cfg.tau_max_s is None or cfg.constant_parameters is not None:
        raise ValueError("the compiled patient needs tau_max_s and the parameter laws")
    reach = cfg.tau_max_s + 1.0 + cfg.max_substep_s  # delay bound + prune margin
    return 2 * (int(math.ceil(reach / period_s)) + 8)


#: one patient of a batch: its configuration and its (unused) measurement-noise generator
PatientDraw = tuple[PatientConfig, np.random.Generator]


def scenario_draws(scenarios: Sequence[Scenario]) -> list[PatientDraw]:
    """The patients of per-patient scenarios, built as the per-run engine builds them."""
    return [(patient_config(sc), noise_rng(sc)) for sc in scenarios]


def cohort_draws(scenario: Scenario, seed: int, indices: Sequence[int]) -> list[PatientDraw]:
    """Patients ``indices`` of the cohort drawn from ``seed``, with ``scenario``'s patient settings.

    The same patients as ``patient_config(patient_scenario(scenario, i, seed))`` and its
    ``noise_rng`` (scenarios.studies.cohort), without building a scenario per patient.
    """
    base = patient_config(scenario)
    out = []
    for i in indices:
        coefficients, child = cohort_member(seed, int(i))
        out.append((replace(base, coefficients=coefficients), seed_sequence_rngs(child)[1]))
    return out


@lru_cache(maxsize=4096)
def _discretisation(coefficients: PatientCoefficients, h_sub: float) -> tuple[float, ...]:
    """``Patient._discretisation(h_sub)`` (the tau-law ZOH by scipy's expm, the K-law factor),
    shared by the scenarios of one patient."""
    return Patient(PatientConfig(coefficients=coefficients))._discretisation(h_sub)


def pack(draws: Sequence[PatientDraw], period_s: float, n_steps: int
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State, constants, empty histories and the standard normals of the patients ``draws``.

    Each constant is read from a real :class:`~map_patient_node.patient.Patient` of the
    patient's configuration, so it has one source. The noise draws are each patient's
    generator's first ``n_steps`` standard normals (the generators are consumed): numpy's bulk
    draw equals the one-at-a-time draws of ``Patient.measure``.

    Returns ``(pf, pc, ht, hr, hi, z)``; ``z`` has shape ``(n, n_steps)`` (zeros without noise).
    """
    n = len(draws)
    h = period_s
    cap = history_capacity(draws[0][0], h)
    pf, pc = np.zeros((n, N_PF)), np.zeros((n, N_PC))
    ht, hr = np.zeros((n, cap)), np.zeros((n, cap))
    ht[:, 0] = -math.inf
    hi = np.zeros((n, 2), dtype=np.int64)
    hi[:, H_COUNT] = 1
    z = np.zeros((n, n_steps))
    for i, (cfg, rng) in enumerate(draws):
        if history_capacity(cfg, h) != cap:
            raise ValueError("pack: the patients of one batch must share tau_max_s and max_substep_s")
        p = Patient(cfg, rng)
        c = cfg.coefficients
        n_sub = max(1, math.ceil(h / cfg.max_substep_s - 1e-9))  # as Patient._advance_laws
        h_sub = h / n_sub
        pc[i, C_A00:C_EK + 1] = _discretisation(c, h_sub)
        pc[i, C_K0], pc[i, C_K1], pc[i, C_BT] = c.k0_mmhg_h_per_ml, c.k1_h_per_ml, c.b_T_h_per_ml
        pc[i, C_A2], pc[i, C_BTAU] = c.a_tau2_s2, c.b_tau1_s
        pc[i, C_TAU_IN] = p._tau_input_per_ml_per_h
        pc[i, C_T0], pc[i, C_TMIN], pc[i, C_TMAX] = cfg.T0_s, cfg.T_min_s, cfg.T_max_s
        pc[i, C_TAU_MAX] = p._tau_max
        pc[i, C_BASELINE] = cfg.baseline_map_mmhg
        pc[i, C_INTENSITY] = cfg.noise_intensity_mmhg2_s
        if cfg.noise_intensity_mmhg2_s > 0.0:
            pc[i, C_SIGMA] = math.sqrt(cfg.noise_intensity_mmhg2_s / h)  # as Patient.measure
            z[i] = rng.standard_normal(n_steps)
        pc[i, C_HSUB], pc[i, C_NSUB] = h_sub, n_sub
        pc[i, C_DELAY_BOUND], pc[i, C_PRUNE_MARGIN] = p._delay_bound, p._prune_margin
        pf[i, F_K] = p._K
        pf[i, F_SCALE] = p._scale
    return pf, pc, ht, hr, hi, z


def scale_schedule(cfg: PatientConfig, period_s: float, n_steps: int) -> np.ndarray:
    """The delay scale in force after each advance (``Patient._delay_scale_at`` of its clock)."""
    p = Patient(replace(cfg, noise_intensity_mmhg2_s=0.0))
    out = np.empty(n_steps)
    t = 0.0
    for k in range(n_steps):
        t = t + period_s  # the patient's clock: t0 + duration, accumulated
        out[k] = p._delay_scale_at(t)
    return out


# --- the pump history ----------------------------------------------------------------------------

@njit
def bisect_right(a: np.ndarray, lo: int, hi: int, x: float) -> int:
    """``bisect.bisect_right(a[lo:hi], x)`` (relative to ``lo``)."""
    left, right = lo, hi
    while left < right:
        mid = (left + right) // 2
        if x < a[mid]:
            right = mid
        else:
            left = mid + 1
    return left - lo


@njit
def history_append(ht: np.ndarray, hr: np.ndarray, hi: np.ndarray, start_s: float,
                   rate: float) -> None:
    """:meth:`PumpHistory.append` on one patient's buffer."""
    s, n = hi[H_START], hi[H_COUNT]
    last = s + n - 1
    if start_s < ht[last]:
        raise ValueError("pump history: start_s earlier than the last breakpoint")
    if rate == hr[last]:
        return
    if start_s == ht[last] and n > 1:
        hr[last] = rate
        if hr[last - 1] == rate:
            hi[H_COUNT] = n - 1
        return
    if s + n == ht.size:  # compact to the front of the buffer
        for j in range(n):
            ht[j] = ht[s + j]
            hr[j] = hr[s + j]
        s = 0
        hi[H_START] = 0
        if n == ht.size:
            raise ValueError("pump history: buffer full")
    ht[s + n] = start_s
    hr[s + n] = rate
    hi[H_COUNT] = n + 1


@njit
def history_prune(ht: np.ndarray, hi: np.ndarray, horizon_s: float) -> None:
    """:meth:`PumpHistory.prune`: drop breakpoints no lookup at ``s >= horizon_s`` reaches."""
    s, n = hi[H_START], hi[H_COUNT]
    k = bisect_right(ht, s, s + n, horizon_s) - 1
    if k > 0:
        hi[H_START] = s + k
        hi[H_COUNT] = n - k


# --- the plant step (map_patient_node.plant) -----------------------------------------------------

@njit
def hermite_crossing(ta: float, h: float, tau_a: float, tau_b: float, ma: float, mb: float,
                     target: float, lo: float, guess: float) -> float:
    """:func:`map_patient_node.plant.hermite_crossing` (safeguarded Newton on the Hermite cubic)."""
    d = tau_a - tau_b
    a, b = lo, 1.0
    l2 = a * a
    l3 = l2 * a
    tau = ((2 * l3 - 3 * l2 + 1) * tau_a + (l3 - 2 * l2 + a) * ma
           + (3 * l2 - 2 * l3) * tau_b + (l3 - l2) * mb)
    ga = ta + a * h - target - tau
    lam = guess if a < guess < b else 0.5 * (a + b)
    for _ in range(60):
        l2 = lam * lam
        l3 = l2 * lam
        tau = ((2 * l3 - 3 * l2 + 1) * tau_a + (l3 - 2 * l2 + lam) * ma
               + (3 * l2 - 2 * l3) * tau_b + (l3 - l2) * mb)
        dtau = (6 * l2 - 6 * lam) * d + (3 * l2 - 4 * lam + 1) * ma + (3 * l2 - 2 * lam) * mb
        val, slope = ta + lam * h - target - tau, h - dtau
        if val == 0.0:
            return lam
        if (val < 0.0) == (ga < 0.0):
            a, ga = lam, val
        else:
            b = lam
        step = lam - val / slope if slope != 0.0 else a - 1.0
        lam_new = step if a < step < b else 0.5 * (a + b)
        if abs(lam_new - lam) <= 1e-15:
            return lam_new
        lam = lam_new
    return lam


@njit
def plant_substep(times: np.ndarray, rates: np.ndarray, s0: int, nt: int, ta: float, h: float,
                  tau_a: float, tau_b: float, K_a: float, K_b: float, T_a: float, T_b: float,
                  x: float, dtau_a: float, dtau_b: float) -> float:
    """:func:`map_patient_node.plant.plant_substep` on the history ``times/rates[s0:s0 + nt]``."""
    s_a = ta - tau_a
    ds = (ta + h - tau_b) - s_a
    i = bisect_right(times, s0, s0 + nt, s_a) - 1
    if i < 0:
        i = 0
    dK, dT = K_b - K_a, T_b - T_a
    if ds == 0.0 and tau_a == tau_b:
        Kv = (K_a + 0.5 * dK) * rates[s0 + i]
        return Kv + (x - Kv) * math.exp(-h / (T_a + 0.5 * dT))
    curved = dtau_a != 0.0 or dtau_b != 0.0 or tau_a != tau_b
    ma, mb = h * dtau_a, h * dtau_b
    if curved and (dtau_a > 1.0 or dtau_b > 1.0 or tau_b - tau_a > h):
        d = tau_a - tau_b
        qa, qb, qc = 6 * d + 3 * ma + 3 * mb, -6 * d - 4 * ma - 2 * mb, ma - h
        r0 = r1 = 2.0  # the roots in (1e-9, 1 - 1e-9), sorted; 2.0: none
        if qa == 0.0:
            if qb != 0.0:
                r0 = -qc / qb
        else:
            disc = qb * qb - 4 * qa * qc
            if disc > 0.0:
                sq = math.sqrt(disc)
                r0, r1 = (-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa)
        if not 1e-9 < r0 < 1.0 - 1e-9:
            r0 = 2.0
        if not 1e-9 < r1 < 1.0 - 1e-9:
            r1 = 2.0
        if r1 < r0:
            r0, r1 = r1, r0
        if r0 < 2.0:
            lam_prev, tp, dp = 0.0, tau_a, dtau_a
            for part in range(3):
                lam = r0 if part == 0 else (r1 if part == 1 else 1.0)
                if lam == 2.0:
                    continue
                if lam < 1.0:
                    l2 = lam * lam
                    l3 = l2 * lam
                    tn = ((2 * l3 - 3 * l2 + 1) * tau_a + (l3 - 2 * l2 + lam) * ma
                          + (3 * l2 - 2 * l3) * tau_b + (l3 - l2) * mb)
                    dn = ((6 * l2 - 6 * lam) * d + (3 * l2 - 4 * lam + 1) * ma
                          + (3 * l2 - 2 * lam) * mb) / h
                else:
                    tn, dn = tau_b, dtau_b
                x = plant_substep(times, rates, s0, nt, ta + lam_prev * h, (lam - lam_prev) * h,
                                  tp, tn, K_a + lam_prev * dK, K_a + lam * dK,
                                  T_a + lam_prev * dT, T_a + lam * dT, x, dp, dn)
                lam_prev, tp, dp = lam, tn, dn
            return x
    up = ds > 0.0
    s_b = s_a + ds
    j = i + 1 if up else i
    lam0 = 0.0
    while True:
        if up:
            crossing = j < nt and times[s0 + j] < s_b
            rate = rates[s0 + j - 1]
        else:
            crossing = j > 0 and times[s0 + j] > s_b
            rate = rates[s0 + j]
        if crossing:
            target = times[s0 + j]
            lam1 = (target - s_a) / ds
            if curved:
                lam1 = hermite_crossing(ta, h, tau_a, tau_b, ma, mb, target, lam0, lam1)
        else:
            lam1 = 1.0
        lm = 0.5 * (lam0 + lam1)
        Kv = (K_a + lm * dK) * rate
        x = Kv + (x - Kv) * math.exp(-(lam1 - lam0) * h / (T_a + lm * dT))
        if not crossing:
            return x
        lam0 = lam1
        j += 1 if up else -1


# --- the patient (map_patient_node.patient) ------------------------------------------------------

@njit
def law_T(pc: np.ndarray, integral: float) -> float:
    """T law (24b): sat[T_min, T_max](T0 + b_T int u dt) [s] (``Patient._T``)."""
    T = pc[C_T0] + pc[C_BT] * integral
    return pc[C_TMIN] if T < pc[C_TMIN] else (pc[C_TMAX] if T > pc[C_TMAX] else T)


@njit
def true_delay(pf: np.ndarray, pc: np.ndarray) -> float:
    """``Patient._tau_true(Patient._tau_law_s())``: the saturated true delay [s]."""
    tau_law = (pf[F_Z1] + pc[C_BTAU] * pf[F_Z2]) / pc[C_A2]
    tau = pf[F_SCALE] * tau_law
    tau_max = pc[C_TAU_MAX]
    return 0.0 if tau < 0.0 else (tau_max if tau > tau_max else tau)


@njit
def advance(pf: np.ndarray, pc: np.ndarray, ht: np.ndarray, hr: np.ndarray, hi: np.ndarray,
            u: float, duration: float, scale_next: float) -> None:
    """:meth:`Patient.advance` with the laws on: hold ``u`` [ml/h] for ``duration`` [s]."""
    if not (math.isfinite(u) and u >= 0.0):
        raise ValueError("rate_ml_per_h: must be finite and >= 0")
    t0 = pf[F_T]
    history_append(ht, hr, hi, t0, u)
    if duration == 0.0:
        return
    s0, nt = hi[H_START], hi[H_COUNT]
    n = int(pc[C_NSUB])
    h = pc[C_HSUB]
    a00, a01, a02, a10, a11, a12 = pc[C_A00], pc[C_A01], pc[C_A02], pc[C_A10], pc[C_A11], pc[C_A12]
    a20, a21, a22, b0, b1, b2, e_k = (pc[C_A20], pc[C_A21], pc[C_A22], pc[C_B0], pc[C_B1],
                                      pc[C_B2], pc[C_EK])
    u_tau = u * pc[C_TAU_IN]
    K_inf = pc[C_K0] * math.exp(-pc[C_K1] * u)  # (24a) equilibrium
    z1, z2, z3 = pf[F_Z1], pf[F_Z2], pf[F_Z3]
    a2 = pc[C_A2]
    inv_a2, b_tau = 1.0 / a2, pc[C_BTAU]
    K_a = pf[F_K]
    I_a = pf[F_INTEGRAL]
    T_a = law_T(pc, I_a)
    scale, tau_max = pf[F_SCALE], pc[C_TAU_MAX]
    # Patient._tau_and_slope(z1, z2, z3)
    tau_a = scale * (z1 + b_tau * z2) / a2
    if tau_a <= 0.0:
        tau_a, dtau_a = 0.0, 0.0
    elif tau_a >= tau_max:
        tau_a, dtau_a = tau_max, 0.0
    else:
        dtau_a = scale * (z2 + b_tau * z3) / a2
    x = pf[F_X]
    for k in range(n):
        z1, z2, z3 = (a00 * z1 + a01 * z2 + a02 * z3 + b0 * u_tau,
                      a10 * z1 + a11 * z2 + a12 * z3 + b1 * u_tau,
                      a20 * z1 + a21 * z2 + a22 * z3 + b2 * u_tau)
        K_b = K_inf + (K_a - K_inf) * e_k
        I_b = I_a + u * h
        T_b = law_T(pc, I_b)
        tau_b = scale * (z1 + b_tau * z2) * inv_a2
        if tau_b <= 0.0:
            tau_b, dtau_b = 0.0, 0.0
        elif tau_b >= tau_max:
            tau_b, dtau_b = tau_max, 0.0
        else:
            dtau_b = scale * (z2 + b_tau * z3) * inv_a2
        x = plant_substep(ht, hr, s0, nt, t0 + k * h, h, tau_a, tau_b, K_a, K_b, T_a, T_b, x,
                          dtau_a, dtau_b)
        K_a, I_a, T_a, tau_a, dtau_a = K_b, I_b, T_b, tau_b, dtau_b
    pf[F_X] = x
    pf[F_K] = K_a
    pf[F_INTEGRAL] = I_a
    pf[F_Z1], pf[F_Z2], pf[F_Z3] = z1, z2, z3
    t1 = t0 + duration
    pf[F_T] = t1
    pf[F_SCALE] = scale_next
    history_prune(ht, hi, t1 - pc[C_DELAY_BOUND] - pc[C_PRUNE_MARGIN])


@njit
def measure(pf: np.ndarray, pc: np.ndarray, d_o: float, z: float
            ) -> tuple[float, float, float, float, float, float]:
    """:meth:`Patient.measure`: ``(t, map, map_true, K, T, tau)`` with the standard normal ``z``."""
    true_map = pc[C_BASELINE] + pf[F_X] + d_o  # (22): y = x + d_o
    noise = 0.0
    if pc[C_INTENSITY] > 0.0:
        noise = pc[C_SIGMA] * z
    return (pf[F_T], true_map + noise, true_map, pf[F_K], law_T(pc, pf[F_INTEGRAL]),
            true_delay(pf, pc))
