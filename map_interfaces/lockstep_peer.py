"""The skeleton the lockstep peers share: patient, controller and estimator nodes (imports rclpy).

A peer answers the runner's steps in sim time (docs/ros.md, "Lockstep on simulated time"). It
declares the scenario and its read-only parameters, runs on the runner's ``/clock``
(``use_sim_time`` forced), keeps what arrives in a
:class:`~map_interfaces.stamp_buffer.StampBuffer` by stamp and moves on (``_progress``) whenever
a stream gets an item. It says ``waiting for peers`` on its latched ``*/info``, then ``ready``
once :meth:`~LockstepPeer.missing_peers` is empty and its graph guard finds no second bed and
no foreign publisher (else it refuses to start with one line), and it is done when
``runner/info`` reports the run finished or the runner leaves the graph; a second bed or a
foreign publisher that appears during the run stops it (:mod:`map_interfaces.graph_guard`).
Every subscription made with :meth:`~LockstepPeer.listen` decodes at the door
(:func:`map_interfaces.wire.receive`): a malformed message is dropped, counted and alarmed.
:func:`map_interfaces.node_runtime.run_node` drives the peer through ``poll`` (the
:class:`~map_interfaces.node_runtime.LockstepNode` protocol).
"""

from __future__ import annotations

import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.graph_guard import SETTLE_S, GraphGuard, guard_clock
from map_interfaces.messages import STATE_READY, AlarmEvent, RunnerInfo
from map_interfaces.node_runtime import runner_left, writer_matched
from map_interfaces.params import ScenarioParam, declare, declare_scenario, reject_changes
from map_interfaces.stamp_buffer import StampBuffer
from map_interfaces.stamps import period_ns
from map_interfaces.values import ALARM_PRIORITY, BedAlarmKind


class LockstepPeer(Node, ABC):
    """One lockstep peer: the shared state and callbacks; a subclass supplies the step.

    Subclasses implement :meth:`missing_peers`, :meth:`_progress` (take whole steps out of
    ``buffer`` while they are complete) and :meth:`_info` (the node's ``*/info`` message), and
    may declare parameters of their own in :meth:`_declare_own`.
    """

    #: Said after "ready" in the log (the controller names its law).
    ready_note = ""

    def __init__(self, name: str, params: Sequence[ScenarioParam], streams: Sequence[str],
                 info_topic: str, **kwargs: Any) -> None:
        overrides = list(kwargs.pop("parameter_overrides", []))
        overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, True))
        super().__init__(name, parameter_overrides=overrides, **kwargs)
        self.scenario = declare_scenario(self, params)
        self.exit_on_complete = bool(declare(
            self, "exit_on_complete", True,
            "Exit when the runner reports the run finished [bool]."))
        self._declare_own()
        self.add_on_set_parameters_callback(reject_changes)  # after the last declaration
        self.h_s = self.scenario.control_period_s
        self.h_ns = period_ns(self.h_s)
        self.buffer = StampBuffer(streams)
        self.finished: str | None = None
        self.error: str | None = None
        self._ready = False
        self._early: tuple[RunnerInfo, float] | None = None  # a run's end seen before ready
        self.guard = GraphGuard(self, self._alarm,
                                max_rate_ml_per_h=self.scenario.pump.max_rate_ml_per_h)
        guard_clock(self, self.guard)
        self.info_topic = info_topic
        self.pub_info = self.create_publisher(DiagnosticArray, info_topic, w.INFO_QOS)
        self.pub_alarm = self.create_publisher(DiagnosticArray, n.ALARMS_TOPIC, w.EVENT_QOS)
        self.sub_runner = self.listen(n.RUNNER_INFO_TOPIC, self._on_runner_info, w.INFO_QOS)
        #: A subscription to a topic only the runner writes: no writer left (after readiness)
        #: means the runner is gone. ``scenario/step`` in the peers that read it.
        self.lifeline: Any = self.sub_runner

    def _declare_own(self) -> None:
        """Declare the node's own parameters (called before changes are refused)."""

    @abstractmethod
    def missing_peers(self) -> list[str]:
        """What is not matched yet, one text each (empty when the node may say ready)."""

    @abstractmethod
    def _progress(self) -> None:
        """Answer every step the buffer holds whole, in order."""

    @abstractmethod
    def _info(self, level: int, state: str) -> DiagnosticArray:
        """The node's latched ``*/info`` message for ``state`` at diagnostic ``level``."""

    def _publish_info(self, level: int, state: str) -> None:
        self.pub_info.publish(self._info(level, state))

    def listen(self, topic: str, on_value: Callable[[int, Any], None], qos: Any) -> Any:
        """Subscribe to ``topic``: ``on_value(key_ns, decoded value)`` for each well-formed
        message (:meth:`GraphGuard.door <map_interfaces.graph_guard.GraphGuard.door>`)."""
        return self.create_subscription(w.TOPICS[topic][0], topic,
                                        self.guard.door(topic, on_value), qos)

    def poll(self) -> None:
        """Called by the spin loop: announce readiness once every peer is matched and the graph
        is clear (and take the steps buffered meanwhile); stop on a second bed or a foreign
        publisher; leave with the runner."""
        if self._ready:
            self.finished = self.finished or runner_left(self.lifeline)
            if self.error is None and (problem := self.guard.poll()):
                self._fail(problem)
        elif self._early and time.monotonic() - self._early[1] > SETTLE_S:
            info = self._early[0]  # a run in this namespace ended before this node took part
            if info.state == "complete":
                self.finished = info.state
            else:  # e.g. the bed stopped because this node appeared: say why, in one line
                self._refuse(f"the run in namespace '{self.get_namespace()}' ended before this "
                             f"node took part ({info.state}: {info.reason})")
        elif (problem := self.guard.readiness()) is not None or not self.missing_peers():
            if problem:
                self._refuse(problem)
            elif problem is None and self._early is None:
                self._ready = True
                self.guard.start()
                self._publish_info(w.LEVEL_OK, STATE_READY)
                self.get_logger().info(f"ready{self.ready_note}: all peers matched")
                self._progress()

    def _refuse(self, text: str) -> None:
        """Do not start: one line on stderr, and the error on the latched info (the runner)."""
        print(f"{self.get_name()}: error: refusing to start: {text}", file=sys.stderr, flush=True)
        self.error = text
        self._publish_info(w.LEVEL_ERROR, f"refusing to start: {text}")

    def _keep(self, stream: str, ns: int, msg: Any) -> None:
        """A subscription callback: buffer ``msg`` for step ``ns`` (unless that step is done)."""
        if self.buffer.put(stream, ns, msg):
            self._progress()

    def _fail(self, text: str) -> None:
        """The run cannot go on here: log ``text`` and say it on ``*/info`` (the runner stops)."""
        self.error = text
        self.get_logger().error(text)
        self._publish_info(w.LEVEL_ERROR, text)

    def linger(self, failed: bool, min_s: float = 2.0, timeout_s: float = 4.0) -> None:
        """Before the process leaves: stay while a second bed is on the graph (its nodes must see
        this one, :meth:`GraphGuard.linger <map_interfaces.graph_guard.GraphGuard.linger>`);
        after an error (``failed``), give the latched info that says it at least ``min_s``
        (discovery of a runner that started with this node) and up to ``timeout_s`` of wall
        time to reach every runner reader (matched and acknowledged), so that the runner stops
        at once, naming the cause, instead of waiting for its watchdog."""
        self.guard.linger(min_s=0.0 if self.finished == "complete" and not failed else SETTLE_S)
        if not failed:
            return
        now = time.monotonic()
        least, end = now + min_s, now + timeout_s
        while (now < least or not writer_matched(self, self.pub_info, self.info_topic,
                                                 (n.RUNNER_NODE,))) and now < end:
            time.sleep(0.05)
            now = time.monotonic()
        self.pub_info.wait_for_all_acked(Duration(seconds=max(end - time.monotonic(), 0.1)))

    def _alarm(self, kind: BedAlarmKind, text: str) -> None:
        """Publish one of the graph guard's alarms on ``alarms``."""
        ns = max(self.buffer.floor_ns, 0)
        self.pub_alarm.publish(w.encode_alarm(ns, AlarmEvent(
            kind.value, ALARM_PRIORITY[kind].value, ns * 1e-9, self.get_name(), text)))

    def _on_runner_info(self, _ns: int, info: RunnerInfo) -> None:
        if (state := w.final_state_of(info)) is None:
            return
        if self._ready:
            self.finished = self.finished or state
        else:  # judged after SETTLE_S (poll): a second bed may show on the graph later
            self._early = self._early or (info, time.monotonic())
