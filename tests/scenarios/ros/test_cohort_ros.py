"""A sample of cohort patients through the three-process ROS path equals the cohort's fast path."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from scenarios.engine.closed_loop import simulate
from scenarios.ros.harness import run_scenario
from scenarios.studies.cohort import patient_scenario

from .test_run import _max_abs_diff

pytestmark = pytest.mark.ros

SAMPLE = [("paper_disturbance_noise", 3, "lpv"), ("paper_delay_underestimate", 11, "pi")]


@pytest.mark.parametrize(("name", "index", "kind"), SAMPLE)
def test_cohort_patient_over_ros_equals_in_process(name: str, index: int, kind: str,
                                                   tmp_path: Path) -> None:
    """Patient ``index`` of the seed-0 cohort (Table I draw and its own noise stream)."""
    scenario = patient_scenario(name, index, seed=0, duration_s=300.0)
    path = tmp_path / "patient.yaml"
    path.write_text(yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False))
    result = run_scenario(path, tmp_path / "run", controller=kind, record=False, plots=False,
                          timeout_s=120)
    assert result.ok, result.message
    reference = simulate(scenario, kind)
    diffs = _max_abs_diff(tmp_path / "run", reference.records)
    worst = max(diffs, key=lambda k: diffs[k])
    assert diffs[worst] <= 1e-9, f"{worst} differs by {diffs[worst]}"
