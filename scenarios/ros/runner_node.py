"""ROS 2 scenario runner: ``scenario_runner_node`` - the lockstep master and recorder.

The only ``/clock`` publisher. Per step ``k`` it publishes ``/clock`` and ``scenario/step``, spins until it
holds every answer of the step (:mod:`scenarios.ros.lockstep`), writes the row the in-process loop would
write and records every message, as the CDR bytes that travelled, in ``recording.mcap`` (``live``: also
to a viewer, :mod:`scenarios.ros.live`). A wall-clock watchdog names a node that does not answer; with
``command_grace_s`` > 0 a silent controller does not stop the run (the pump decides).
``real_time_factor`` > 0 paces the steps (up to ``pace_until_s``). SIGINT or SIGTERM: recording
flushed, folder marked incomplete.
Its graph guard (:mod:`map_interfaces.graph_guard`) judges every control-plane topic: a second bed or a
foreign publisher stops the run (it is never marked complete); every message is decoded at the door
(:func:`map_interfaces.wire.receive`), a malformed one is dropped and counted in the manifest. A run that
fails before its first step still leaves a folder (its manifest says why).
"""

from __future__ import annotations

import contextlib
import functools
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rclpy.time import Time as RosTime
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.graph_guard import SETTLE_S
from map_interfaces.messages import STATE_WAITING, RunnerInfo, StepCommand
from map_interfaces.node_runtime import missing_publishers, missing_writers, run_node
from map_interfaces.params import RUNNER_PARAMS, declare, declare_scenario
from map_interfaces.scenario import Scenario
from map_interfaces.stamps import period_ns
from map_interfaces.stopping import Stopped, stop_signals_ignored
from scenarios.ros.intake import RunnerIntake
from scenarios.ros.live import open_live
from scenarios.ros.lockstep import (
    BEFORE_START,
    RUNNER_SETTINGS,
    Answers,
    RunFailed,
    RunnerSettings,
    await_answers,
    effective_scenario,
    final_state,
    open_result_writer,
    pace,
    ready_owners,
    spin_while,
)
from scenarios.ros.recording import RunRecording


class RunnerNode(Node):
    def __init__(self, **kwargs: Any) -> None:  # the runner's clock is set at each step
        super().__init__(n.RUNNER_NODE, **kwargs)
        self._ros_clock = self.get_clock()
        self._ros_clock._set_ros_time_is_active(True)  # type: ignore[attr-defined]
        self._ros_clock.set_ros_time_override(RosTime(nanoseconds=0))  # type: ignore[attr-defined]
        self.scenario = declare_scenario(self, RUNNER_PARAMS)
        self.settings = RunnerSettings(**{name: declare(self, name, default, text, lo=lo, hi=hi)
                                          for name, default, text, lo, hi in RUNNER_SETTINGS})
        self.n_command_timeouts = 0
        self.h_ns = period_ns(self.scenario.control_period_s)
        self.external = self.settings.external_controller  # '' = the shipped controller node
        self.answers = Answers(self.scenario, self.h_ns, external=bool(self.external))
        self.live = open_live(self.settings, self.scenario, self.resolve_topic_name, self.get_logger())
        self.recording = RunRecording(self.resolve_topic_name, live=self.live)
        self.writer: Any = None
        self.intake = RunnerIntake(self, self.scenario, self.answers, self.recording)
        self.infos, self.guard, self.subs = self.intake.infos, self.intake.guard, self.intake.subs

        pub = self.create_publisher
        self.pub_clock = pub(Clock, n.CLOCK_TOPIC, w.CLOCK_QOS)
        self.pub_step = pub(JointState, n.STEP_TOPIC, w.STEP_QOS)
        self.pub_info = pub(DiagnosticArray, n.RUNNER_INFO_TOPIC, w.INFO_QOS)
        self.pub_timeout = pub(JointState, n.COMMAND_TIMEOUT_TOPIC, w.STEP_QOS)
        self._publish_info(w.LEVEL_WARN, RunnerInfo(STATE_WAITING, self.scenario.name))

    def _publish(self, pub: Any, topic: str, msg: Any, ns: int) -> None:
        data = serialize_message(msg)
        pub.publish(data)
        self.recording.write(topic, ns, data)

    def _publish_info(self, level: int, info: RunnerInfo) -> None:
        ns = self.answers.now_ns
        self._publish(self.pub_info, n.RUNNER_INFO_TOPIC, w.encode_runner_info(ns, level, info), ns)

    # --- phases -----------------------------------------------------------------------
    def _missing_ready(self) -> list[str]:
        missing = [f"{o} ({self.infos[o].state if o in self.infos else 'not seen'})"
                   for o in ready_owners(self.scenario, bool(self.external))
                   if o not in self.infos or self.infos[o].state != "ready"]
        agent = any(f.process_level for f in self.scenario.faults)  # the fault agent follows /clock
        commander = self.external or n.CONTROLLER_NODE
        missing += missing_writers(
            [(self, self.pub_step, n.STEP_TOPIC, (n.PATIENT_NODE, commander)),
             (self, self.pub_timeout, n.COMMAND_TIMEOUT_TOPIC, (n.PATIENT_NODE,))]
            + [(self, self.pub_clock, n.CLOCK_TOPIC, (n.FAULT_AGENT_NODE,))] * agent)
        return missing + missing_publishers([(self.subs[t], t, o) for t, o in self.answers.expected])

    def _wait_ready(self, executor: Any) -> None:
        """Until every node is ready, its writers matched and the graph clear (a second bed or a
        foreign publisher: RunFailed)."""
        timeout_s = self.settings.ready_timeout_s
        deadline = time.monotonic() + timeout_s
        while True:
            problem, missing = self.guard.readiness(), self._missing_ready()
            if problem:
                raise RunFailed(problem)
            if problem is None and not missing:
                return self.guard.start()
            executor.spin_once(timeout_sec=0.05)
            self._check_node_errors()
            if time.monotonic() > deadline:
                raise RunFailed(f"nodes not ready after {timeout_s:g} s: waiting for "
                                + ("; ".join(missing) or "the name of a publisher"))

    def _check_node_errors(self) -> None:
        if problem := self.intake.verdict():
            raise RunFailed(problem)

    def _run_steps(self, executor: Any, scenario: Scenario) -> None:
        h, cfg = scenario.control_period_s, self.settings
        wall0 = time.monotonic()
        for k in range(scenario.n_steps):
            ns, t_s = k * self.h_ns, k * h
            pace(executor, wall0, t_s, cfg)
            self.answers.now_ns = ns
            self._ros_clock.set_ros_time_override(RosTime(nanoseconds=ns))  # type: ignore[attr-defined]
            reference = scenario.reference_at(t_s)
            self._publish(self.pub_clock, n.CLOCK_TOPIC, w.encode_clock(ns), ns)
            self._publish(self.pub_step, n.STEP_TOPIC, w.encode_step(
                ns, StepCommand(reference, scenario.disturbance_at(t_s), k)), ns)
            timed_out = await_answers(
                executor, self.answers, k, h, cfg, check=self._check_node_errors,
                on_timeout=functools.partial(self._command_timeout, ns, k),
                publishers=lambda t: self.count_publishers(self.resolve_topic_name(t)))
            if timed_out:  # a new controller node soon is its restart, not a second bed
                self.guard.controller_silent()
            record = self.answers.record(ns, reference, timed_out)
            self.writer.add(record)
            self.live.add(record)  # the live view's derived channels (a no-op when it is off)
            self.answers.done(ns)
            if k % 500 == 0:
                self._check_node_errors()

    def _command_timeout(self, ns: int, k: int) -> None:
        """The controller is silent: sim time goes on, the pump's watchdog decides."""
        self.n_command_timeouts += 1
        self._publish(self.pub_timeout, n.COMMAND_TIMEOUT_TOPIC, w.encode_command_timeout(ns, k),
                      ns)

    def run(self, executor: Any) -> int:
        """The runner's body: wait for the nodes, run every step, finish; exit code."""
        log = self.get_logger()
        try:
            log.info(f"waiting for {n.PATIENT_NODE} and {self.external or n.CONTROLLER_NODE} "
                     f"(namespace {self.get_namespace()})")
            self._wait_ready(executor)
            scenario, kind = effective_scenario(self.scenario, self.infos, self.external or
                                                self.settings.control_law, bool(self.external))
            self.writer = open_result_writer(self.settings, scenario, kind, self.get_namespace())
            out = self.writer.out_dir
            self.recording.start(out / "recording.mcap" if self.settings.record else None)
            log.info(f"running {scenario.name} / {kind}: {scenario.n_steps} steps -> {out}")
            wall0 = time.monotonic()
            self._run_steps(executor, scenario)
            wall = time.monotonic() - wall0
            self._check_node_errors()
            if problem := self.guard.check():  # the last word before "complete"
                raise RunFailed(problem)
        except RunFailed as exc:
            print(f"{n.RUNNER_NODE}: error: {exc}", file=sys.stderr, flush=True)
            self.finish(executor, False, f"error: {exc}" if self.writer else f"{BEFORE_START}{exc}")
            self.guard.linger(min_s=SETTLE_S)
            return 1
        self.finish(executor, True, "complete")
        log.info(f"complete: {scenario.n_steps} steps, {scenario.duration_s:g} s sim in {wall:.2f} s wall "
                 f"({scenario.duration_s / max(wall, 1e-9):.0f}x real time) -> {out}")
        return 0

    def interrupted(self, stop: Stopped) -> int:
        """A stop signal or a lost launcher: flush, mark the folder incomplete with the cause."""
        with stop_signals_ignored():  # a second signal must not leave the folder 'running'
            self.finish(None, False, stop.reason)
        print(f"{n.RUNNER_NODE}: {stop.reason}; result folder marked incomplete", file=sys.stderr)
        return stop.exit_code

    def crashed(self, exc: BaseException) -> None:
        """An unexpected error: flush, mark the folder incomplete with it (the traceback follows)."""
        with stop_signals_ignored():
            self.finish(None, False, ("" if self.writer else BEFORE_START)
                        + f"crashed: {type(exc).__name__}: {exc}")

    def finish(self, executor: Any, complete: bool, reason: str) -> None:
        """Flush the recording, finalize the folder, tell the nodes, give them time to leave.

        The folder is finalized even when closing the recording fails (the failure is logged); a
        run that failed before its first step gets one now (manifest, no rows)."""
        if self.writer is None and reason.startswith(BEFORE_START):
            kind = (self.external or self.settings.control_law
                    or getattr(self.infos.get(n.CONTROLLER_NODE), "controller", "") or "unknown")
            self.writer = open_result_writer(self.settings, self.scenario, kind,
                                             self.get_namespace(), before_start=True)
        rows = self.writer.rows if self.writer is not None else 0
        with contextlib.suppress(Exception):  # the context may be shut down already
            self._publish_info(w.LEVEL_OK if complete else w.LEVEL_ERROR, RunnerInfo(
                final_state(complete, reason), self.scenario.name, reason, rows))
        try:
            self.recording.close()
        except Exception as exc:  # the folder must still be finalized
            print(f"{n.RUNNER_NODE}: error: closing the recording failed: {exc}", file=sys.stderr)
        if self.writer is not None:
            self.writer.finalize(complete, reason, plots=self.settings.plots,
                                 extra={"malformed_messages": self.intake.malformed_counts()})
        if executor is not None and complete:
            spin_while(executor, lambda: self.pub_info.get_subscription_count() > 0, 3.0)


def main(args: list[str] | None = None) -> int:
    """Console script ``scenario_runner_node``; exit 0 complete, 1 failed, 2 config, 128 + signal."""
    return run_node(RunnerNode, args, name=n.RUNNER_NODE, body=lambda node, ex: node.run(ex),
                    on_interrupt=lambda node, stop: node.interrupted(stop),
                    on_crash=lambda node, exc: node.crashed(exc))


if __name__ == "__main__":
    sys.exit(main())
