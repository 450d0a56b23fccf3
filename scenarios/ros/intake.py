"""What the runner takes in (imports rclpy): every message of the bed, recorded as it travelled,
decoded once at the door and routed, and what the runner learns from it about the bed.

Each subscription is raw (the CDR bytes go to ``recording.mcap`` unchanged); the message is decoded
by :func:`map_interfaces.wire.receive`, and a malformed one is recorded at the current step, dropped
and counted (:meth:`map_interfaces.graph_guard.GraphGuard.malformed`). Latched infos give readiness,
the commander token, the nodes' scenarios and their errors (the first error of each node is kept:
a second bed's later info must not hide it); answers go to :class:`scenarios.ros.lockstep.Answers`,
which refuses answers no node of this bed sends (for a step not started, a second one for a step);
events are only recorded. :meth:`RunnerIntake.verdict` says why the run must stop, if it must.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.errors import MalformedMessageError
from map_interfaces.graph_guard import GraphGuard
from map_interfaces.messages import AlarmEvent
from map_interfaces.scenario import Scenario
from map_interfaces.values import ALARM_PRIORITY, BedAlarmKind
from scenarios.ros.lockstep import ANSWERS, Answers
from scenarios.ros.recording import RunRecording

#: The latched infos the runner decodes (readiness, token, scenario): topic -> owner.
INFOS = {n.PATIENT_INFO_TOPIC: n.PATIENT_NODE, n.CONTROLLER_INFO_TOPIC: n.CONTROLLER_NODE,
         n.ESTIMATOR_INFO_TOPIC: n.ESTIMATOR_NODE}
#: Recorded only (latched event topics and the operator's requests).
EVENTS = (n.CONTROLLER_MODE_TOPIC, n.ALARMS_TOPIC, n.OPERATOR_TOPIC)


class RunnerIntake:
    """The runner's subscriptions, its graph guard (the whole control plane) and their findings."""

    def __init__(self, node: Any, scenario: Scenario, answers: Answers,
                 recording: RunRecording) -> None:
        self.node, self.answers, self.recording = node, answers, recording
        self.infos: dict[str, Any] = {}
        self.errors: dict[str, str] = {}  # the first error each node reported
        self.problem: str | None = None  # an answer no node of this bed sends
        self.peer_malformed: dict[str, dict[str, int]] = {}  # from their per-step statuses
        self.guard = GraphGuard(node, self._alarm,
                                max_rate_ml_per_h=scenario.pump.max_rate_ml_per_h)
        for topic in n.PUBLISHER_OF:
            self.guard.watch(topic)
        self.pub_alarm = node.create_publisher(DiagnosticArray, n.ALARMS_TOPIC, w.EVENT_QOS)
        topics = ([(t, w.RECORDER_QOS) for t, _ in ANSWERS] + [(t, w.RECORDER_INFO_QOS) for t in INFOS]
                  + [(t, w.TOPICS[t][1]) for t in EVENTS])
        self.subs = {t: node.create_subscription(w.TOPICS[t][0], t, self._callback(t), q, raw=True)
                     for t, q in topics}

    def _callback(self, topic: str) -> Any:
        msg_type = w.TOPICS[topic][0]

        def callback(data: bytes) -> None:
            msg = deserialize_message(data, msg_type)
            try:
                value = w.receive(topic, msg, max_rate_ml_per_h=self.guard.max_rate_ml_per_h)
            except MalformedMessageError as exc:  # recorded at the current step, never used
                self.recording.write(topic, self.answers.now_ns, data)
                return self.guard.malformed(topic, exc)
            stamped = hasattr(msg, "header") and topic not in INFOS
            self.recording.write(topic, w.header_ns(msg) if stamped else self.answers.now_ns, data)
            if (owner := INFOS.get(topic)) is not None:
                self.infos[owner] = value
                if w.diagnostic_level(msg) >= w.LEVEL_ERROR:
                    self.errors.setdefault(owner, value.state)
            elif topic not in EVENTS:
                self._answer(topic, w.delivery_ns(msg), value)
        return callback

    def _answer(self, topic: str, ns: int, value: Any) -> None:
        if topic == n.INFUSION_TOPIC and value.token != getattr(
                self.infos.get(n.CONTROLLER_NODE), "commander_token", ""):
            return  # not the announced controller: recorded, never the step's command
        if getattr(value, "malformed", None):  # a peer's count of malformed messages so far
            self.peer_malformed[n.PUBLISHER_OF[topic]] = w.counts_of(value.malformed)
        if (why := self.answers.put(topic, ns, value)) and self.problem is None:
            self.problem = f"{why} ({self.guard.labels(topic)})"

    def _alarm(self, kind: BedAlarmKind, text: str) -> None:
        """Publish one of the graph guard's alarms (recorded through the subscription)."""
        ns = self.answers.now_ns
        self.pub_alarm.publish(w.encode_alarm(ns, AlarmEvent(
            kind.value, ALARM_PRIORITY[kind].value, ns * 1e-9, n.RUNNER_NODE, text)))

    def verdict(self) -> str | None:
        """Why the run must stop now, or None: an impossible answer, the graph guard's verdict
        (every :data:`~map_interfaces.graph_guard.CHECK_PERIOD_S`), a node's error. A node's
        error is judged with the graph at once: a foreign publisher of its info is named first."""
        problem = self.problem or self.guard.poll()
        if self.errors and not problem:
            problem = (self.guard.check() if self.guard.baseline else self.guard.readiness()) or \
                "; ".join(f"{o} reported an error: {e}" + self._others(n.INFO_TOPIC_OF[o], o)
                          for o, e in self.errors.items())
        return problem or None

    def _others(self, topic: str, owner: str) -> str:
        """`` (also published by ...)`` when ``topic`` has publishers besides ``owner``."""
        others = self.guard.strangers(topic, owner)
        return f" (also published by {', '.join(e.label for e in others)})" if others else ""

    def malformed_counts(self) -> dict[str, dict[str, int]]:
        """Malformed messages by node and topic: the runner's own and its peers' last reports."""
        counts = {node: c for node, c in self.peer_malformed.items() if c}
        if self.guard.counts:
            counts[n.RUNNER_NODE] = dict(self.guard.counts)
        return counts
