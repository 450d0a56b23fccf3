"""ROS 2 scenario runner: ``scenario_runner_node`` - the lockstep master and recorder.

The only ``/clock`` publisher. Per step ``k`` it publishes ``/clock`` and ``scenario/step``, spins until it
holds every answer of the step (:mod:`scenarios.ros.lockstep`), writes the row the in-process loop would
write and records every message, as the CDR bytes that travelled, in ``recording.mcap`` (``live``: also
to a viewer, :mod:`scenarios.ros.live`). A wall-clock watchdog names a node that does not answer; with
``command_grace_s`` > 0 a silent controller does not stop the run (the pump decides).
``real_time_factor`` > 0 paces the steps. SIGINT or SIGTERM: recording flushed, folder marked incomplete.
"""

from __future__ import annotations

import contextlib
import functools
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.time import Time as RosTime
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.messages import STATE_WAITING, RunnerInfo, StepCommand
from map_interfaces.node_runtime import missing_publishers, missing_writers, run_node
from map_interfaces.params import RUNNER_PARAMS, declare, declare_scenario
from map_interfaces.scenario import Scenario
from map_interfaces.stamps import period_ns
from map_interfaces.stopping import Stopped, stop_signals_ignored
from scenarios.ros.live import open_live
from scenarios.ros.lockstep import (
    ANSWERS,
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

#: The latched infos the runner decodes (readiness, token, scenario): topic -> owner.
_INFOS = {n.PATIENT_INFO_TOPIC: n.PATIENT_NODE, n.CONTROLLER_INFO_TOPIC: n.CONTROLLER_NODE,
          n.ESTIMATOR_INFO_TOPIC: n.ESTIMATOR_NODE}
#: Recorded only (latched event topics and the operator's requests).
_EVENTS = (n.CONTROLLER_MODE_TOPIC, n.ALARMS_TOPIC, n.OPERATOR_TOPIC)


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
        self.infos: dict[str, Any] = {}
        self.info_levels: dict[str, int] = {}
        self.live = open_live(self.settings, self.scenario, self.resolve_topic_name, self.get_logger())
        self.recording = RunRecording(self.resolve_topic_name, live=self.live)
        self.writer: Any = None

        pub = self.create_publisher
        self.pub_clock = pub(Clock, n.CLOCK_TOPIC, w.CLOCK_QOS)
        self.pub_step = pub(JointState, n.STEP_TOPIC, w.STEP_QOS)
        self.pub_info = pub(DiagnosticArray, n.RUNNER_INFO_TOPIC, w.INFO_QOS)
        self.pub_timeout = pub(JointState, n.COMMAND_TIMEOUT_TOPIC, w.STEP_QOS)
        raw = self.create_subscription
        self.subs = [raw(w.TOPICS[t][0], t, self._answer_cb(t), w.RECORDER_QOS, raw=True)
                     for t, _ in ANSWERS]
        others = [(t, w.RECORDER_INFO_QOS) for t in _INFOS] + [(t, w.TOPICS[t][1]) for t in _EVENTS]
        self.other_subs = [raw(w.TOPICS[t][0], t, self._other_cb(t), q, raw=True) for t, q in others]
        self._publish_info(w.LEVEL_WARN, RunnerInfo(STATE_WAITING, self.scenario.name))

    # --- callbacks (raw CDR: recorded as received, decoded once) -------------------------
    def _answer_cb(self, topic: str) -> Any:
        msg_type, decode = w.TOPICS[topic][0], w.DECODERS[topic]

        def cb(data: bytes) -> None:
            msg = deserialize_message(data, msg_type)
            value: Any = decode(msg)
            self.recording.write(topic, w.header_ns(msg), data)
            if topic == n.INFUSION_TOPIC and value.token != getattr(
                    self.infos.get(n.CONTROLLER_NODE), "commander_token", ""):
                return  # not the announced controller: recorded, never the step's command
            self.answers.put(topic, w.delivery_ns(msg), value)
        return cb

    def _other_cb(self, topic: str) -> Any:
        """Latched infos (decoded: readiness, token, scenario) and events: recorded."""
        msg_type = w.TOPICS[topic][0]

        def cb(data: bytes) -> None:
            msg = deserialize_message(data, msg_type)
            if (owner := _INFOS.get(topic)) is not None:
                self.infos[owner] = w.DECODERS[topic](msg)
                self.info_levels[owner] = w.diagnostic_level(msg)
            ns = w.header_ns(msg) if topic in _EVENTS and hasattr(msg, "header") else self.answers.now_ns
            self.recording.write(topic, ns, data)
        return cb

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
        return missing + missing_publishers([(sub, t, o) for sub, (t, o) in
                                             zip(self.subs, ANSWERS, strict=True)
                                             if (t, o) in self.answers.expected])

    def _wait_ready(self, executor: Any) -> None:
        timeout_s = self.settings.ready_timeout_s
        deadline = time.monotonic() + timeout_s
        while missing := self._missing_ready():
            executor.spin_once(timeout_sec=0.05)
            self._check_node_errors()
            if time.monotonic() > deadline:
                raise RunFailed(f"nodes not ready after {timeout_s:g} s: waiting for " + "; ".join(missing))

    def _check_node_errors(self) -> None:
        for owner, level in self.info_levels.items():
            if level >= w.LEVEL_ERROR:
                raise RunFailed(f"{owner} reported an error: {self.infos[owner].state}")

    def _run_steps(self, executor: Any, scenario: Scenario) -> None:
        h, cfg = scenario.control_period_s, self.settings
        wall0 = time.monotonic()
        for k in range(scenario.n_steps):
            ns, t_s = k * self.h_ns, k * h
            pace(executor, wall0, t_s, cfg.real_time_factor)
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
        except RunFailed as exc:
            print(f"{n.RUNNER_NODE}: error: {exc}", file=sys.stderr, flush=True)
            self.finish(executor, False, f"error: {exc}")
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
            self.finish(None, False, f"crashed: {type(exc).__name__}: {exc}")

    def finish(self, executor: Any, complete: bool, reason: str) -> None:
        """Flush the recording, finalize the folder, tell the nodes, give them time to leave.

        The folder is finalized even when closing the recording fails (the failure is logged)."""
        rows = self.writer.rows if self.writer is not None else 0
        with contextlib.suppress(Exception):  # the context may be shut down already
            self._publish_info(w.LEVEL_OK if complete else w.LEVEL_ERROR, RunnerInfo(
                final_state(complete, reason), self.scenario.name, reason, rows))
        try:
            self.recording.close()
        except Exception as exc:  # the folder must still be finalized
            print(f"{n.RUNNER_NODE}: error: closing the recording failed: {exc}", file=sys.stderr)
        if self.writer is not None:
            self.writer.finalize(complete, reason, plots=self.settings.plots)
        if executor is not None and complete:
            spin_while(executor, lambda: self.pub_info.get_subscription_count() > 0, 3.0)


def main(args: list[str] | None = None) -> int:
    """Console script ``scenario_runner_node``; exit 0 complete, 1 failed, 2 config, 128 + signal."""
    return run_node(RunnerNode, args, name=n.RUNNER_NODE, body=lambda node, ex: node.run(ex),
                    on_interrupt=lambda node, stop: node.interrupted(stop),
                    on_crash=lambda node, exc: node.crashed(exc))


if __name__ == "__main__":
    sys.exit(main())
