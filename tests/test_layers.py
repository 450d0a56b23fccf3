"""The arrows between floors run one way (docs/architecture.md, "Who imports whom").

Floors, bottom to top: the contract (``map_interfaces``; its ROS side ``wire``, ``node_runtime``,
``lockstep_peer``, ``params``), the pure cores (``map_patient_node``, ``lpv_controller_node``,
``scheduling_estimator``, ``gain_synthesis``, without their ``node`` modules), the nodes, the
in-process engine (``scenarios.engine``), the ROS orchestration (``scenarios.ros``), the studies
(``scenarios.studies``) and the user CLI (``scenarios.cli``). A module may import its own floor
and the floors below it, with two more rules: the node packages (one per process) never import
each other, and the contract imports nothing of the project but itself. Every import is read
from the source (also those inside functions). Beyond the floors, no modules import each other
in a circle, not even within one floor (:func:`import_cycles`).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("map_interfaces", "map_patient_node", "lpv_controller_node", "scheduling_estimator",
            "gain_synthesis", "scenarios")
#: one ROS package per process: each holds its pure core and its ``node`` module
NODE_PACKAGES = {"map_patient_node", "lpv_controller_node", "scheduling_estimator"}
CONTRACT_ROS = {"map_interfaces.wire", "map_interfaces.node_runtime", "map_interfaces.params",
                "map_interfaces.lockstep_peer", "map_interfaces.graph_guard"}
#: the controller's file formats gain_synthesis writes (the paper's gain grid, the lpv-2dof design)
DESIGN_FILE_FORMATS = {"lpv_controller_node.gain_grid", "lpv_controller_node.two_dof_design",
                       "lpv_controller_node.imc_design"}
FLOORS = ("contract", "contract-ros", "core", "node", "engine", "ros", "studies", "cli")


def floor(module: str) -> str:
    pkg = module.split(".")[0]
    if pkg == "map_interfaces":
        return "contract-ros" if module in CONTRACT_ROS else "contract"
    if pkg in NODE_PACKAGES:
        return "node" if module == f"{pkg}.node" else "core"  # node.py: the process's adapter
    if pkg == "gain_synthesis":
        return "core"
    for sub in ("engine", "ros", "studies"):
        if module.startswith(f"scenarios.{sub}"):
            return sub
    return "cli"


def violation(src: str, dst: str) -> str | None:
    """Why ``src`` may not import ``dst`` (None if it may)."""
    s_pkg, d_pkg = src.split(".")[0], dst.split(".")[0]
    if FLOORS.index(floor(dst)) > FLOORS.index(floor(src)):
        return f"{floor(src)} module imports the {floor(dst)} floor above it"
    if floor(src) == "contract" and floor(dst) != "contract":
        return "the rclpy-free contract imports something else"
    nodes = NODE_PACKAGES
    if s_pkg in nodes and d_pkg in nodes and s_pkg != d_pkg:
        return "one node package imports another"
    if s_pkg == "gain_synthesis" and d_pkg == "lpv_controller_node" \
            and dst not in DESIGN_FILE_FORMATS:
        return "gain_synthesis may use only the design-file formats of the controller"
    if s_pkg in nodes and d_pkg == "gain_synthesis":
        return "a node package imports the synthesis"
    if floor(src) == "node" and floor(dst) == "node":
        return "a node imports another node"
    return None


def project_imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.lineno, node.module)]
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return [(line, m) for line, m in out if m.split(".")[0] in PACKAGES]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def known_modules() -> set[str]:
    return {module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def import_edges() -> Iterator[tuple[Path, int, str, str]]:
    """``(file, line, module, imported module)`` for every import of a project module."""
    modules = known_modules()
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            src = module_name(path)
            for line, name in project_imports(path):
                dst = name if name in modules else name.rsplit(".", 1)[0]
                if dst in modules and dst != src:
                    yield path, line, src, dst


def broken_arrows() -> list[str]:
    bad = []
    for path, line, src, dst in import_edges():
        why = violation(src, dst)
        if why:
            bad.append(f"{path.relative_to(ROOT)}:{line}: {src} -> {dst}: {why}")
    return bad


def test_imports_run_one_way() -> None:
    assert broken_arrows() == []


def import_cycles(edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The circles of an import graph: one per strongly connected component of more than one
    module (Tarjan's algorithm), each as a path ``a -> b -> ... -> a`` through it."""
    graph: dict[str, set[str]] = {}
    for src, dst in edges:
        graph.setdefault(src, set()).add(dst)
        graph.setdefault(dst, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    components = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            components.append({v, *component})

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return [_circle(graph, c) for c in components if len(c) > 1]


def _circle(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """The shortest circle through the first module of a strongly connected component
    (breadth first; one exists, as every module of the component reaches every other)."""
    start = min(component)
    previous: dict[str, str] = {}
    queue = [start]
    for v in queue:
        for w in sorted(graph[v] & component):
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(previous[path[-1]])
                return [*reversed(path), start]
            if w not in previous:
                previous[w] = v
                queue.append(w)
    raise AssertionError(f"{sorted(component)}: not strongly connected")


def test_no_import_cycles() -> None:
    where = {(src, dst): f"{path.relative_to(ROOT)}:{line}"
             for path, line, src, dst in import_edges()}
    found = [" -> ".join(c) + "  (" + ", ".join(where[e] for e in zip(c, c[1:], strict=False)) + ")"
             for c in import_cycles(where)]
    assert found == [], "modules importing each other in a circle:\n" + "\n".join(found)


def test_the_cycle_check_finds_a_circle() -> None:
    edges = [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e"), ("x", "y"), ("y", "x")]
    assert import_cycles(edges) == [["a", "b", "c", "a"], ["x", "y", "x"]]
    assert import_cycles([("a", "b"), ("b", "c"), ("a", "c")]) == []


@pytest.mark.parametrize(("src", "dst"), [
    ("scenarios.engine.closed_loop", "scenarios.ros.harness"),
    ("map_patient_node.patient", "map_patient_node.node"),
    ("lpv_controller_node.control", "map_patient_node.patient"),
    ("map_interfaces.scenario", "map_patient_node.patient"),
    ("map_interfaces.values", "map_interfaces.wire"),
    ("gain_synthesis.gridded_design", "scenarios.engine.closed_loop"),
    ("lpv_controller_node.node", "map_patient_node.step"),
    ("scenarios.ros.runner_node", "scenarios.studies.cohort"),
])
def test_the_rule_refuses_a_reversed_arrow(src: str, dst: str) -> None:
    assert violation(src, dst) is not None


def test_every_module_has_a_floor() -> None:
    assert {floor(m) for m in known_modules()} <= set(FLOORS)
    assert floor("scenarios.engine.closed_loop") == "engine"
    assert floor("map_interfaces.wire") == "contract-ros"
    assert floor("scheduling_estimator.node") == "node"
    assert floor("scheduling_estimator.estimator") == "core"
