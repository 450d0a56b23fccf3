"""Fixtures for the multi-process ROS 2 integration tests (real processes over DDS).

Every test gets its own ROS domain (reserved by the harness) with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; the harness context manager stops every child process
and removes dead Fast DDS shared-memory segments even when the test fails.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

SHORT = {
    "schema_version": 1,
    "name": "ros_short",
    "description": "Short closed loop for the ROS integration tests.",
    "duration_s": 150.0,
    "control_period_s": 1.0,
    "seed": 7,
    "reference": [{"t_s": 0, "map_mmhg": 70}, {"t_s": 10, "map_mmhg": 80}],
    "disturbances": [{"label": "hemorrhage", "shape": "ramp", "start_s": 60,
                      "amplitude_mmhg": -8, "rise_s": 30}],
    "noise": {"intensity_mmhg2_s": 1.0e-3},
    "controllers": ["pi", "lpv"],
}


def write_scenario(path: Path, **changes: object) -> Path:
    data = {**SHORT, **changes}
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture
def short_scenario(tmp_path: Path) -> Path:
    return write_scenario(tmp_path / "ros_short.yaml")


@pytest.fixture
def ros_env() -> Iterator[dict[str, str]]:
    """Environment for a directly started node (the harness builds its own)."""
    from scenarios.ros.harness import DomainLock

    lock = DomainLock()
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(lock.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    yield env
    from scenarios.ros.processes import clean_fastdds_shm

    clean_fastdds_shm()
    lock.release()
