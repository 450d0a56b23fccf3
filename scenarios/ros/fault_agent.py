"""Process-level fault injection for a three-process run: ``python -m scenarios.ros.fault_agent``.

Started by :class:`scenarios.ros.harness.Harness` (a fourth process) when the scenario has
process-level faults (``map_interfaces.scenario.PROCESS_FAULT_KINDS``). It follows sim time on
``/clock`` and, for each fault:

- ``controller_restart``: at ``start_s`` sends SIGKILL to the controller process (its pid is the
  ``controller_pid`` parameter) and writes ``kill <t>`` to ``events_file``; at
  ``start_s + duration_s`` writes ``restart <t>``: the harness then starts the controller again;
- ``intruder_publisher``: from ``start_s`` for ``duration_s`` publishes
  ``intruder_rate_ml_per_h`` on the pump's command topic at every tick, stamped with the tick
  (a naive intruder: it does not know the commander token; docs/safety.md).

The node is named ``fault_agent``; its command publisher exists only while the intruder fault is
active, so a run with only a restart fault has no extra commander on the graph.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.errors import NodeConfigError, ScenarioError
from map_interfaces.messages import InfusionCommand
from map_interfaces.node_runtime import run_node
from map_interfaces.params import declare
from map_interfaces.scenario import load_scenario


class FaultAgent(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(n.FAULT_AGENT_NODE, **kwargs)
        path = str(declare(self, "scenario_file", "", "Scenario with process-level faults."))
        self.controller_pid = int(declare(self, "controller_pid", 0,
                                          "Pid of the controller process to kill [-]."))
        self.events_file = str(declare(self, "events_file", "", "Where to write kill/restart "
                                       "events for the harness."))
        try:
            self.scenario = load_scenario(path)
        except ScenarioError as exc:
            raise NodeConfigError(f"parameter 'scenario_file': {exc}") from None
        self.faults = [f for f in self.scenario.faults if f.process_level]
        self.done: set[tuple[int, str]] = set()
        self.pub_intruder: Any = None
        self.finished: str | None = None
        self.error: str | None = None
        self.exit_on_complete = True
        self.sub_clock = self.create_subscription(Clock, n.CLOCK_TOPIC, self._on_clock,
                                                  w.RECORDER_QOS)
        self.sub_runner = self.create_subscription(DiagnosticArray, n.RUNNER_INFO_TOPIC,
                                                   self._on_runner_info, w.INFO_QOS)

    def poll(self) -> None:
        return None

    def linger(self, failed: bool) -> None:
        return None

    def _event(self, text: str) -> None:
        self.get_logger().warn(text)
        if self.events_file:
            with Path(self.events_file).open("a", encoding="utf-8") as f:
                f.write(text + "\n")

    def _once(self, i: int, what: str) -> bool:
        if (i, what) in self.done:
            return False
        self.done.add((i, what))
        return True

    def _on_clock(self, msg: Clock) -> None:
        ns = w.decode_clock(msg)
        t_s = ns * 1e-9
        for i, f in enumerate(self.faults):
            end = f.start_s + f.duration_s
            if f.kind == "controller_restart":
                if t_s >= f.start_s and self._once(i, "kill"):
                    if self.controller_pid > 0:
                        try:
                            os.kill(self.controller_pid, signal.SIGKILL)
                        except ProcessLookupError:
                            pass
                    self._event(f"kill {t_s:g}")
                if t_s >= end and self._once(i, "restart"):
                    self._event(f"restart {t_s:g}")
            elif f.kind == "intruder_publisher" and f.start_s <= t_s < end:
                if self.pub_intruder is None:
                    self.pub_intruder = self.create_publisher(JointState, n.INFUSION_TOPIC,
                                                              w.COMMAND_QOS)
                    self._event(f"intruder {t_s:g}")
                self.pub_intruder.publish(w.encode_infusion(ns, InfusionCommand(
                    f.intruder_rate_ml_per_h, "")))
            elif f.kind == "intruder_publisher" and t_s >= end and self.pub_intruder is not None:
                self.destroy_publisher(self.pub_intruder)
                self.pub_intruder = None
                self._event(f"intruder_gone {t_s:g}")

    def _on_runner_info(self, msg: DiagnosticArray) -> None:
        self.finished = self.finished or w.run_finished(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(FaultAgent, args, name=n.FAULT_AGENT_NODE)


if __name__ == "__main__":
    sys.exit(main())
