"""The batched closed loop: :func:`simulate_batch` steps ``n`` patients of one scenario and one law.

Per control period ``k`` (docs/architecture.md, "One step"), for all patients at once:
:func:`~scenarios.engine.batch.step_kernel.phase_a` (measurement, scheduling values or the
estimator's update, the supervisor's decision), the law's batched ``resync`` for the patients the
supervisor hands back to it, the law's batched ``step`` for those it lets run, and
:func:`~scenarios.engine.batch.step_kernel.phase_b` (pump limits, the row, the patient's step).
The controller is built by :func:`lpv_controller_node.step.build_controller`, exactly as the
per-run engine builds it, and the batched loop reads its settings from that object (supervised
or not, its safety settings, the runner's mode and guard, the law instance).

:class:`BatchSeries` holds the rows: every column of
:class:`~scenarios.engine.closed_loop.StepRecord` per patient and step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.law import LawRunner
from lpv_controller_node.safety import SupervisedController
from lpv_controller_node.step import build_controller
from map_interfaces.scenario import Scenario
from scenarios.engine.batch import patient_kernel as pk
from scenarios.engine.batch import step_kernel as stk
from scenarios.engine.batch import supervisor_kernel as sk
from scenarios.engine.batch.law_kernel import BatchLawInput, BatchLawOutput, batched_law
from scenarios.engine.closed_loop import StepRecord
from scheduling_estimator.estimator import build_estimator

#: float columns of the rows, in the order of the kernels' ``R_*``
FLOAT_COLUMNS = ("map_mmhg", "map_true_mmhg", "K_mmhg_h_per_ml", "T_s", "tau_s",
                 "K_est_mmhg_h_per_ml", "T_est_s", "tau_est_s", "K_sd_mmhg_h_per_ml", "T_sd_s",
                 "tau_sd_s", "infusion_ml_per_h", "u_a_ml_per_h", "x_e_mmhg_s")
_MODE_NAMES = np.array([m.value for m in sk.MODES], dtype=object)


class BatchUnsupported(ValueError):
    """The batched engine cannot run this scenario or law (the reason names the field)."""


def unsupported(scenario: Scenario) -> str | None:
    """Why the batched loop cannot run ``scenario`` (None: it can)."""
    if scenario.faults:
        kinds = sorted({f.kind for f in scenario.faults})
        return f"faults ({', '.join(kinds)}): the batched loop models fault-free runs"
    return pk.unsupported(scenario)


@dataclass
class BatchSeries:
    """The rows of ``n`` patients of one scenario and law (every column of ``StepRecord``).

    ``rec`` (float columns :data:`FLOAT_COLUMNS`) and ``rec_i`` (mode, saturated,
    scheduling_clamped, alarm bits) have shape ``(column, patient, step)``; ``t_s``,
    ``reference_mmhg`` and ``output_disturbance_mmhg`` are common to all patients.
    """

    scenario: Scenario
    controller: str
    t_s: np.ndarray
    reference_mmhg: np.ndarray
    output_disturbance_mmhg: np.ndarray
    rec: np.ndarray
    rec_i: np.ndarray
    scheduling_source: str

    @property
    def n_patients(self) -> int:
        return int(self.rec.shape[1])

    def column(self, name: str) -> np.ndarray:
        """Column ``name`` of every patient, shape ``(patient, step)`` (a view where possible)."""
        if name in FLOAT_COLUMNS:
            return self.rec[FLOAT_COLUMNS.index(name)]
        if name in ("delivered_ml_per_h",):
            return self.rec[FLOAT_COLUMNS.index("infusion_ml_per_h")]  # fault-free: as commanded
        if name == "map_stamp_s":
            return np.broadcast_to(self.t_s, self.rec.shape[1:])
        if name in ("t_s", "reference_mmhg", "output_disturbance_mmhg"):
            return np.broadcast_to(getattr(self, name), self.rec.shape[1:])
        if name == "saturated":
            return self.rec_i[stk.RI_SATURATED]
        if name == "scheduling_clamped":
            return self.rec_i[stk.RI_CLAMPED]
        raise KeyError(name)

    def modes(self, i: int) -> np.ndarray:
        """Patient ``i``'s ``mode`` column (strings)."""
        return _MODE_NAMES[self.rec_i[stk.RI_MODE, i]]

    def alarms(self, i: int) -> list[str]:
        """Patient ``i``'s ``alarms`` column: the kinds raised each step, joined by ``|``."""
        bits = self.rec_i[stk.RI_ALARMS, i]
        out = [""] * bits.size
        for k in np.flatnonzero(bits):
            b = int(bits[k])
            out[k] = "|".join(kind.value for code, kind in sk.ALARM_ORDER if b >> code & 1)
        return out

    def series(self, i: int) -> dict[str, np.ndarray]:
        """Patient ``i``'s numeric columns and ``mode`` (the layout of the cohort's series)."""
        names = ("t_s", "map_true_mmhg", "map_mmhg", "reference_mmhg", "infusion_ml_per_h",
                 "output_disturbance_mmhg", "K_mmhg_h_per_ml", "T_s", "tau_s",
                 "scheduling_clamped", "delivered_ml_per_h", "K_est_mmhg_h_per_ml", "T_est_s",
                 "tau_est_s", "K_sd_mmhg_h_per_ml", "T_sd_s", "tau_sd_s")
        out = {c: np.asarray(self.column(c)[i], dtype=float) for c in names}
        out["mode"] = self.modes(i)
        return out

    def frame(self, i: int) -> pd.DataFrame:
        """Patient ``i``'s rows with the columns of ``StepRecord`` (as ``timeseries.csv``)."""
        data: dict[str, object] = {}
        for c in StepRecord.columns():
            if c == "mode":
                data[c] = self.modes(i)
            elif c == "alarms":
                data[c] = self.alarms(i)
            elif c == "faults":
                data[c] = [""] * self.t_s.size
            elif c == "scheduling_source":
                data[c] = [self.scheduling_source] * self.t_s.size
            elif c in ("saturated", "scheduling_clamped"):
                data[c] = np.asarray(self.column(c)[i], dtype=np.int64)
            else:
                data[c] = np.asarray(self.column(c)[i], dtype=float)
        return pd.DataFrame(data)


def _estimator_state(scenario: Scenario, n: int) -> tuple[bool, list[np.ndarray]]:
    """The scheduling estimator's arrays for ``n`` patients (its reset state, tiled) and its
    constants; dummies when the scenario schedules on the oracle. Read from a real
    :class:`~scheduling_estimator.estimator.SchedulingEstimator`, so they have one source."""
    e = build_estimator(scenario)
    if e is None:
        one = np.zeros((n, 1))
        dummy = [np.zeros((n, 1, 1)), np.zeros((n, 1, 1, 1)), one, one, one,
                 np.zeros((n, 1), dtype=np.int64), one]
        shared = [np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros(1),
                  np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros(1), np.zeros((1, 1))]
        return False, dummy + shared
    state = [e._z, e._P, e._w, e._buf, e._sf, e._si, e._out]
    tiled = [np.repeat(a[np.newaxis], n, axis=0) for a in state]  # copies (writable for n = 1)
    shared = [e._cf, e._ci, e._f, e._idx, e._var_cap, e._grid, e._ws.copy()]
    return True, tiled + shared


def simulate_batch(scenario: Scenario, draws: Sequence[pk.PatientDraw], controller: str, *,
                   gain_grid: GainGrid | None = None,
                   packed: tuple[np.ndarray, ...] | None = None) -> BatchSeries:
    """Run ``scenario`` with the law ``controller`` for the patients ``draws``, all at once.

    ``scenario`` gives everything but the patients (reference, disturbances, noise, oracle error,
    scheduling source, controller settings, duration); ``draws`` the patients (their
    configurations and noise generators, :func:`~scenarios.engine.batch.patient_kernel.cohort_draws`).
    ``packed`` is a :func:`~scenarios.engine.batch.patient_kernel.pack` of ``draws`` to reuse
    across laws (it is copied, not changed). Raises :class:`BatchUnsupported` when the scenario
    or the law has no batched form.
    """
    reason = unsupported(scenario)
    if reason is not None:
        raise BatchUnsupported(f"{scenario.name}: {reason}")
    ctrl = build_controller(scenario, controller, gain_grid)
    if isinstance(ctrl, SupervisedController):
        runner, safety, mode0 = ctrl.law, ctrl.safety, sk.MODE_STOPPED
    else:
        assert isinstance(ctrl, LawRunner)
        runner, safety, mode0 = ctrl, None, sk.MODES.index(ctrl.mode)
    n, n_steps, h = len(draws), scenario.n_steps, scenario.control_period_s
    law = batched_law(controller, runner.law, n)
    if law is None:
        raise BatchUnsupported(f"controller {controller!r}: the law offers no batched step")
    law.reset()
    if packed is None:
        packed = pk.pack(draws, h, n_steps)
    pf, pc, ht, hr, hi, z = (a.copy() for a in packed)
    t_grid = [k * h for k in range(n_steps)]  # the loop's t_s = k h
    ref = np.array([scenario.reference_at(t) for t in t_grid])
    d_o = np.array([scenario.disturbance_at(t) for t in t_grid])
    scale = pk.scale_schedule(draws[0][0], h, n_steps)
    err = scenario.oracle_error
    oracle = np.array([err.K_scale, err.T_scale, err.tau_scale, err.tau_bias_s])
    use_est, est = _estimator_state(scenario, n)
    cfg = sk.config_array(runner.config, safety, runner.guard_non_finite)
    ss, si = np.zeros((n, sk.N_SS)), np.zeros((n, sk.N_SI), dtype=np.int64)
    sk.reset(ss, si, mode0)
    inp, out = BatchLawInput(n, runner.config), BatchLawOutput(n)
    action, act_mode, alarms = (np.zeros(n, dtype=np.int64) for _ in range(3))
    hold_rate, resync_rate, delivered = np.zeros(n), np.zeros(n), np.zeros(n)
    run, resync = np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_)
    t_rec = np.zeros(n_steps)
    rec = np.zeros((stk.N_REC, n, n_steps))
    rec_i = np.zeros((stk.N_REC_I, n, n_steps), dtype=np.int32)
    law_resync = getattr(law, "resync", None)
    no_x_e = np.zeros(n)
    for k in range(n_steps):
        n_run, n_resync = stk.phase_a(k, t_grid[k], d_o[k], ref[k], oracle, pf, pc, z, use_est,
                                      *est, ss, si, cfg, delivered, inp.values, action,
                                      hold_rate, act_mode, alarms, run, resync, resync_rate,
                                      out.values, t_rec, rec)
        if n_resync and callable(law_resync):
            law_resync(resync_rate, inp, resync)
        if n_run:
            law.step(inp, run, out)
        law_x_e = np.asarray(getattr(law, "x_e_mmhg_s", no_x_e), dtype=float)
        stk.phase_b(k, h, scale[k], pf, pc, ht, hr, hi, ss, cfg, out.values, law_x_e, action,
                    hold_rate, act_mode, alarms, delivered, rec, rec_i)
    source = "estimator" if use_est else "oracle"
    return BatchSeries(scenario, controller, t_rec, ref, d_o, rec, rec_i, source)
