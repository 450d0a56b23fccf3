"""``ros2 run``-compatible install layout: ament index markers, package.xml, lib/<pkg>/<exe>.

``ros2 run PKG EXE`` resolves ``get_package_prefix(PKG)`` through the ament index on
``AMENT_PREFIX_PATH`` and executes ``<prefix>/lib/PKG/EXE``. The test installs the data files of
``setup.py`` into a fresh prefix (what ``pip install .`` does into the environment; editable
installs skip data files) and performs that lookup with ament_index_python.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
NODES = {"map_patient_node": "map_patient_node", "lpv_controller_node": "lpv_controller_node",
         "scheduling_estimator": "scheduling_estimator_node", "scenarios": "scenario_runner_node"}

pytestmark = pytest.mark.ros


def _lookup(prefix_path: str) -> dict[str, str]:
    code = (
        "import json, os\n"
        "from ament_index_python.packages import get_package_prefix, "
        "get_package_share_directory\n"
        f"nodes = {NODES!r}\n"
        "out = {}\n"
        "for pkg, exe in nodes.items():\n"
        "    prefix = get_package_prefix(pkg)\n"
        "    assert os.path.isfile(os.path.join(get_package_share_directory(pkg), "
        "'package.xml'))\n"
        "    out[pkg] = os.path.join(prefix, 'lib', pkg, exe)\n"
        "print(json.dumps(out))\n")
    env = dict(os.environ, AMENT_PREFIX_PATH=prefix_path)
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60, check=True)
    import json

    return dict(json.loads(res.stdout))


def test_ros2_run_lookup_finds_the_executables(tmp_path: Path,
                                                     ros_env: dict[str, str]) -> None:
    prefix = tmp_path / "prefix"
    subprocess.run([sys.executable, "setup.py", "-q", "install_data", "--install-dir",
                    str(prefix)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    # The executables run <prefix>/bin/python3, as in a venv or a system prefix; here that is
    # the interpreter under test (a wrapper, since a symlinked venv python loses its venv).
    (prefix / "bin").mkdir()
    python3 = prefix / "bin" / "python3"
    python3.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    python3.chmod(0o755)
    found = _lookup(f"{prefix}{os.pathsep}{sys.prefix}")
    for pkg, exe_path in found.items():
        assert exe_path == str(prefix / "lib" / pkg / NODES[pkg])
        assert os.access(exe_path, os.X_OK), exe_path
    # the executable really is the node: without a scenario it stops with a clear message
    res = subprocess.run([found["map_patient_node"], "--ros-args"], env=ros_env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "scenario_file" in res.stderr
    # the fourth node, in its own package
    res = subprocess.run([found["scheduling_estimator"], "--ros-args"], env=ros_env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "scheduling_estimator_node: error" in res.stderr

