"""The skeleton the lockstep peers share: patient, controller and estimator nodes (imports rclpy).

A peer answers the runner's steps in sim time (docs/ros.md, "Lockstep on simulated time"). It
declares the scenario and its read-only parameters, runs on the runner's ``/clock``
(``use_sim_time`` forced), keeps what arrives in a
:class:`~map_interfaces.stamp_buffer.StampBuffer` by stamp and moves on (``_progress``) whenever
a stream gets an item. It says ``waiting for peers`` on its latched ``*/info``, then ``ready``
once :meth:`~LockstepPeer.missing_peers` is empty, and it is done when ``runner/info`` reports
the run finished or the runner leaves the graph. :func:`map_interfaces.node_runtime.run_node`
drives it through ``poll`` (the :class:`~map_interfaces.node_runtime.LockstepNode` protocol).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.messages import STATE_READY
from map_interfaces.node_runtime import runner_left
from map_interfaces.params import ScenarioParam, declare, declare_scenario, reject_changes
from map_interfaces.stamp_buffer import StampBuffer
from map_interfaces.stamps import period_ns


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
        self.pub_info = self.create_publisher(DiagnosticArray, info_topic, w.INFO_QOS)
        self.sub_runner = self.create_subscription(DiagnosticArray, n.RUNNER_INFO_TOPIC,
                                                   self._on_runner_info, w.INFO_QOS)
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

    def poll(self) -> None:
        """Called by the spin loop: announce readiness once every peer is matched (and take the
        steps buffered meanwhile); leave with the runner."""
        if self._ready:
            self.finished = self.finished or runner_left(self.lifeline)
        elif not self.missing_peers():
            self._ready = True
            self._publish_info(w.LEVEL_OK, STATE_READY)
            self.get_logger().info(f"ready{self.ready_note}: all peers matched")
            self._progress()

    def _keep(self, stream: str, ns: int, msg: Any) -> None:
        """A subscription callback: buffer ``msg`` for step ``ns`` (unless that step is done)."""
        if self.buffer.put(stream, ns, msg):
            self._progress()

    def _fail(self, text: str) -> None:
        """The run cannot go on here: log ``text`` and say it on ``*/info`` (the runner stops)."""
        self.error = text
        self.get_logger().error(text)
        self._publish_info(w.LEVEL_ERROR, text)

    def _on_runner_info(self, msg: DiagnosticArray) -> None:
        self.finished = self.finished or w.run_finished(msg)
