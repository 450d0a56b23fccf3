"""Table I coefficients of the virtual patient and the seeded cohort draws (pure core).

Patient ``i`` of a cohort drawn from ``seed`` uses child ``i`` of ``SeedSequence(seed)``: its
coefficients come from that child's first child stream and its measurement noise from the second,
so patient ``i`` is the same whatever the cohort size or the process that runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from map_interfaces.errors import PatientConfigError, check_number
from map_interfaces.paper import TABLE_I_NOMINAL, TABLE_I_RANGES


@dataclass(frozen=True)
class PatientCoefficients:
    """Random coefficients of the parameter laws (24a-c), distributed as in Table I.

    Parameters
    ----------
    a_k_s : time constant a_k of the K law (24a) [s], U(500, 600).
    k0_mmhg_h_per_ml : K at zero infusion, k0 (24a) [mmHg h/ml], U(0.1, 1).
    k1_h_per_ml : rate sensitivity k1 of the K law (24a) [h/ml], U(0.002, 0.007).
    b_T_h_per_ml : slope b_T of the T law (24b) [h/ml]: T [s] grows by b_T times the integral of
        u [ml/h] over t [s] (that integral has unit ml s/h, so b_T has unit s/(ml s/h) = h/ml);
        U(1e-4, 3e-4).
    a_tau1_s : a_tau,1 of the tau law (24c) [s], U(5, 15).
    a_tau2_s2 : a_tau,2 of the tau law (24c) [s^2], U(5, 15).
    b_tau1_s : b_tau,1 of the tau law (24c) [s], U(80, 120).

    Values outside Table I are accepted (cohort studies may need them); they must be finite,
    ``a_k_s``, ``k0_mmhg_h_per_ml``, ``a_tau2_s2`` > 0 and the others >= 0.
    """

    a_k_s: float
    k0_mmhg_h_per_ml: float
    k1_h_per_ml: float
    b_T_h_per_ml: float
    a_tau1_s: float
    a_tau2_s2: float
    b_tau1_s: float

    def __post_init__(self) -> None:
        for f in fields(self):
            strictly_positive = f.name in ("a_k_s", "k0_mmhg_h_per_ml", "a_tau2_s2")
            object.__setattr__(self, f.name, check_number(
                f.name, getattr(self, f.name), lo=0.0, lo_open=strictly_positive,
                error=PatientConfigError))

    @classmethod
    def draw(cls, rng: np.random.Generator) -> PatientCoefficients:
        """Draw one patient from Table I (uniform), in the fixed order of the fields.

        Parameters
        ----------
        rng : generator consumed by exactly seven scalar ``uniform`` draws.
        """
        return cls(**{name: float(rng.uniform(lo, hi))
                      for name, (lo, hi) in TABLE_I_RANGES.items()})

    @classmethod
    def nominal(cls) -> PatientCoefficients:
        """Table I midpoints: 550 s, 0.55 mmHg h/ml, 0.0045 h/ml, 2e-4 h/ml, 10 s, 10 s^2, 100 s."""
        return cls(**TABLE_I_NOMINAL)


def _child(ss: np.random.SeedSequence, i: int) -> np.random.SeedSequence:
    """The ``i``-th child of ``ss`` as ``ss.spawn`` would make it, without mutating ``ss``."""
    return np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, i), pool_size=ss.pool_size)


def seed_sequence_rngs(ss: np.random.SeedSequence
                       ) -> tuple[np.random.Generator, np.random.Generator]:
    """(coefficient_rng, noise_rng) from the first two children of ``ss`` (``ss`` not mutated)."""
    return np.random.default_rng(_child(ss, 0)), np.random.default_rng(_child(ss, 1))


def patient_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(coefficient_rng, noise_rng) from ``np.random.SeedSequence(seed).spawn(2)``.

    Parameters
    ----------
    seed : non-negative integer seed of the patient.
    """
    return seed_sequence_rngs(np.random.SeedSequence(seed))


def cohort_member(seed: int, index: int) -> tuple[PatientCoefficients, np.random.SeedSequence]:
    """Patient ``index`` of the cohort drawn from ``seed``, without drawing the ones before it.

    Equal to ``draw_cohort(index + 1, seed)[index]`` (child ``index`` of ``SeedSequence(seed)``,
    made as ``spawn`` makes it), at a cost that does not grow with ``index``.
    """
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise ValueError(f"index={index!r}: must be a non-negative integer")
    child = _child(np.random.SeedSequence(seed), int(index))
    return PatientCoefficients.draw(seed_sequence_rngs(child)[0]), child


def draw_cohort(n: int, seed: int) -> list[tuple[PatientCoefficients, np.random.SeedSequence]]:
    """Draw ``n`` patients from Table I, reproducibly and prefix-stably.

    Patient ``i`` uses child ``i`` of ``SeedSequence(seed)``; its coefficients come from that
    child's first child stream and its noise should come from the second
    (``seed_sequence_rngs(child)[1]``), so patient ``i`` is the same whatever ``n``
    (:func:`cohort_member` gives one patient alone).

    Returns
    -------
    ``[(coefficients, child_seed_sequence), ...]`` of length ``n``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n={n!r}: must be a non-negative integer")
    return [cohort_member(seed, i) for i in range(int(n))]
