"""Certificate coverage of lpv-2dof on a cohort sample (issue 10, "Done when").

Six patients of a seed never used for tuning, the three paper scenarios, in-process. Every
visited point (total delay, drift ratio rho of K/T, 1/T, band in use) must lie in the band's
shipped certificate on the two scenarios whose delay estimate is the true delay. On
``paper_delay_underestimate`` the estimate is half the true delay: the shipped design covers a
true delay up to c_hi = 1.25 times the estimate (plus the drift and ZOH terms), so there the
delay coordinate leaves the certificate; the test pins that this is the *only* gap (rho and 1/T
stay covered), and docs/synthesis.md reports it.
"""

from __future__ import annotations

import pytest

from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.studies.cohort import patient_scenario
from scenarios.studies.two_dof_coverage import Coverage, run_coverage

SEED = 3003
PATIENTS = range(6)


def _coverage(name: str) -> list[Coverage]:
    out = []
    for i in PATIENTS:
        sc = patient_scenario(load_scenario(name), i, SEED)
        res = simulate(sc, "lpv-2dof")
        assert res.complete, res.reason
        out.append(run_coverage(res.records, sample_period_s=sc.control_period_s))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_tracking", "paper_disturbance_noise"])
def test_every_visited_point_is_certified(name: str) -> None:
    for i, c in zip(PATIENTS, _coverage(name), strict=True):
        assert c.samples > 3000
        assert c.covered, (name, i, c)


@pytest.mark.slow
def test_delay_underestimate_leaves_only_the_delay_range() -> None:
    cov = _coverage("paper_delay_underestimate")
    assert all(c.outside_rho == 0 and c.outside_theta1 == 0 for c in cov), cov
    assert any(c.outside_delay > 0 for c in cov), "now covered: update docs/synthesis.md"
