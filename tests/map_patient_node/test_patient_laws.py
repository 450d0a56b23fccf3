"""Parameter laws (24a-c) on: the patient against an independent solve_ivp solution.

The reference integrates the hybrid system directly, written independently of the patient's
realisation: states x, K, int u dt, and the tau law (24c) as the third-order ODE in
(tau, tau', tau''), with the impulse b_t1 u' of a pump step applied as the jump
a_t2 * delta(tau'') = b_t1 * delta(u). The delayed input u(t - tau(t)) is read from the known
pump profile; solve_ivp stops at every pump step and at every crossing of t - tau(t) with a
step time (terminal events), so the right-hand side is smooth on every integrated piece.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from map_patient_node.coefficients import PatientCoefficients
from map_patient_node.patient import Patient, PatientConfig

RTOL = ATOL = 1e-11


def reference(cfg: PatientConfig, steps: list[tuple[float, float]], t_end: float,
              t_out: list[float], max_step_s: float = math.inf
              ) -> dict[float, tuple[float, float, float, float]]:
    """Independent solution of (22), (24a-c); returns {t: (x, K, T, tau_true)} at ``t_out``.

    ``max_step_s`` bounds the solver step so that a brief double crossing of t - tau(t) with a
    breakpoint (possible when tau' > 1) cannot hide inside one step.
    """
    c = cfg.coefficients
    scale = 1.0 / 3600.0 if cfg.tau_law_rate_unit == "ml_per_s" else 1.0
    tau_max = math.inf if cfg.tau_max_s is None else cfg.tau_max_s
    step_t = [t for t, _ in steps]
    step_u = [u for _, u in steps]

    def tau_true(tau: float) -> float:
        return min(max(cfg.delay_scale * tau, 0.0), tau_max)

    def T_of(i_u: float) -> float:
        return min(max(cfg.T0_s + c.b_T_h_per_ml * i_u, cfg.T_min_s), cfg.T_max_s)

    y = np.zeros(6)  # x, K, int u dt [ml s/h], tau, tau', tau''
    y[1] = c.k0_mmhg_h_per_ml
    t = 0.0
    pump_i = -1      # index of the pump step in force (u = 0 before the first)
    delayed_i = -1   # index of the step the delayed input u(t - tau) is in
    out: dict[float, tuple[float, float, float, float]] = {}
    pending = sorted(t_out)

    def record(tt: float, yy: np.ndarray) -> None:
        out[tt] = (float(yy[0]), float(yy[1]), T_of(float(yy[2])), tau_true(float(yy[3])))

    while t < t_end:
        # apply pump steps due now (the u' impulse of (24c) is the jump in tau'')
        while pump_i + 1 < len(steps) and step_t[pump_i + 1] <= t + 1e-12:
            u_old = step_u[pump_i] if pump_i >= 0 else 0.0
            pump_i += 1
            y[5] += c.b_tau1_s * (step_u[pump_i] - u_old) * scale / c.a_tau2_s2
        u = step_u[pump_i] if pump_i >= 0 else 0.0
        v = step_u[delayed_i] if delayed_i >= 0 else 0.0
        t_next = step_t[pump_i + 1] if pump_i + 1 < len(steps) else t_end
        t_next = min(t_next, t_end)

        def rhs(_t: float, s: np.ndarray, u: float = u, v: float = v) -> list[float]:
            x, K, i_u, _tau, d1, d2 = s
            return [(-x + K * v) / T_of(i_u),
                    (c.k0_mmhg_h_per_ml * math.exp(-c.k1_h_per_ml * u) - K) / c.a_k_s,
                    u,
                    d1,
                    d2,
                    (u * scale - c.a_tau1_s * d2 - d1) / c.a_tau2_s2]

        events = []
        if delayed_i + 1 < len(steps):
            up = step_t[delayed_i + 1]

            def cross_up(tt: float, s: np.ndarray, up: float = up) -> float:
                return tt - tau_true(s[3]) - up

            cross_up.terminal = True  # type: ignore[attr-defined]
            cross_up.direction = 1  # type: ignore[attr-defined]
            events.append(cross_up)
        if delayed_i >= 0:  # t - tau(t) may move backwards when tau' > 1 (ml/h option)
            down = step_t[delayed_i]

            def cross_down(tt: float, s: np.ndarray, down: float = down) -> float:
                return tt - tau_true(s[3]) - down

            cross_down.terminal = True  # type: ignore[attr-defined]
            cross_down.direction = -1  # type: ignore[attr-defined]
            events.append(cross_down)
        sol = solve_ivp(rhs, (t, t_next), y, method="DOP853", rtol=RTOL, atol=ATOL,
                        events=events, dense_output=True,
                        max_step=max_step_s)
        assert sol.success
        t_stop = float(sol.t[-1])
        while pending and pending[0] <= t_stop + 1e-12:
            tt = pending.pop(0)
            record(tt, sol.sol(min(tt, t_stop)))
        y = sol.y[:, -1].copy()
        if sol.status == 1:  # crossing: the delayed input moves to the next/previous step
            fired = [k for k, te in enumerate(sol.t_events) if len(te)]
            assert len(fired) == 1
            up_fired = events[fired[0]].direction == 1  # type: ignore[attr-defined]
            delayed_i += 1 if up_fired else -1
        t = t_stop
    return out


def run_patient(cfg: PatientConfig, steps: list[tuple[float, float]], t_out: list[float]
                ) -> dict[float, tuple[float, float, float, float]]:
    """Drive the patient through ``steps``, stopping at every output time."""
    p = Patient(cfg)
    rates = dict(steps)
    grid = sorted({0.0, *t_out, *rates})
    rate = 0.0
    out = {}
    for t_a, t_b in zip(grid[:-1], grid[1:], strict=True):
        rate = rates.get(t_a, rate)
        p.advance(rate, t_b - t_a)
        rho = p.scheduling()
        out[t_b] = (p.x_mmhg, rho.K_mmhg_h_per_ml, rho.T_s, rho.tau_s)
    return out


PROFILE = [(0.0, 60.0), (37.3, 120.0), (95.55, 0.0), (160.2, 80.0), (300.0, 30.0),
           (420.7, 100.0), (610.0, 10.0)]


@pytest.mark.parametrize(("cfg", "tol_mmhg", "ref_max_step_s"), [
    # achieved max |x - x_ref| over the 1 s grid [mmHg] is in the comment
    (PatientConfig(), 2e-6, math.inf),  # 7.2e-7
    (PatientConfig(coefficients=PatientCoefficients(520.0, 0.95, 0.0065, 2.9e-4, 6.0, 14.0,
                                                    115.0), T0_s=0.0), 1e-5, math.inf),  # 3.3e-6
    # 8.5e-6; tau' > 1 (t - tau(t) reverses) and tau saturates at 70 s
    (PatientConfig(delay_scale=40.0), 3e-5, 0.05),
    (PatientConfig(delay_scale=0.5, max_substep_s=0.1), 1e-6, math.inf),  # 1.1e-7
    (PatientConfig(tau_law_rate_unit="ml_per_h"), 1e-5, 0.05),  # 3.0e-6; t - tau(t) reverses
], ids=["nominal", "extreme", "saturating", "half_delay", "ml_per_h"])
@pytest.mark.slow
def test_laws_match_solve_ivp(cfg: PatientConfig, tol_mmhg: float,
                              ref_max_step_s: float) -> None:
    """x to the stated tolerance, K, T to 1e-7 and tau to 1e-6 relative, over a 900 s profile.

    The patient's error is O(max_substep_s^2) (K, T at piece midpoints); the reference's own
    error (rtol = atol = 1e-11) is below 1e-8 mmHg.
    """
    t_out = [float(t) for t in np.arange(1.0, 900.0 + 1e-9, 1.0)]
    ref = reference(cfg, PROFILE, 900.0, t_out, max_step_s=ref_max_step_s)
    got = run_patient(cfg, PROFILE, t_out)
    err_x = max(abs(got[t][0] - ref[t][0]) for t in t_out)
    assert err_x < tol_mmhg
    for t in t_out:
        assert got[t][1] == pytest.approx(ref[t][1], rel=1e-7)
        assert got[t][2] == pytest.approx(ref[t][2], rel=1e-7)
        assert got[t][3] == pytest.approx(ref[t][3], rel=1e-6, abs=1e-7)
    assert max(abs(r[0]) for r in ref.values()) > 5.0  # the profile moves the MAP


@pytest.mark.parametrize(("delay_scale", "tol_mmhg", "ref_max_step_s"), [
    (2.0, 1e-5, math.inf),  # achieved 1.8e-6 mmHg
    pytest.param(20.0, 2e-4, 0.02, marks=pytest.mark.slow),  # 8.8e-5: tau' up to ~6
])
def test_laws_match_solve_ivp_one_second_steps(delay_scale: float, tol_mmhg: float,
                                               ref_max_step_s: float) -> None:
    """Closed-loop-like profile, a new rate every second for 240 s."""
    rng = np.random.default_rng(11)
    steps = [(float(k), float(r)) for k, r in enumerate(rng.uniform(0.0, 120.0, 240))]
    cfg = PatientConfig(delay_scale=delay_scale)
    t_out = [float(t) for t in range(1, 241)]
    ref = reference(cfg, steps, 240.0, t_out, max_step_s=ref_max_step_s)
    got = run_patient(cfg, steps, t_out)
    assert max(abs(got[t][0] - ref[t][0]) for t in t_out) < tol_mmhg
    assert max(abs(got[t][3] - ref[t][3]) for t in t_out) < 1e-7
