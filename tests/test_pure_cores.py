"""The pure floors import with rclpy absent (DESIGN.md section 2): the contract without its ROS
side, the cores, the in-process engine, the studies and the user CLI."""

from __future__ import annotations

import subprocess
import sys

from tests.test_layers import floor, known_modules

PURE_FLOORS = ("contract", "core", "engine", "studies", "cli")
CORE_MODULES = sorted(m for m in known_modules() if floor(m) in PURE_FLOORS
                      and not m.endswith("__main__"))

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


def test_pure_modules_are_found() -> None:
    assert "map_patient_node.patient" in CORE_MODULES and "scenarios.engine.closed_loop" in \
        CORE_MODULES and "map_interfaces.wire" not in CORE_MODULES
    assert len(CORE_MODULES) > 40


def test_core_modules_import_without_rclpy() -> None:
    proc = subprocess.run([sys.executable, "-c", BLOCKER, *CORE_MODULES], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("ok")
