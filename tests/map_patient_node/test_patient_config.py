"""Configuration validation, Table I draws and cohort reproducibility."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from map_interfaces.errors import PatientConfigError
from map_interfaces.paper import TABLE_I_RANGES
from map_patient_node.coefficients import (
    PatientCoefficients,
    draw_cohort,
    patient_rngs,
    seed_sequence_rngs,
)
from map_patient_node.patient import ConstantParameters, PatientConfig

NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
NOT_A_NUMBER = st.sampled_from(["1.0", None, True, [1.0]])

# field -> strategy of invalid values
INVALID_CONFIG = {
    "baseline_map_mmhg": NON_FINITE | NOT_A_NUMBER,
    "T0_s": NON_FINITE | NOT_A_NUMBER | st.floats(max_value=-1e-9, allow_nan=False),
    "T_min_s": NON_FINITE | NOT_A_NUMBER | st.floats(max_value=0.0, allow_nan=False),
    "T_max_s": NON_FINITE | NOT_A_NUMBER | st.floats(max_value=100.0, allow_nan=False),
    "tau_max_s": NON_FINITE | st.floats(max_value=0.0, allow_nan=False),
    "delay_scale": NON_FINITE | NOT_A_NUMBER | st.floats(max_value=-1e-9, allow_nan=False),
    "noise_intensity_mmhg2_s": NON_FINITE | st.floats(max_value=-1e-9, allow_nan=False),
    "max_substep_s": NON_FINITE | NOT_A_NUMBER | st.floats(max_value=0.0, allow_nan=False),
    "tau_law_rate_unit": st.text().filter(lambda s: s not in ("ml_per_s", "ml_per_h")),
    "coefficients": NOT_A_NUMBER,
    "constant_parameters": st.just((0.5, 150.0, 30.0)),
}


@given(st.sampled_from(sorted(INVALID_CONFIG)).flatmap(
    lambda f: st.tuples(st.just(f), INVALID_CONFIG[f])))
def test_invalid_config_names_field(case: tuple[str, object]) -> None:
    name, value = case
    with pytest.raises(PatientConfigError, match=name):
        PatientConfig(**{name: value})  # type: ignore[arg-type]


@given(st.sampled_from([f.name for f in dataclasses.fields(PatientCoefficients)]),
       NON_FINITE | NOT_A_NUMBER | st.floats(max_value=-1e-9, allow_nan=False))
def test_invalid_coefficient_names_field(name: str, value: object) -> None:
    with pytest.raises(PatientConfigError, match=name):
        dataclasses.replace(PatientCoefficients.nominal(), **{name: value})


@given(st.floats(min_value=0.1, max_value=1000.0), st.floats(min_value=1e-3, max_value=1.0))
def test_valid_config_accepted(T_min: float, substep: float) -> None:
    cfg = PatientConfig(T_min_s=T_min, T_max_s=T_min + 1.0, max_substep_s=substep)
    assert cfg.T_min_s < cfg.T_max_s


def test_constant_parameters_validated() -> None:
    with pytest.raises(PatientConfigError, match="T_s"):
        ConstantParameters(0.5, 0.0, 10.0)
    with pytest.raises(PatientConfigError, match="tau_s"):
        ConstantParameters(0.5, 100.0, -1.0)
    with pytest.raises(PatientConfigError, match="K_mmhg_h_per_ml"):
        ConstantParameters(math.nan, 100.0, 1.0)


def test_nominal_is_table_midpoints() -> None:
    assert dataclasses.astuple(PatientCoefficients.nominal()) == pytest.approx(
        (550.0, 0.55, 0.0045, 2e-4, 10.0, 10.0, 100.0), rel=1e-12)
    assert PatientConfig().coefficients == PatientCoefficients.nominal()


def test_draw_order_and_ranges() -> None:
    """draw() makes seven uniform draws in field order, each inside its Table I range."""
    c = PatientCoefficients.draw(np.random.default_rng(42))
    rng = np.random.default_rng(42)
    manual = [rng.uniform(lo, hi) for lo, hi in TABLE_I_RANGES.values()]
    assert dataclasses.astuple(c) == tuple(manual)
    assert [f.name for f in dataclasses.fields(c)] == list(TABLE_I_RANGES)


def test_cohort_reproducible_prefix_stable_in_range() -> None:
    big = draw_cohort(200, seed=7)
    assert [c for c, _ in draw_cohort(200, seed=7)] == [c for c, _ in big]
    assert [c for c, _ in draw_cohort(5, seed=7)] == [c for c, _ in big[:5]]
    assert [c for c, _ in draw_cohort(5, seed=8)] != [c for c, _ in big[:5]]
    assert len({c for c, _ in big}) == 200
    for c, _ in big:
        for name, (lo, hi) in TABLE_I_RANGES.items():
            assert lo <= getattr(c, name) <= hi
    # the draws cover the range (some k0 above the design box, as DESIGN.md expects)
    assert max(c.k0_mmhg_h_per_ml for c, _ in big) > 0.9


def test_cohort_seed_sequences_give_coefficients_and_noise() -> None:
    """Child i's first stream reproduces its coefficients; the noise stream is distinct."""
    (coef, ss), = draw_cohort(1, seed=3)
    coef_rng, noise_rng = seed_sequence_rngs(ss)
    assert PatientCoefficients.draw(coef_rng) == coef
    again_coef, again_noise = seed_sequence_rngs(ss)  # ss is not mutated
    assert PatientCoefficients.draw(again_coef) == coef
    assert noise_rng.standard_normal() == again_noise.standard_normal()


def test_patient_rngs_match_spawn() -> None:
    a, b = patient_rngs(123)
    sa, sb = np.random.SeedSequence(123).spawn(2)
    assert a.random() == np.random.default_rng(sa).random()
    assert b.random() == np.random.default_rng(sb).random()


def test_cohort_member_is_the_drawn_cohort_member() -> None:
    """One patient alone (cohort_member) equals that member of the drawn cohort, coefficients
    and noise stream: a study of 10,000 patients need not draw 10,000 patients per patient."""
    from map_patient_node.coefficients import cohort_member

    cohort = np.random.SeedSequence(7).spawn(40)  # spawn as numpy defines it
    for i in (0, 1, 17, 39):
        coef, child = cohort_member(7, i)
        assert coef == PatientCoefficients.draw(seed_sequence_rngs(cohort[i])[0])
        assert child.spawn_key == cohort[i].spawn_key and child.entropy == cohort[i].entropy
        np.testing.assert_array_equal(seed_sequence_rngs(child)[1].standard_normal(5),
                                      seed_sequence_rngs(cohort[i])[1].standard_normal(5))
    assert draw_cohort(3, 7)[2][0] == cohort_member(7, 2)[0]
