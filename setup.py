"""ROS 2 install layout on top of pyproject.toml (which holds all the metadata).

``ros2 run <package> <executable>`` looks up ``<prefix>/share/ament_index/resource_index/packages/
<package>`` (ament index marker) and runs ``<prefix>/lib/<package>/<executable>``. These
data_files put the markers and each package's package.xml there, and the four executables
(``map_interfaces``, the contract the others depend on, has none).
"""

from setuptools import setup

_EXECUTABLES = {
    "map_patient_node": ("map_patient_node",),
    "lpv_controller_node": ("lpv_controller_node",),
    "scheduling_estimator": ("scheduling_estimator_node",),
    "scenarios": ("scenario_runner_node",),
}

_PACKAGES = ("map_interfaces", *_EXECUTABLES)

setup(
    data_files=[
        *(("share/ament_index/resource_index/packages", [f"{pkg}/resource/{pkg}"])
          for pkg in _PACKAGES),
        *((f"share/{pkg}", [f"{pkg}/package.xml"]) for pkg in _PACKAGES),
        *((f"lib/{pkg}", [f"scenarios/ros_bin/{exe}" for exe in exes])
          for pkg, exes in _EXECUTABLES.items()),
    ],
)
