"""Shared test fixtures."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lpv_controller_node.gain_grid import GainGrid, save_gain_grid


def pi_equivalent_grid(kp: float = 2.0, ti_s: float = 250.0) -> GainGrid:
    """A TEST-ONLY gain grid, not the paper's synthesis.

    With the fast actuator filter (Lambda = Omega = 50 /s) and k_u = 0, ``u ~ k_x y + k_xe x_e``,
    so ``k_x = -kp * 0.5 / K`` and ``k_xe = kp / ti * 0.5 / K`` is a PI law whose loop gain does
    not depend on the patient's sensitivity K: a known stabilizing, K-scheduled gain on which to
    test interpolation and the LPV law.
    """
    K_axis = np.array([0.2, 0.5, 0.8])
    T_axis = np.array([100.0, 400.0])
    tau_axis = np.array([0.0, 70.0])
    gains = np.zeros((3, 2, 2, 3))
    for i, K in enumerate(K_axis):
        gains[i, :, :, 0] = -kp * 0.5 / K
        gains[i, :, :, 2] = kp / ti_s * 0.5 / K
    return GainGrid(K_axis, T_axis, tau_axis, gains, certificate="none",
                    design={"note": "test-only PI-equivalent gains"})


@pytest.fixture
def test_grid() -> GainGrid:
    return pi_equivalent_grid()


@pytest.fixture
def test_grid_path(tmp_path: Path) -> Path:
    path = tmp_path / "test_grid.json"
    save_gain_grid(pi_equivalent_grid(), path)
    return path


@pytest.fixture
def context() -> Iterator[Any]:
    """An rclpy context on a reserved ROS domain (localhost discovery): nodes in one process."""
    import rclpy
    from rclpy.context import Context

    from scenarios.ros.processes import DomainLock, clean_fastdds_shm

    lock = DomainLock()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lock.domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)
    clean_fastdds_shm()
    lock.release()


#: xdist groups the ROS 2 process tests are dealt into (at most this many beds at once).
ROS_GROUPS = 2


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (``-n 3 --dist loadgroup``, the project's default) the tests that start
    ROS 2 processes are dealt in turn into :data:`ROS_GROUPS` groups, each run on one worker one
    test after the other: at most that many beds at once (each in its own reserved ROS domain),
    the other tests filling the gaps."""
    ros = [item for item in items if item.get_closest_marker("ros")]
    for i, item in enumerate(ros):
        item.add_marker(pytest.mark.xdist_group(f"ros{i % ROS_GROUPS}"))
