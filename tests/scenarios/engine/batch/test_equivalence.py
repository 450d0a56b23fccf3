"""The batched loop equals the per-run engine (issue 22, item 2): every column of every row.

The per-run engine (:func:`scenarios.engine.closed_loop.simulate`) is the reference. The batched
kernels mirror its arithmetic operation by operation, so the rows are compared bit for bit
(floats with NaN equal to NaN), which implies the 1e-9 relative equality of every metric computed
from them. A small sample (a few patients, shortened runs) keeps the fast tier cheap;
``python benchmarks/trial.py --check`` holds it on the full sample.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from lpv_controller_node.registry import BUILTIN
from map_interfaces.scenario import Scenario, load_scenario, parse_scenario
from scenarios.engine.batch import patient_kernel as pk
from scenarios.engine.batch.loop import BatchUnsupported, simulate_batch
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.studies.cohort import patient_scenario

PAPER = ("paper_tracking", "paper_disturbance_noise", "paper_delay_underestimate")
#: every test here compiles the batched kernels (about a minute per process on a fresh clone)
#: On one xdist worker with the other tests of the batched kernels: their numba kernels compile
#: once (~30 s of CPU on a fresh clone), not once per worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("batch_kernels")]

LAWS = tuple(BUILTIN)  # every built-in law
#: a user law with a batched step (numpy): the protocol, resync included
USER_BATCHED = f"{Path(__file__).resolve().parents[4] / 'examples' / 'batched_law.py'}:BatchedMinimalPI"
SEED = 5


def _differences(base: Scenario, law: str, indices: list[int]) -> list[str]:
    """Columns where the batched rows differ from the per-run rows (empty: all equal)."""
    batch = simulate_batch(base, pk.cohort_draws(base, SEED, indices), law)
    bad = []
    for j, i in enumerate(indices):
        records = simulate(patient_scenario(base, i, SEED), law).records
        frame = batch.frame(j)
        for c in StepRecord.columns():
            want = [getattr(r, c) for r in records]
            got = frame[c].tolist()
            if isinstance(want[0], float):
                same = np.array_equal(np.asarray(want), np.asarray(got, dtype=float),
                                      equal_nan=True)
            else:
                same = want == got
            if not same:
                bad.append(f"patient {i} {law} {c}")
    return bad


@pytest.mark.parametrize("source", ["oracle", "estimator"])
@pytest.mark.parametrize("name", PAPER)
def test_batched_rows_equal_the_per_run_engine(name: str, source: str) -> None:
    base = load_scenario(name).with_overrides(duration_s=240.0, scheduling={"source": source})
    bad = [d for law in LAWS for d in _differences(base, law, [0, 3])]
    assert bad == []


@pytest.mark.parametrize("source", ["oracle", "estimator"])
def test_a_batch_of_one_patient(source: str) -> None:
    """One patient: the tiled state arrays are still the batch's own (writable) copies."""
    base = load_scenario("paper_disturbance_noise").with_overrides(
        duration_s=120.0, scheduling={"source": source})
    assert [d for law in ("pi", "lpv-imc") for d in _differences(base, law, [4])] == []


def _stressed(source: str = "oracle") -> Scenario:
    """paper_tracking with heavy noise and tight safety settings: spikes, implausible samples,
    stale data, fallback (hold, then the safe rate) and recovery with the laws' resync."""
    data = load_scenario("paper_tracking").model_dump()
    data.update(duration_s=300.0, noise={"intensity_mmhg2_s": 40.0},
                scheduling={"source": source})
    data["controller"]["safety"].update(stale_after_s=2.5, recovery_samples=4, hold_time_s=15.0,
                                        plausible_max_mmhg=90.0, spike_confirm_samples=2)
    return parse_scenario(data)


@pytest.mark.parametrize("source", ["oracle", "estimator"])
def test_the_supervisors_decisions_are_the_per_run_ones(source: str) -> None:
    base = _stressed(source)
    seen: Counter[str] = Counter()
    for law in ("pi", "smith-pi"):  # the reference runs must exercise the supervisor's paths
        for i in (1, 2):
            for rec in simulate(patient_scenario(base, i, SEED), law).records:
                seen.update(a for a in rec.alarms.split("|") if a)
    assert {"spike", "implausible_measurement", "stale_measurement", "recovered",
            "fallback_safe_rate"} <= set(seen)
    bad = [d for law in (*LAWS, USER_BATCHED) for d in _differences(base, law, [1, 2])]
    assert bad == []


def test_a_slew_limit_and_no_anti_windup_are_mirrored() -> None:
    data = load_scenario("paper_disturbance_noise").model_dump()
    data["duration_s"] = 300.0
    data["controller"].update(anti_windup=False, limits={"max_rate_ml_per_h": 60.0,
                                                         "max_slew_ml_per_h_per_s": 3.0})
    base = parse_scenario(data)
    assert [d for law in LAWS for d in _differences(base, law, [0, 1])] == []


def test_out_of_box_scheduling_is_clamped_as_the_laws_clamp_it() -> None:
    """An oracle error that puts K, T and tau outside every law's box: the clamp, its flag and
    the nominal fallbacks of the kernels are the laws' own."""
    base = load_scenario("paper_tracking").with_overrides(
        duration_s=240.0, oracle_error={"K_scale": 4.0, "T_scale": 0.3, "tau_bias_s": 60.0})
    for law in ("lpv-2dof", "lpv-imc"):  # the reference runs must clamp
        assert all(r.scheduling_clamped for r in simulate(patient_scenario(base, 0, SEED),
                                                          law).records)
    assert [d for law in LAWS for d in _differences(base, law, [0, 1])] == []


def test_a_delay_jump_is_mirrored() -> None:
    base = load_scenario("delay_jump").with_overrides(duration_s=600.0)
    data = base.model_dump()
    data["patient"]["delay_scale_changes"] = [{"t_s": 200.0, "delay_scale": 2.0}]
    assert _differences(parse_scenario(data), "lpv-2dof", [0, 1]) == []


def test_lpv_2dof_prunes_its_stored_samples_as_the_law_does() -> None:
    """Past 4096 samples the law drops its oldest reference-model samples; so does the kernel."""
    base = load_scenario("paper_tracking").with_overrides(duration_s=4400.0)
    assert _differences(base, "lpv-2dof", [2]) == []


def test_faults_and_frozen_parameters_are_refused_with_the_field() -> None:
    spike = load_scenario("spike")
    with pytest.raises(BatchUnsupported, match="faults"):
        simulate_batch(spike, pk.scenario_draws([spike]), "pi")
    frozen = load_scenario("open_loop_step")
    if frozen.patient.constant_parameters is None:
        data = frozen.model_dump()
        data["patient"]["constant_parameters"] = {"K_mmhg_h_per_ml": 0.5, "T_s": 200.0,
                                                  "tau_s": 30.0}
        frozen = parse_scenario(data)
    with pytest.raises(BatchUnsupported, match="constant_parameters"):
        simulate_batch(frozen, pk.scenario_draws([frozen]), "pi")


def test_a_law_without_a_batched_step_is_refused() -> None:
    base = load_scenario("paper_tracking").with_overrides(duration_s=10.0)
    with pytest.raises(BatchUnsupported, match="no batched step"):
        simulate_batch(base, pk.scenario_draws([base]), "tests.fixtures.laws:ConstantRate")
