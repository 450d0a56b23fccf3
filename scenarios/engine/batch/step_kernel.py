"""The two compiled phases of one closed-loop step over a chunk of patients.

:func:`phase_a` is step parts 1 and 2 up to the law (docs/architecture.md, "One step"): the
measurement (:meth:`Patient.measure` with the output disturbance and the patient's noise draw),
the oracle's scheduling values (:func:`map_patient_node.step.oracle_scheduling`) or the
scheduling estimator's update (the estimator's own compiled kernel,
:func:`scheduling_estimator.kernel.update`, called exactly as
:meth:`~scheduling_estimator.estimator.SchedulingEstimator.update` calls it), the law's input and
the supervisor's decision. The law's batched step runs between the phases. :func:`phase_b` takes
the request through the pump limits (:meth:`LawRunner.step`), records the row and steps the
patient (step part 3, :meth:`Patient.advance`).

Rows are recorded into ``rec`` (floats, ``R_*``) and ``rec_i`` (integers, ``RI_*``), shaped
``(column, patient, step)``; ``t_rec`` holds the patients' common clock.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

import scheduling_estimator.kernel as est
from scenarios.engine.batch import patient_kernel as pk
from scenarios.engine.batch import supervisor_kernel as sk
from scenarios.engine.batch.jit import FINGERPRINT
from scenarios.engine.batch.law_kernel import (
    IN_K,
    IN_K_SD,
    IN_MAP,
    IN_PREV,
    IN_REF,
    IN_T,
    IN_T_LAG,
    IN_T_SD,
    IN_TAU,
    IN_TAU_SD,
    OUT_CLAMPED,
    OUT_RATE,
    OUT_U_A,
    OUT_X_E,
)

# recorded float columns (rec) and integer columns (rec_i)
(R_MAP, R_MAP_TRUE, R_K, R_T, R_TAU, R_K_EST, R_T_EST, R_TAU_EST, R_K_SD, R_T_SD, R_TAU_SD,
 R_INFUSION, R_U_A, R_X_E) = range(14)
N_REC = 14
RI_MODE, RI_SATURATED, RI_CLAMPED, RI_ALARMS = range(4)
N_REC_I = 4
# the oracle's scheduling error (OracleErrorSpec)
O_K_SCALE, O_T_SCALE, O_TAU_SCALE, O_TAU_BIAS = range(4)


def _entries(fp: str) -> tuple[Any, Any]:
    """The compiled phases, keyed by the kernels' sources (scenarios.engine.batch.jit)."""

    @njit(cache=True)
    def phase_a(k: int, t_s: float, d_o: float, reference: float, oracle: np.ndarray,
                pf: np.ndarray, pc: np.ndarray, z: np.ndarray, use_estimator: bool,
                ez: np.ndarray, eP: np.ndarray, ew: np.ndarray, ebuf: np.ndarray,
                esf: np.ndarray, esi: np.ndarray, eout: np.ndarray, ecf: np.ndarray,
                eci: np.ndarray, ef: np.ndarray, eidx: np.ndarray, evar: np.ndarray,
                egrid: np.ndarray, ews: np.ndarray, ss: np.ndarray, si: np.ndarray,
                cfg: np.ndarray, delivered_prev: np.ndarray, inp: np.ndarray,
                action: np.ndarray, hold_rate: np.ndarray, act_mode: np.ndarray,
                alarms: np.ndarray, run: np.ndarray, resync: np.ndarray,
                resync_rate: np.ndarray, out: np.ndarray, t_rec: np.ndarray, rec: np.ndarray
                ) -> tuple[int, int]:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return 0, 0
        n_run = n_resync = 0
        for i in range(pf.shape[0]):
            t, y, y_true, K, T, tau = pk.measure(pf[i], pc[i], d_o, z[i, k])
            if i == 0:
                t_rec[k] = t
            # oracle_scheduling (the true values, distorted by the scenario's oracle_error)
            Kh, Th = K * oracle[O_K_SCALE], T * oracle[O_T_SCALE]
            tauh = tau * oracle[O_TAU_SCALE] + oracle[O_TAU_BIAS]
            tauh = 0.0 if 0.0 > tauh else tauh  # max(., 0.0)
            Ksd = Tsd = tausd = 0.0
            if use_estimator:
                rate = delivered_prev[i] if k > 0 else math.nan
                est.update(ez[i], eP[i], ew[i], ebuf[i], esf[i], esi[i], ecf, eci, ef, eidx,
                           evar, egrid, ews, eout[i], y, rate, t_s)
                o = eout[i]
                Kh, Th, tauh = o[est.O_K], o[est.O_T], o[est.O_TAU]
                Ksd, Tsd, tausd = o[est.O_K_SD], o[est.O_T_SD], o[est.O_TAU_SD]
            rec[R_MAP, i, k], rec[R_MAP_TRUE, i, k] = y, y_true
            rec[R_K, i, k], rec[R_T, i, k], rec[R_TAU, i, k] = K, T, tau
            rec[R_K_EST, i, k], rec[R_T_EST, i, k], rec[R_TAU_EST, i, k] = Kh, Th, tauh
            rec[R_K_SD, i, k], rec[R_T_SD, i, k], rec[R_TAU_SD, i, k] = Ksd, Tsd, tausd
            act, rate_out, mode, bits = sk.supervise(ss[i], si[i], cfg, t_s, y, reference, t_s)
            action[i], hold_rate[i], act_mode[i], alarms[i] = act, rate_out, mode, bits
            run[i] = act != sk.ACT_HOLD
            resync[i] = act == sk.ACT_RESYNC_RUN
            if run[i]:
                n_run += 1
                inp[IN_T, i], inp[IN_MAP, i], inp[IN_REF, i] = t_s, y, reference
                inp[IN_K, i], inp[IN_T_LAG, i], inp[IN_TAU, i] = Kh, Th, tauh
                inp[IN_K_SD, i], inp[IN_T_SD, i], inp[IN_TAU_SD, i] = Ksd, Tsd, tausd
                inp[IN_PREV, i] = ss[i, sk.S_RUNNER_RATE]
                out[OUT_RATE, i] = out[OUT_U_A, i] = out[OUT_X_E, i] = math.nan  # LawOutput
                out[OUT_CLAMPED, i] = 0.0  # defaults
            if resync[i]:
                n_resync += 1
                resync_rate[i] = ss[i, sk.S_RATE]
        return n_run, n_resync

    @njit(cache=True)
    def phase_b(k: int, duration: float, scale_next: float, pf: np.ndarray, pc: np.ndarray,
                ht: np.ndarray, hr: np.ndarray, hi: np.ndarray, ss: np.ndarray,
                cfg: np.ndarray, out: np.ndarray, law_x_e: np.ndarray, action: np.ndarray,
                hold_rate: np.ndarray, act_mode: np.ndarray, alarms: np.ndarray,
                delivered_prev: np.ndarray, rec: np.ndarray, rec_i: np.ndarray) -> None:
        if len(fp) == 0:  # never: ties the cached code to the sources
            return
        for i in range(pf.shape[0]):
            bits = alarms[i]
            if action[i] != sk.ACT_HOLD:
                clamped = out[OUT_CLAMPED, i] != 0.0
                rate, saturated, more = sk.after_law(ss[i], cfg, out[OUT_RATE, i], clamped)
                bits |= more
                rec[R_U_A, i, k], rec[R_X_E, i, k] = out[OUT_U_A, i], out[OUT_X_E, i]
                rec_i[RI_SATURATED, i, k] = 1 if saturated else 0
                rec_i[RI_CLAMPED, i, k] = 1 if clamped else 0
            else:
                rate = hold_rate[i]
                rec[R_U_A, i, k], rec[R_X_E, i, k] = math.nan, law_x_e[i]
                rec_i[RI_SATURATED, i, k] = rec_i[RI_CLAMPED, i, k] = 0
            rec[R_INFUSION, i, k] = rate
            rec_i[RI_MODE, i, k], rec_i[RI_ALARMS, i, k] = act_mode[i], bits
            delivered_prev[i] = rate
            pk.advance(pf[i], pc[i], ht[i], hr[i], hi[i], rate, duration, scale_next)

    return phase_a, phase_b


phase_a, phase_b = _entries(FINGERPRINT)
