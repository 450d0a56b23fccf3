"""How the graph guard judges nameless publishers (map_interfaces.graph_guard.GraphGuard.strangers),
on a scripted graph: DDS names a participant's nodes after its endpoints, and under load it has
shown a bed's own, already named publisher nameless again (CI, stop 23: the controller took the
patient's ``/map`` publisher for a foreign one 18 s into a run and stopped)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

import map_interfaces.graph_guard as gg
from map_interfaces import names as n

UNKNOWN = "_NODE_NAME_UNKNOWN_"


class ScriptedGraph:
    """The few graph calls the guard makes, answering from ``self.pubs`` (topic -> endpoints)."""

    def __init__(self) -> None:
        self.pubs: dict[str, list[tuple[str, str, bytes]]] = {}

    def get_namespace(self) -> str:
        return "/"

    def resolve_topic_name(self, topic: str) -> str:
        return "/" + topic.lstrip("/")

    def count_publishers(self, topic: str) -> int:
        return len(self.pubs.get(topic, []))

    def get_publishers_info_by_topic(self, topic: str) -> list[Any]:
        return [SimpleNamespace(node_name=name, node_namespace=ns, endpoint_gid=gid)
                for name, ns, gid in self.pubs.get(topic, [])]


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    now = [100.0]
    monkeypatch.setattr(gg.time, "monotonic", lambda: now[0])
    return now


def _guard(graph: ScriptedGraph) -> gg.GraphGuard:
    guard = gg.GraphGuard(graph, alarm=lambda kind, text: None)
    guard.watch(n.MAP_TOPIC)
    return guard


def test_an_endpoint_once_named_keeps_its_name(clock: list[float]) -> None:
    graph, topic = ScriptedGraph(), "/" + n.MAP_TOPIC.lstrip("/")
    guard = _guard(graph)
    graph.pubs[topic] = [(UNKNOWN, "/", b"\x01" * 16)]  # the patient, before DDS names it
    assert guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE) == [] and guard._unsettled
    clock[0] += 1.0
    graph.pubs[topic] = [(n.PATIENT_NODE, "/", b"\x01" * 16)]
    assert guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE) == []
    clock[0] += 3 * gg.NAMING_GRACE_S  # long after: the graph shows it nameless again
    graph.pubs[topic] = [(UNKNOWN, "/", b"\x01" * 16)]
    clock[0] += gg.CHECK_PERIOD_S
    assert guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE) == []


def test_a_never_named_endpoint_is_foreign_after_the_grace(clock: list[float]) -> None:
    graph, topic = ScriptedGraph(), "/" + n.MAP_TOPIC.lstrip("/")
    guard = _guard(graph)
    graph.pubs[topic] = [(n.PATIENT_NODE, "/", b"\x01" * 16), (UNKNOWN, "/", b"\x02" * 16)]
    assert guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE) == []
    clock[0] += gg.NAMING_GRACE_S - 0.5
    assert guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE) == []
    clock[0] += 1.0
    found = guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE)
    assert [e.gid for e in found] == [(b"\x02" * 16).hex()]
    assert "(name not yet known)" in found[0].label


def test_a_named_stranger_stays_a_stranger_when_it_turns_nameless(clock: list[float]) -> None:
    graph, topic = ScriptedGraph(), "/" + n.MAP_TOPIC.lstrip("/")
    guard = _guard(graph)
    graph.pubs[topic] = [(n.PATIENT_NODE, "/", b"\x01" * 16), ("console", "/", b"\x03" * 16)]
    assert [e.name for e in guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE)] == ["console"]
    clock[0] += gg.CHECK_PERIOD_S
    graph.pubs[topic] = [(n.PATIENT_NODE, "/", b"\x01" * 16), (UNKNOWN, "/", b"\x03" * 16)]
    assert [e.name for e in guard.strangers(n.MAP_TOPIC, n.PATIENT_NODE)] == ["console"]
