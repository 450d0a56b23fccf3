"""The scheduling estimator against independent facts and against the numpy reference.

Facts: with constant true parameters and noise-free data (a closed-form first-order lag plus
delay, parameter laws off) it converges to them, and the delay posterior concentrates at the
true delay after an informative rate step; rejected samples do not update the filter; it is
deterministic bit for bit, after a reset too; projections onto the box are flagged; the compiled
kernel is loaded from numba's cache by a second process. Reference: the numba kernel reproduces
the independent numpy transcription (``reference.py``) step by step on recorded runs.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from map_interfaces.estimation import EstimatorConfig
from map_interfaces.scenario import load_scenario
from map_interfaces.values import SchedulingEstimate
from scenarios.engine.closed_loop import simulate
from scenarios.studies.cohort import patient_scenario
from scheduling_estimator.estimator import SchedulingEstimator
from tests.scheduling_estimator.reference import ReferenceEstimator, copy_state

#: No parameter laws: the plant's K, T, tau are constant (the estimator's drift priors off).
CONSTANT = EstimatorConfig(T_rise_s_per_ml=0.0, K_rate_sensitivity_h_per_ml=0.0,
                           delay_rise_s_per_ml=0.0, delay_diffusion_s2_per_s=0.05)
#: The natural size of each float of an estimate (for agreement relative to it).
SCALE = {"t_s": 1.0, "K_mmhg_h_per_ml": 1.0, "T_s": 100.0, "tau_s": 70.0,
         "K_sd_mmhg_h_per_ml": 1.0, "T_sd_s": 100.0, "tau_sd_s": 70.0,
         "K_T_cov_mmhg_h_per_ml_s": 100.0, "bias_mmhg": 10.0, "bias_sd_mmhg": 10.0,
         "excitation": 1.0, "disturbance_probability": 1.0}


def plant_series(K: float, T: float, tau: int, n: int = 3000, noise: float = 0.0,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form ZOH response of K e^{-tau s} / (T s + 1) (integer delay [s]) to a rate program
    with steps and a ramp, MAP_b = 70 mmHg; returns (map_mmhg, rate_ml_per_h) per 1 s period."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    u = np.where(t < 100, 0.0, 20.0) + np.where(t >= 900, 15.0, 0.0) - np.where(t >= 1800, 10.0, 0.0)
    u = u + np.where((t >= 2200) & (t < 2500), (t - 2200) * 0.05, 0.0)
    a = math.exp(-1.0 / T)
    x = np.zeros(n)
    for k in range(1, n):
        uk = u[k - 1 - tau] if k - 1 - tau >= 0 else 0.0
        x[k] = a * x[k - 1] + K * (1.0 - a) * uk
    return 70.0 + x + noise * rng.standard_normal(n), u


def run_series(est: SchedulingEstimator, y: np.ndarray, u: np.ndarray) -> list[SchedulingEstimate]:
    out, last = [], None
    for k in range(y.size):
        out.append(est.update(float(k), float(y[k]), last))
        last = float(u[k])
    return out


def recorded_run(scenario: str, controller: str, patient: int = 3,
                 seed: int = 3000) -> tuple[list[float], list[float], list[float]]:
    """(MAP, stamp, delivered rate) of a cohort patient's in-process run (the oracle schedules)."""
    res = simulate(patient_scenario(load_scenario(scenario), patient, seed), controller)
    assert res.complete
    return ([r.map_mmhg for r in res.records], [r.map_stamp_s for r in res.records],
            [r.delivered_ml_per_h for r in res.records])


def assert_same_estimate(a: SchedulingEstimate, b: SchedulingEstimate, rtol: float, k: int) -> None:
    for name, va, vb in zip(a._fields, a, b, strict=True):
        if isinstance(va, float):
            assert abs(va - vb) <= rtol * max(SCALE[name], abs(vb)), (k, name, va, vb)
        else:
            assert va == vb, (k, name, va, vb)


@pytest.mark.parametrize("K,T,tau", [(0.3, 150.0, 5), (0.7, 250.0, 30), (0.15, 350.0, 55)])
def test_converges_to_constant_true_parameters(K: float, T: float, tau: int) -> None:
    y, u = plant_series(K, T, tau)
    est = SchedulingEstimator(CONSTANT)
    tail = run_series(est, y, u)[1500:]
    assert np.median([abs(e.K_mmhg_h_per_ml - K) / K for e in tail]) < 0.005
    assert np.median([abs(e.T_s - T) / T for e in tail]) < 0.01
    assert np.median([abs(e.tau_s - tau) for e in tail]) < 0.5
    # the +-2 sd band holds the truth
    assert all(abs(e.K_mmhg_h_per_ml - K) <= 2 * e.K_sd_mmhg_h_per_ml for e in tail[-100:])


@pytest.mark.parametrize("tau", [5, 30, 55])
def test_delay_posterior_concentrates_at_the_true_delay(tau: int) -> None:
    """After the 15 ml/h step at 900 s has come through the delay, the posterior mass within one
    grid step of the true delay exceeds 0.9 and its mode is the true delay."""
    y, u = plant_series(0.5, 200.0, tau)
    est = SchedulingEstimator(CONSTANT)
    best = 0.0
    last = None
    for k in range(y.size):
        est.update(float(k), float(y[k]), last)
        last = float(u[k])
        if 900 + tau < k <= 900 + tau + 100:
            w, grid = est.delay_probabilities, est.delay_grid_s
            near = float(w[np.abs(grid - tau) <= CONSTANT.delay_step_s + 1e-9].sum())
            if near > best:
                best, mode = near, float(grid[np.argmax(w)])
    assert best > 0.9 and mode == tau, (best, mode)


def test_rejected_samples_do_not_update_the_filter() -> None:
    """A rejected sample (non-finite, implausible, stale, gated spike) leaves the filter as the
    prediction alone leaves it: the same state whatever the reason, and the delay posterior
    unchanged (step 305 is not a mixing step). The noise estimate is unchanged too, except for
    the gated spike: the gate is judged against the noise level, which has seen the sample
    (clipped at 25 times the variance, so a real rise of the noise shows within seconds)."""
    y, u = plant_series(0.5, 200.0, 20, n=400, noise=0.02, seed=1)
    states = {}
    for reason, value, stamp in (("non_finite", math.nan, 305.0), ("implausible", 500.0, 305.0),
                                 ("stale", float(y[305]), 304.0),
                                 ("gated", float(y[305]) + 80.0, 305.0)):
        est = SchedulingEstimator()
        run_series(est, y[:305], u[:305])
        before = est.filter_state()
        e = est.update(305.0, value, float(u[304]), stamp)
        assert not e.accepted and e.rejection == reason
        after = est.filter_state()
        np.testing.assert_array_equal(after["w"], before["w"])
        if reason != "gated":
            assert after["scalars"][8] == before["scalars"][8]  # kernel.S_R: noise variance
        states[reason] = (after["z"], after["P"])
    first = states["non_finite"]
    for z, P in states.values():
        np.testing.assert_array_equal(z, first[0])
        np.testing.assert_array_equal(P, first[1])
    accepted = SchedulingEstimator()
    run_series(accepted, y[:306], u[:306])
    assert not np.array_equal(accepted.filter_state()["z"], first[0])


def test_frozen_monitor_is_rejected_after_the_configured_repeats() -> None:
    y, u = plant_series(0.5, 200.0, 20, n=400, noise=0.02, seed=1)
    est = SchedulingEstimator()
    run_series(est, y[:300], u[:300])
    reasons = [est.update(float(k), float(y[299]), float(u[k - 1])).rejection
               for k in range(300, 310)]
    n = est.config.frozen_samples
    assert reasons[:n - 1] == [""] * (n - 1) and set(reasons[n - 1:]) == {"frozen"}


def test_deterministic_and_resettable() -> None:
    y, u = plant_series(0.4, 200.0, 20, n=1500, noise=0.03, seed=1)
    est = SchedulingEstimator()
    a = run_series(est, y, u)
    b = run_series(SchedulingEstimator(), y, u)
    est.reset()
    c = run_series(est, y, u)
    assert a == b == c  # NamedTuples of floats: bit for bit


def test_projection_onto_the_box_is_flagged() -> None:
    y, u = plant_series(1.6, 200.0, 10, n=1500)  # K far above the box
    last = run_series(SchedulingEstimator(), y, u)[-1]
    assert last.K_mmhg_h_per_ml == EstimatorConfig().K_box_mmhg_h_per_ml[1]
    assert last.K_clamped and last.clamped and not last.T_clamped and not last.tau_clamped


def test_prior_before_the_infusion() -> None:
    est = SchedulingEstimator()
    for k in range(100):
        e = est.update(float(k), 70.0, 0.0)
    c = est.config
    assert e.tau_s < 0.1 and not e.infusion_started
    assert abs(e.T_s - c.prior_T_s) < 1e-6 and abs(e.K_mmhg_h_per_ml - c.prior_K_mmhg_h_per_ml) < 1e-6


def _faulty(y: list[float], stamps: list[float]) -> tuple[list[float], list[float]]:
    """The recorded samples with artefacts: NaN, implausible, re-sent (stale), spikes, a frozen
    stretch and a persisting offset (a step of the output)."""
    y, stamps = list(y), list(stamps)
    for k in (400, 401, 1500):
        y[k] = math.nan
    y[402] = 250.0
    for k in range(800, 806):
        y[k], stamps[k] = y[799], stamps[799]
    for k in (1000, 1600):
        y[k] += 80.0
    for k in range(2000, 2012):
        y[k] = y[1999]
    for k in range(2500, len(y)):
        y[k] += 10.0
    return y, stamps


@pytest.mark.parametrize("scenario,controller,faults,rtol", [
    ("paper_disturbance_noise", "pi", False, 1e-12), ("paper_disturbance_noise", "lpv", True, 1e-12),
    ("paper_delay_underestimate", "pi", True, 1e-9), ("paper_tracking", "lpv", False, 1e-9)])
def test_kernel_matches_the_reference_step_by_step(scenario: str, controller: str,
                                                   faults: bool, rtol: float) -> None:
    """Each step from the same state gives the same estimate to ``rtol`` of each quantity's
    scale: 1e-12 on noisy runs (noise variance ~1e-3 mmHg^2); 1e-9 on noise-free ones, where
    the estimated noise sits at its 2e-3 mmHg floor, the bank likelihood is steep and one step
    amplifies a rounding difference in the MAP residual ~1e3-fold. With artefacts every branch
    runs: rejections, the gate, the output step, the disturbance mode."""
    y, stamps, rates = recorded_run(scenario, controller)
    if faults:
        y, stamps = _faulty(y, stamps)
    est, ref = SchedulingEstimator(), ReferenceEstimator()
    seen = set()
    last = None
    for k in range(len(y)):
        copy_state(ref, est)
        a = est.update(float(k), y[k], last, stamps[k])
        b = ref.update(float(k), y[k], last, stamps[k])
        assert_same_estimate(a, b, rtol, k)
        np.testing.assert_allclose(est.delay_probabilities, ref._w, rtol=0, atol=rtol)
        seen.add(a.rejection)
        seen.add("disturbance" if a.disturbance_probability == 1.0 else "")
        last = rates[k]
    if faults:
        assert {"non_finite", "implausible", "stale", "gated", "frozen", "disturbance"} <= seen


def test_kernel_follows_the_reference_over_a_noise_free_run() -> None:
    """Free running on a noise-free run (LPV, paper_tracking). The estimator's noise floor is
    2e-3 mmHg, so its bank posterior is steep: one ulp on one MAP sample moves the reference's
    own tau by ~1e-8 s over the run. The kernel and the reference (different summation orders)
    must stay as close as the reference is to itself under that perturbation, times 10."""
    y, stamps, rates = recorded_run("paper_tracking", "lpv")

    def run(est: SchedulingEstimator | ReferenceEstimator, bump: int = -1) -> list[SchedulingEstimate]:
        out, last = [], None
        for k in range(len(y)):
            v = math.nextafter(y[k], math.inf) if k == bump else y[k]
            out.append(est.update(float(k), v, last, stamps[k]))
            last = rates[k]
        return out

    def worst(a: list[SchedulingEstimate], b: list[SchedulingEstimate]) -> float:
        return max(abs(x - z) / max(SCALE[n], abs(z)) for ea, eb in zip(a, b, strict=True)
                   for n, x, z in zip(ea._fields, ea, eb, strict=True) if isinstance(x, float))

    ref = run(ReferenceEstimator())
    sensitivity = worst(ref, run(ReferenceEstimator(), bump=120))
    difference = worst(run(SchedulingEstimator()), ref)
    assert 0.0 < sensitivity < 1e-7
    assert difference <= 10.0 * sensitivity, (difference, sensitivity)


_CACHE_PROBE = """
from scheduling_estimator import kernel
from scheduling_estimator.estimator import SchedulingEstimator
SchedulingEstimator().update(0.0, 70.0, None)
print(sum(kernel.update.stats.cache_hits.values()), sum(kernel.update.stats.cache_misses.values()))
"""


def test_a_second_process_loads_the_compiled_kernel_from_the_cache() -> None:
    SchedulingEstimator().update(0.0, 70.0, None)  # compiled (or loaded) here
    res = subprocess.run([sys.executable, "-c", _CACHE_PROBE], capture_output=True, text=True,
                         timeout=300, check=True)
    hits, misses = (int(v) for v in res.stdout.split())
    assert hits >= 1 and misses == 0, res.stdout
