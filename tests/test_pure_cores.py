"""The pure cores import with rclpy absent (DESIGN.md section 2)."""

from __future__ import annotations

import subprocess
import sys

CORE_MODULES = [
    "map_patient_node.patient",
    "lpv_controller_node.gain_grid",
    "lpv_controller_node.control",
    "map_interfaces.scenario",
    "scenarios.engine.closed_loop",
    "scenarios.engine.metrics",
    "scenarios.engine.results",
    "scenarios.engine.plots",
    "scenarios.engine.report",
    "map_patient_node.faults",
    "scenarios.studies.fault_table",
    "map_interfaces.units",
    "map_patient_node.pump",
    "scenarios.studies.cohort",
    "scenarios.studies.cohort_summary",
    "scenarios.studies.cohort_cli",
    "scenarios.studies.reproduction",
    "gain_synthesis.cli",
    "gain_synthesis.gridded_design",
    "gain_synthesis.polytopic_design",
    "gain_synthesis",
]

BLOCKER = """
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "rclpy" or name.startswith("rclpy.") or name.endswith("_msgs") or ".msg" in name:
            raise ImportError(f"blocked for this test: {name}")
        return None
sys.meta_path.insert(0, Block())
import importlib
for m in sys.argv[1:]:
    importlib.import_module(m)
bad = [m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.")]
assert not bad, bad
print("ok")
"""


def test_core_modules_import_without_rclpy() -> None:
    proc = subprocess.run([sys.executable, "-c", BLOCKER, *CORE_MODULES], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("ok")
