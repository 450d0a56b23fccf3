"""The graph guard every bed node runs: one bed per namespace, foreign publishers named, malformed
messages dropped and counted (imports rclpy).

A bed is the patient, controller and runner nodes (and the estimator) in one namespace of one ROS
domain. rclpy gives no per-message publisher id, so the guard judges publishers from the graph
(docs/safety.md, "One bed per namespace"):

- **at readiness** (:meth:`GraphGuard.readiness`): a second node with a bed node's name in the
  namespace (a second bed started without ``-r __ns:=...``) or a publisher of another name on a
  control-plane topic the node reads (:data:`map_interfaces.names.PUBLISHER_OF`): the node
  refuses to start with one line naming the duplicate, the topic and the fix;
- **during the run** (:meth:`GraphGuard.poll`, at most every :data:`CHECK_PERIOD_S` of wall
  time): a *new* node of a bed name (more than at readiness) or a new foreign publisher: the run
  stops. A new ``lpv_controller_node`` within :data:`RESTART_WINDOW_S` of a step without a
  controller command (:meth:`GraphGuard.controller_silent`) is its restart, not a second bed: a
  killed process stays on the graph of the nodes that knew it until its DDS lease ends (~20 s),
  and a restarted one joins it there (named on the graph up to ~2 s after it first answers);
- **every message** goes through :func:`map_interfaces.wire.receive` (:meth:`GraphGuard.door`):
  a malformed one is dropped, counted per topic, and alarmed once per topic, naming the topic and
  its publishers. ``/clock`` too, before rclpy's time source reads it (:func:`guard_clock`).

``infusion_rate`` is judged by the pump (intruder policy, commander token), not here. A node
that is new to the domain never sees a killed one (a dead participant announces nothing), so
the readiness check is not fooled by the remains of an earlier run.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, NamedTuple

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.errors import MalformedMessageError
from map_interfaces.values import BedAlarmKind

#: Wall time between two graph checks during the run (each reads the node list and one count
#: per watched topic, ~0.1 ms; the publishers of a topic only when their count changed).
CHECK_PERIOD_S = 0.1
#: Wall time an endpoint may stay nameless on the graph before it is judged: DDS delivers a
#: participant's node names after its endpoints (a restarted controller is nameless for a moment;
#: on a loaded machine the bed's own controller stayed nameless for more than 2 s, and was taken
#: for a foreign publisher: hence 10 s).
NAMING_GRACE_S = 10.0
#: Wall time one node's view of the graph may lag another's (discovery is per participant): a
#: node that ran stays at least this long after a failed run (:meth:`GraphGuard.linger`), and one
#: not ready yet waits this long after a runner's final state before it leaves.
SETTLE_S = 2.0
#: Wall time a node stopped by a second bed stays on the graph while that bed is there, at most:
#: the other bed's nodes may check the graph seconds after this one saw them appear (their
#: start-up), and they must see this bed to refuse.
LINGER_S = 5.0
#: Wall time after a step without a controller command during which a new controller node is
#: taken as the controller's restart: its start-up, and DDS naming it after it first answers.
RESTART_WINDOW_S = 5.0
#: The fix every second-bed or foreign-publisher message ends with.
FIX = "give each bed its own namespace (-r __ns:=/bed2) or ROS domain (ROS_DOMAIN_ID)"


class Endpoint(NamedTuple):
    """One publisher on the graph: its node's name and namespace, its endpoint GID (hex)."""

    name: str
    namespace: str
    gid: str

    @property
    def named(self) -> bool:
        return "UNKNOWN" not in self.name

    @property
    def label(self) -> str:
        return n.endpoint_label(self.namespace, self.name, self.gid)


class GraphGuard:
    """The checks of one node (see the module docstring).

    ``alarm(kind, text)`` publishes an alarm; ``max_rate_ml_per_h`` bounds the pump's reported
    rates at the door. The node calls :meth:`controller_silent` for each step that went on
    without a controller command.
    """

    def __init__(self, node: Any, alarm: Callable[[BedAlarmKind, str], None], *,
                 max_rate_ml_per_h: float = math.inf) -> None:
        self.node = node
        self.alarm = alarm
        self._silent_at = -math.inf
        self.max_rate_ml_per_h = max_rate_ml_per_h
        self.topics: list[str] = []  # control-plane topics judged for foreign publishers
        #: Malformed messages received, by resolved topic.
        self.counts: dict[str, int] = {}
        self.baseline: dict[str, int] | None = None  # bed-node instances at readiness
        self._cache: dict[str, tuple[int, float, list[Endpoint]]] = {}
        self._nameless: dict[str, float] = {}  # endpoint GID -> wall time first seen nameless
        self._named: dict[str, tuple[str, str]] = {}  # endpoint GID -> (node, namespace) once named
        self._unsettled = False
        self._next_s = 0.0

    def controller_silent(self) -> None:
        """A step went on without a controller command: a new controller may be its restart."""
        self._silent_at = time.monotonic()

    # --- what is watched --------------------------------------------------------------
    def watch(self, topic: str) -> None:
        """Judge the publishers of ``topic`` (if it is on the control plane, not the pump's)."""
        if topic in n.PUBLISHER_OF and topic != n.INFUSION_TOPIC and topic not in self.topics:
            self.topics.append(topic)

    def door(self, topic: str, on_value: Callable[[int, Any], None]) -> Callable[[Any], None]:
        """The subscription callback of ``topic``: :func:`~map_interfaces.wire.receive`, then
        ``on_value(key_ns, value)`` (the lockstep key; 0 without a header). A malformed message
        is dropped and counted (:meth:`malformed`)."""
        self.watch(topic)

        def callback(msg: Any) -> None:
            try:
                value = w.receive(topic, msg, max_rate_ml_per_h=self.max_rate_ml_per_h)
            except MalformedMessageError as exc:
                return self.malformed(topic, exc)
            on_value(w.delivery_ns(msg) if hasattr(msg, "header") else 0, value)
        return callback

    # --- the graph ----------------------------------------------------------------------
    def publishers(self, topic: str) -> list[Endpoint]:
        """The publishers of ``topic`` on the graph; read again when their number changes and
        at least every :data:`CHECK_PERIOD_S` (a full read costs ~0.2 ms, a count ~10 us)."""
        resolved = self.node.resolve_topic_name(topic)
        count, now = self.node.count_publishers(resolved), time.monotonic()
        cached = self._cache.get(resolved)
        if cached is None or cached[0] != count or now >= cached[1]:
            found = [Endpoint(i.node_name, i.node_namespace, bytes(i.endpoint_gid).hex())
                     for i in self.node.get_publishers_info_by_topic(resolved)]
            cached = self._cache[resolved] = (count, now + CHECK_PERIOD_S, found)
        return cached[2]

    def strangers(self, topic: str, owner: str) -> list[Endpoint]:
        """Publishers of ``topic`` other than ``owner`` in this namespace. An endpoint once named
        keeps that name (its GID is its own; under load the graph has shown a bed's own
        publisher nameless again, seconds after naming it); one never named is judged only
        after :data:`NAMING_GRACE_S` nameless (until then it makes the guard unsettled)."""
        now, own = time.monotonic(), self.node.get_namespace()
        out = []
        for e in self.publishers(topic):
            if e.named:
                self._named[e.gid] = (e.name, e.namespace)
            elif e.gid in self._named:
                e = e._replace(name=self._named[e.gid][0], namespace=self._named[e.gid][1])
            elif now - self._nameless.setdefault(e.gid, now) < NAMING_GRACE_S:
                self._unsettled = True
                continue
            if not e.named or (e.name, e.namespace) != (owner, own):
                out.append(e)
        return out

    def labels(self, topic: str) -> str:
        """``'<topic>' publishers: <label>, ...`` for messages (``none`` when there is none)."""
        found = self.publishers(topic)
        return (f"'{self.node.resolve_topic_name(topic)}' publishers: "
                + (", ".join(e.label for e in found) or "none"))

    def instances(self) -> dict[str, int]:
        """How many nodes of each bed-node name the graph shows in this namespace."""
        own = self.node.get_namespace()
        found = Counter(name for name, ns in self.node.get_node_names_and_namespaces()
                        if ns == own and name in n.BED_NODES)
        return {name: found[name] for name in n.BED_NODES}

    # --- verdicts -----------------------------------------------------------------------
    def readiness(self) -> str | None:
        """Before the run: the refusal (a second bed or a foreign publisher), ``''`` while a
        publisher's name is not known yet (ask again), None when clear."""
        for name, count in self.instances().items():
            if count > 1:
                return self._second_bed(name, f"{count} nodes named")
        self._unsettled = False
        if text := self._foreign():
            return text
        return "" if self._unsettled else None

    def start(self) -> None:
        """The run starts: the bed nodes on the graph now are the baseline :meth:`check` judges
        against (called when :meth:`readiness` said None)."""
        self.baseline = self.instances()

    def poll(self) -> str | None:
        """During the run, at most every :data:`CHECK_PERIOD_S`: the reason to stop, or None."""
        now = time.monotonic()
        if self.baseline is None or now < self._next_s:
            return None
        self._next_s = now + CHECK_PERIOD_S
        return self.check()

    def check(self) -> str | None:
        """The run's check now (:meth:`poll` unthrottled; the runner's last one before
        ``complete``)."""
        assert self.baseline is not None
        for name, count in self.instances().items():
            base = self.baseline[name]
            restart = time.monotonic() - self._silent_at < RESTART_WINDOW_S
            if count > base and name == n.CONTROLLER_NODE and restart:
                self.node.get_logger().warn(
                    f"a new {name} within {RESTART_WINDOW_S:g} s of a step without a command: "
                    "taken as its restart")
                self.baseline[name] = count
            elif count > base:
                return self._second_bed(name, f"a new node joined the run: {count} nodes named")
            else:
                self.baseline[name] = count  # a killed node leaves the graph late, or now
        return self._foreign()

    def linger(self, min_s: float = 0.0, timeout_s: float = LINGER_S) -> None:
        """Before a node that ran leaves: stay on the graph while a second bed is there (more
        bed nodes than at the start; at least ``min_s``, for this node's view of the graph to
        catch up, at most ``timeout_s``), so that its nodes, which may check the graph later
        than this bed saw them appear, see this bed and refuse. Returns at once for a node that
        never started (it refused: the other bed is older)."""
        if self.baseline is None:
            return
        now = time.monotonic()
        least, end = now + min_s, now + timeout_s
        while now < end and (now < least or any(
                count > self.baseline[name] for name, count in self.instances().items())):
            time.sleep(0.05)
            now = time.monotonic()

    def _second_bed(self, name: str, what: str) -> str:
        ns = self.node.get_namespace()
        text = (f"second bed in namespace '{ns}' of ROS domain {self.node.context.get_domain_id()}"
                f": {what} '{ns.rstrip('/')}/{name}' ({self.labels(n.INFO_TOPIC_OF[name])}); {FIX}")
        self.alarm(BedAlarmKind.SECOND_BED, text)
        return text

    def _foreign(self) -> str | None:
        for topic in self.topics:
            owner = n.PUBLISHER_OF[topic]
            if others := self.strangers(topic, owner):
                text = (f"foreign publisher on '{self.node.resolve_topic_name(topic)}': "
                        f"{', '.join(e.label for e in others)} (only this bed's {owner} may "
                        f"publish it); stop it, or {FIX}")
                self.alarm(BedAlarmKind.FOREIGN_PUBLISHER, text)
                return text
        return None

    # --- malformed messages -------------------------------------------------------------
    def malformed(self, topic: str, exc: Exception) -> None:
        """Count a malformed message of ``topic``; the first of each topic is logged and alarmed,
        naming the topic and its publishers (any of which may have sent it)."""
        resolved = self.node.resolve_topic_name(topic)
        self.counts[resolved] = self.counts.get(resolved, 0) + 1
        if self.counts[resolved] == 1:
            text = (f"malformed message on '{resolved}' dropped ({exc}); {self.labels(topic)}; "
                    "further ones on this topic are counted, not alarmed")
            self.node.get_logger().error(text)
            self.alarm(BedAlarmKind.MALFORMED_MESSAGE, text)


def guard_clock(node: Any, guard: GraphGuard) -> None:
    """Drop malformed ``/clock`` messages before rclpy's time source reads them (a negative
    ``sec`` raises inside rclpy and would end the node). Wraps the callback of the time
    source's subscription (``use_sim_time``; rclpy 7.1's ``TimeSource._clock_sub``)."""
    sub = getattr(getattr(node, "_time_source", None), "_clock_sub", None)
    if sub is None:
        return
    inner = sub.callback

    def callback(msg: Any) -> None:
        try:
            w.receive(n.CLOCK_TOPIC, msg)
        except MalformedMessageError as exc:
            return guard.malformed(n.CLOCK_TOPIC, exc)
        inner(msg)
    sub.callback = callback
