"""Per-step cost of the virtual patient: one hour of measure + advance at 1 s.

Run: ``python benchmarks/patient.py``. Prints the best-of-N cost per step [us] for the default
(laws on, ml/s tau law, noise on) patient, a constant-parameter patient and the ml/h option.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from map_patient_node.patient import ConstantParameters, Patient, PatientConfig


def one_hour_us_per_step(cfg: PatientConfig, repeats: int = 5) -> float:
    """Best wall time per 1 s step [us] of 3600 measure + advance calls with a varying rate."""
    rates = [60.0 + 50.0 * math.sin(k / 40.0) for k in range(3600)]
    best = math.inf
    for _ in range(repeats):
        p = Patient(cfg, np.random.default_rng(0))
        t0 = time.perf_counter()
        for u in rates:
            p.measure(0.0, 1.0)
            p.advance(u, 1.0)
        best = min(best, time.perf_counter() - t0)
    return best / 3600 * 1e6


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    cases = {
        "default (laws on, noise)": PatientConfig(noise_intensity_mmhg2_s=1.0),
        "constant parameters": PatientConfig(constant_parameters=ConstantParameters(0.5, 150, 30)),
        "tau law in ml/h": PatientConfig(tau_law_rate_unit="ml_per_h"),
        "max_substep_s = 0.1": PatientConfig(max_substep_s=0.1),
    }
    for name, cfg in cases.items():
        us = one_hour_us_per_step(cfg)
        print(f"{name:28s} {us:7.1f} us/step  ({us * 3600 / 1e6:.3f} s per simulated hour)")


if __name__ == "__main__":
    main()
