"""ROS 2 scenario runner: ``scenario_runner_node`` - the lockstep master and recorder.

The runner is the only ``/clock`` publisher. Per step ``k`` (``t_k = k h``) it

1. publishes ``/clock`` = t_k and ``scenario/step`` (reference and output disturbance at t_k);
2. waits - spinning, never sleeping blindly - until it holds, all stamped t_k, the patient's
   ``map``, ``scheduling`` and ``patient/truth`` and the controller's ``infusion_rate`` and
   ``controller/status`` (buffered by stamp, not arrival order);
3. rebuilds the in-process row with :func:`scenarios.closed_loop.make_record` and streams it to the
   result folder (:class:`scenarios.results.ResultWriter`) and every message to
   ``recording.mcap``.

The row carries what the fault evaluation needs: the MAP sample the controller saw and its
stamp (``map``), the rate the pump delivered and the active faults (``pump/status``), and the
alarms of the controller and the pump.

A wall-clock watchdog (``watchdog_timeout_s``) names the node that failed to answer instead of
hanging. With ``command_grace_s`` > 0 (process-level fault scenarios: a controller that is
killed and restarted) a missing controller answer does not stop the run: after the grace the
runner publishes ``scenario/command_timeout`` for the step, the pump applies its own policy
(watchdog) in sim time and the row is written with mode ``no_command``.
``real_time_factor`` > 0 paces the steps (hardware in the loop); 0 runs as fast as the
answers come. Ctrl-C (SIGINT) or SIGTERM flushes the recording and marks the folder incomplete.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.time import Time as RosTime
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState

from lpv_controller_node.control import ControllerMode, ControlOutput
from map_patient_node.patient import Measurement, SchedulingParameters
from scenarios import closed_loop
from scenarios import ros_common as rc
from scenarios.recording import McapRecorder
from scenarios.ros_params import RUNNER_PARAMS, NodeConfigError, declare, declare_scenario
from scenarios.schema import Scenario, ScenarioError, parse_scenario

# (topic, type, owner) of what each step waits for.
_ANSWERS = (
    (rc.MAP_TOPIC, FluidPressure, rc.PATIENT_NODE),
    (rc.SCHEDULING_TOPIC, JointState, rc.PATIENT_NODE),
    (rc.TRUTH_TOPIC, JointState, rc.PATIENT_NODE),
    (rc.INFUSION_TOPIC, JointState, rc.CONTROLLER_NODE),
    (rc.CONTROLLER_STATUS_TOPIC, DiagnosticArray, rc.CONTROLLER_NODE),
    (rc.PUMP_STATUS_TOPIC, DiagnosticArray, rc.PATIENT_NODE),
)
_MEASURE_TOPICS = (rc.MAP_TOPIC, rc.SCHEDULING_TOPIC, rc.TRUTH_TOPIC)
_CONTROL_TOPICS = (rc.INFUSION_TOPIC, rc.CONTROLLER_STATUS_TOPIC)
#: Recorded only (latched event topics and the operator's requests).
_EVENTS = ((rc.CONTROLLER_MODE_TOPIC, DiagnosticArray, rc.EVENT_QOS),
           (rc.ALARMS_TOPIC, DiagnosticArray, rc.EVENT_QOS),
           (rc.OPERATOR_TOPIC, KeyValue, rc.COMMAND_QOS))
_PATIENT_SECTIONS = ("seed", "patient", "noise", "estimation", "pump")
_CONTROLLER_SECTIONS = ("controller",)


#: ``mode`` of a row whose step went on without a controller answer (command timeout).
NO_COMMAND = "no_command"


class RunFailed(RuntimeError):
    """The run cannot go on; the message names the node and the step."""


class RunnerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        # The runner *is* the time source: its clock is set directly at each step (no /clock
        # subscription to itself, which would cost a DDS delivery and a callback per step).
        super().__init__(rc.RUNNER_NODE, **kwargs)
        self._ros_clock = self.get_clock()
        self._ros_clock._set_ros_time_is_active(True)  # type: ignore[attr-defined]
        self._ros_clock.set_ros_time_override(RosTime(nanoseconds=0))  # type: ignore[attr-defined]
        self.scenario = declare_scenario(self, RUNNER_PARAMS)
        self.out_dir = str(declare(self, "out_dir", "",
                                   "Result folder; '' = results/<scenario>_<controller>_ros."))
        self.expected_kind = str(declare(
            self, "control_law", "", "Expected control law of the controller node; '' = any."))
        self.rtf = float(declare(self, "real_time_factor", 0.0,
                                 "Pacing: sim seconds per wall second; 0 = as fast as possible "
                                 "[-].", lo=0.0, hi=1e6))
        self.watchdog_s = float(declare(self, "watchdog_timeout_s", 10.0,
                                        "Wall time a node may take to answer one step [s].",
                                        lo=0.01, hi=3600.0))
        self.ready_timeout_s = float(declare(self, "ready_timeout_s", 60.0,
                                             "Wall time to wait for the other nodes [s].",
                                             lo=0.1, hi=3600.0))
        self.record = bool(declare(self, "record", True,
                                   "Write every topic to OUT_DIR/recording.mcap [bool]."))
        self.plots = bool(declare(self, "plots", True, "Draw the PNG plots at the end [bool]."))
        self.command_grace_s = float(declare(
            self, "command_grace_s", 0.0,
            "Wall time to wait for the controller's command before the step goes on without "
            "one (the pump's watchdog decides); 0 = a silent controller fails the run [s].",
            lo=0.0, hi=3600.0))
        self.n_command_timeouts = 0
        self.h_ns = rc.period_ns(self.scenario.control_period_s)
        self.infos: dict[str, dict[str, str]] = {}
        self.info_levels: dict[str, int] = {}
        self.answers: dict[str, dict[int, Any]] = {t: {} for t, _, _ in _ANSWERS}
        self.recorder: McapRecorder | None = None
        self.writer: Any = None
        self._channels: dict[str, int] = {}
        self._pending_raw: list[tuple[str, Any, int, bytes]] = []

        self.pub_clock = self.create_publisher(Clock, rc.CLOCK_TOPIC, rc.CLOCK_QOS)
        self.pub_step = self.create_publisher(JointState, rc.STEP_TOPIC, rc.STEP_QOS)
        self.pub_info = self.create_publisher(DiagnosticArray, rc.RUNNER_INFO_TOPIC, rc.INFO_QOS)
        self.pub_timeout = self.create_publisher(JointState, rc.COMMAND_TIMEOUT_TOPIC,
                                                 rc.STEP_QOS)
        self.subs = []
        for topic, msg_type, _ in _ANSWERS:
            self.subs.append(self.create_subscription(
                msg_type, topic, self._answer_cb(topic, msg_type), rc.RECORDER_QOS, raw=True))
        for topic, owner in ((rc.PATIENT_INFO_TOPIC, rc.PATIENT_NODE),
                             (rc.CONTROLLER_INFO_TOPIC, rc.CONTROLLER_NODE)):
            self.subs.append(self.create_subscription(
                DiagnosticArray, topic, self._info_cb(topic, owner), rc.RECORDER_INFO_QOS,
                raw=True))
        self.event_subs = [self.create_subscription(
            msg_type, topic, self._event_cb(topic, msg_type), qos, raw=True)
            for topic, msg_type, qos in _EVENTS]
        self._publish_info("waiting", rc.LEVEL_WARN, {})

    # --- callbacks (raw CDR: recorded as received, decoded once) -------------------------
    def _fq(self, topic: str) -> str:
        return self.resolve_topic_name(topic)

    def _keep_raw(self, topic: str, msg_type: Any, ns: int, data: bytes) -> None:
        if self.recorder is not None:
            cid = self._channels.get(topic)
            if cid is None:
                qos = next((q for t, _, q in _EVENTS if t == topic), None) or (
                    rc.INFO_QOS if topic.endswith("/info") else rc.STEP_QOS)
                cid = self._channels[topic] = self.recorder.channel(self._fq(topic), msg_type, qos)
            self.recorder.write(cid, ns, data)
        else:
            self._pending_raw.append((topic, msg_type, ns, data))

    def _answer_cb(self, topic: str, msg_type: Any) -> Any:
        store = self.answers[topic]

        def cb(data: bytes) -> None:
            msg = deserialize_message(data, msg_type)
            ns = rc.delivery_ns(msg)  # = the stamp, except for a re-sent MAP sample
            if topic == rc.INFUSION_TOPIC and msg.header.frame_id != self._token():
                # not the announced controller: recorded, never used as the step's command
                self._keep_raw(topic, msg_type, rc.stamp_ns(msg.header.stamp), data)
                return
            if ns >= self._now_ns:
                store[ns] = msg
            self._keep_raw(topic, msg_type, rc.stamp_ns(msg.header.stamp), data)
        return cb

    def _token(self) -> str:
        return self.infos.get(rc.CONTROLLER_NODE, {}).get("commander_token", "")

    def _event_cb(self, topic: str, msg_type: Any) -> Any:
        def cb(data: bytes) -> None:
            msg = deserialize_message(data, msg_type)
            ns = rc.stamp_ns(msg.header.stamp) if hasattr(msg, "header") else self._now_ns
            self._keep_raw(topic, msg_type, ns, data)
        return cb

    def _info_cb(self, topic: str, owner: str) -> Any:
        def cb(data: bytes) -> None:
            msg = deserialize_message(data, DiagnosticArray)
            self.infos[owner] = rc.diagnostic_values(msg)
            self.info_levels[owner] = rc.diagnostic_level(msg)
            self._keep_raw(topic, DiagnosticArray, self._now_ns, data)
        return cb

    _now_ns = 0

    def _publish(self, pub: Any, topic: str, msg_type: Any, msg: Any, ns: int) -> None:
        data = serialize_message(msg)
        pub.publish(data)
        self._keep_raw(topic, msg_type, ns, data)

    def _publish_info(self, state: str, level: int, values: dict[str, object]) -> None:
        self._publish(self.pub_info, rc.RUNNER_INFO_TOPIC, DiagnosticArray, rc.diagnostic(
            self._now_ns, rc.RUNNER_NODE, level, state,
            {"state": state, "scenario_name": self.scenario.name, **values}), self._now_ns)

    # --- phases -----------------------------------------------------------------------
    def _missing_ready(self) -> list[str]:
        missing = []
        for owner in (rc.PATIENT_NODE, rc.CONTROLLER_NODE):
            state = self.infos.get(owner, {}).get("state")
            if state != "ready":
                missing.append(f"{owner} ({state or 'not seen'})")
        if not rc.writer_matched(self, self.pub_step, rc.STEP_TOPIC,
                                 (rc.PATIENT_NODE, rc.CONTROLLER_NODE)):
            missing.append(f"'{rc.STEP_TOPIC}' readers (patient, controller)")
        if not rc.writer_matched(self, self.pub_timeout, rc.COMMAND_TIMEOUT_TOPIC,
                                 (rc.PATIENT_NODE,)):
            missing.append(f"'{rc.COMMAND_TIMEOUT_TOPIC}' reader (patient)")
        if any(f.process_level for f in self.scenario.faults) and not rc.writer_matched(
                self, self.pub_clock, rc.CLOCK_TOPIC, ("fault_agent",)):
            missing.append("fault_agent (process-level faults) on '/clock'")
        for sub, (topic, _, owner) in zip(self.subs, _ANSWERS, strict=False):
            if sub.get_publisher_count() < 1:
                missing.append(f"'{topic}' writer ({owner})")
        return missing

    def wait_ready(self, executor: SingleThreadedExecutor) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while True:
            executor.spin_once(timeout_sec=0.05)
            self._check_node_errors()
            missing = self._missing_ready()
            if not missing:
                return
            if time.monotonic() > deadline:
                raise RunFailed(f"nodes not ready after {self.ready_timeout_s:g} s: waiting for "
                                + "; ".join(missing))

    def _check_node_errors(self) -> None:
        for owner, level in self.info_levels.items():
            if level >= rc.LEVEL_ERROR:
                raise RunFailed(f"{owner} reported an error: {self.infos[owner].get('state')}")

    def effective_scenario(self) -> tuple[Scenario, str]:
        """The run's scenario: runner's timeline + patient's and controller's own sections."""
        data = self.scenario.model_dump(mode="json")
        patient = json.loads(self.infos[rc.PATIENT_NODE]["scenario_json"])
        control = json.loads(self.infos[rc.CONTROLLER_NODE]["scenario_json"])
        for name, other in ((rc.PATIENT_NODE, patient), (rc.CONTROLLER_NODE, control)):
            if other["control_period_s"] != data["control_period_s"]:
                raise RunFailed(f"{name} uses control_period_s = {other['control_period_s']} s, "
                                f"the runner {data['control_period_s']} s: start all nodes with "
                                "the same scenario and period")
        for key in _PATIENT_SECTIONS:
            data[key] = patient[key]
        for key in _CONTROLLER_SECTIONS:
            data[key] = control[key]
        data["patient"]["baseline_map_mmhg"] = patient["patient"]["baseline_map_mmhg"]
        kind = self.infos[rc.CONTROLLER_NODE].get("controller", "?")
        if self.expected_kind and kind != self.expected_kind:
            raise RunFailed(f"{rc.CONTROLLER_NODE} runs {kind!r}, the runner expects "
                            f"{self.expected_kind!r}")
        if patient.get("faults") != data.get("faults"):
            raise RunFailed(f"{rc.PATIENT_NODE} injects other faults than the runner's scenario: "
                            "start all nodes with the same scenario")
        try:
            return parse_scenario(data, source="effective scenario"), kind
        except ScenarioError as exc:
            raise RunFailed(str(exc)) from None

    def open_outputs(self, scenario: Scenario, kind: str) -> Path:
        from scenarios.results import ResultWriter

        out = Path(self.out_dir or f"results/{scenario.name}_{kind}_ros")
        ns = self.get_namespace()
        self.writer = ResultWriter(out, scenario, kind, path_kind="ros2-three-process", extra={
            "ros": {"namespace": ns, "recording": "recording.mcap" if self.record else None,
                    "real_time_factor": self.rtf}})
        if self.record:
            self.recorder = McapRecorder(out / "recording.mcap")
            for topic, msg_type, ns_, data in self._pending_raw:
                self._keep_raw(topic, msg_type, ns_, data)
        self._pending_raw.clear()
        return out

    def _missing_answers(self, ns: int, timed_out: bool = False) -> list[tuple[str, str]]:
        """Answers still missing for step ``ns``; after a command timeout, the patient's only."""
        return [(topic, owner) for topic, _, owner in _ANSWERS if ns not in self.answers[topic]
                and not (timed_out and topic in _CONTROL_TOPICS)]

    def _diagnose(self, k: int, missing: list[tuple[str, str]]) -> str:
        waits = False
        if any(t in _CONTROL_TOPICS for t, _ in missing) and not any(
                t in _MEASURE_TOPICS for t, _ in missing):
            # the pump's report follows the command: the controller is the one that is silent
            waits = any(t == rc.PUMP_STATUS_TOPIC for t, _ in missing)
            missing = [(t, o) for t, o in missing if t != rc.PUMP_STATUS_TOPIC]
        owners = sorted({o for _, o in missing}, key=lambda o: o != rc.PATIENT_NODE)
        culprit = owners[0]
        topics = [t for t, o in missing if o == culprit]
        gone = [t for t in topics if self.count_publishers(self._fq(t)) == 0]
        state = "its process is gone (no publisher left on " + ", ".join(
            f"'{t}'" for t in gone) + ")" if gone else "it is still on the graph but silent"
        msg = (f"watchdog: {culprit} did not answer step {k} (t = {k * self.scenario.control_period_s:g}"
               f" s) within {self.watchdog_s:g} s: missing " + ", ".join(f"'{t}'" for t in topics)
               + f"; {state}")
        if culprit == rc.PATIENT_NODE and rc.CONTROLLER_NODE in owners:
            msg += f" ({rc.CONTROLLER_NODE} waits for it)"
        if waits:
            msg += f" ({rc.PATIENT_NODE}'s pump waits for its command)"
        return msg

    def run_steps(self, executor: SingleThreadedExecutor, scenario: Scenario, kind: str) -> None:
        h = scenario.control_period_s
        wall0 = time.monotonic()
        n = scenario.n_steps
        for k in range(n):
            ns = k * self.h_ns
            t_s = k * h
            if self.rtf > 0.0:
                target = wall0 + t_s / self.rtf
                while (left := target - time.monotonic()) > 0:
                    executor.spin_once(timeout_sec=min(left, 0.1))
            self._now_ns = ns
            self._ros_clock.set_ros_time_override(  # type: ignore[attr-defined]
                RosTime(nanoseconds=ns))
            reference = scenario.reference_at(t_s)
            self._publish(self.pub_clock, rc.CLOCK_TOPIC, Clock, rc.clock_msg(ns), ns)
            self._publish(self.pub_step, rc.STEP_TOPIC, JointState, rc.joint_state(
                ns, rc.STEP_NAMES, (reference, scenario.disturbance_at(t_s), float(k))), ns)
            started = time.monotonic()
            deadline = started + self.watchdog_s
            timed_out = False
            while missing := self._missing_answers(ns, timed_out):
                executor.spin_once(timeout_sec=0.01 if self.command_grace_s else 0.05)
                now = time.monotonic()
                if (self.command_grace_s > 0 and not timed_out
                        and now - started > self.command_grace_s
                        and any(t in _CONTROL_TOPICS for t, _ in missing)
                        and not any(t in _MEASURE_TOPICS for t, _ in missing)):
                    # the controller is silent: sim time goes on, the pump's watchdog decides
                    timed_out = True
                    self.n_command_timeouts += 1
                    self._publish(self.pub_timeout, rc.COMMAND_TIMEOUT_TOPIC, JointState,
                                  rc.joint_state(ns, ("step_index",), (float(k),)), ns)
                    deadline = now + self.watchdog_s
                    continue
                if now > deadline:
                    self._check_node_errors()
                    raise RunFailed(self._diagnose(k, missing))
            self.writer.add(self._record(ns, reference, timed_out))
            for store in self.answers.values():  # late answers of past steps are never used
                for old in [n for n in store if n <= ns]:
                    del store[old]
            if k % 500 == 0:
                self._check_node_errors()

    def _record(self, ns: int, reference: float, timed_out: bool = False
                ) -> closed_loop.StepRecord:
        a = self.answers
        map_msg = a[rc.MAP_TOPIC][ns]
        sched = rc.named_values(a[rc.SCHEDULING_TOPIC][ns])
        truth = rc.named_values(a[rc.TRUTH_TOPIC][ns])
        pump = rc.diagnostic_values(a[rc.PUMP_STATUS_TOPIC][ns])
        h, h_ns = self.scenario.control_period_s, self.h_ns
        map_mmhg = rc.pa_to_mmhg(map_msg.fluid_pressure)
        meas = Measurement(truth["t_s"], map_mmhg, truth["map_true_mmhg"],
                           truth["output_disturbance_mmhg"], truth["K_mmhg_h_per_ml"],
                           truth["T_s"], truth["tau_s"])
        rho_hat = SchedulingParameters(sched["K_mmhg_h_per_ml"], sched["T_s"], sched["tau_s"])
        delivered = float(pump["delivered_ml_per_h"])
        pump_alarms = pump.get("alarms", "")
        command = a[rc.INFUSION_TOPIC].get(ns)
        status_msg = a[rc.CONTROLLER_STATUS_TOPIC].get(ns)
        if timed_out or command is None or status_msg is None:
            out = ControlOutput(meas.t_s, delivered, ControllerMode.STOPPED,
                                u_a_ml_per_h=math.nan, x_e_mmhg_s=math.nan,
                                measurement_valid=False)
            status: dict[str, str] = {}
        else:
            rate = rc.named_values(command)["infusion_rate_ml_per_h"]
            status = rc.diagnostic_values(status_msg)
            out = ControlOutput(meas.t_s, rate, ControllerMode(status["mode"]),
                                u_a_ml_per_h=float(status["u_a_ml_per_h"]),
                                x_e_mmhg_s=float(status["x_e_mmhg_s"]),
                                saturated=rc.parse_bool(status["saturated"]),
                                scheduling_clamped=rc.parse_bool(status["scheduling_clamped"]),
                                measurement_valid=rc.parse_bool(status["measurement_valid"]))
        alarms = "|".join(x for x in (status.get("alarms", ""), pump_alarms) if x)
        rec = closed_loop.make_record(
            meas, rho_hat, reference, out, map_mmhg=map_mmhg,
            map_stamp_s=rc.stamp_to_s(rc.stamp_ns(map_msg.header.stamp), h, h_ns),
            delivered_ml_per_h=delivered, faults=pump.get("faults", ""), alarms=alarms)
        if not status:
            rec = dataclasses.replace(rec, mode=NO_COMMAND)
        return rec

    def finish(self, executor: SingleThreadedExecutor | None, complete: bool, reason: str) -> None:
        """Flush the recording, finalize the folder, tell the nodes, give them time to leave."""
        state = "complete" if complete else ("failed" if "watchdog" in reason or "error" in reason
                                             else "incomplete")
        rows = self.writer.rows if self.writer is not None else 0
        try:
            self._publish_info(state, rc.LEVEL_OK if complete else rc.LEVEL_ERROR,
                               {"reason": reason, "n_steps_done": rows})
        except Exception:  # context already shut down
            pass
        if self.recorder is not None:
            self.recorder.close()
        if self.writer is not None:
            self.writer.finalize(complete, reason, plots=self.plots)
        if executor is not None and complete:
            deadline = time.monotonic() + 3.0
            while self.pub_info.get_subscription_count() > 0 and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)


def main(args: list[str] | None = None) -> int:
    """Console script ``scenario_runner_node``; exit 0 complete, 1 failed, 2 config, 130 Ctrl-C."""
    import signal

    signal.signal(signal.SIGTERM, rc._raise_interrupt)
    code = rc.init_rclpy(args, rc.RUNNER_NODE)
    if code:
        return code
    log = print
    node: RunnerNode | None = None
    executor: SingleThreadedExecutor | None = None
    try:
        try:
            node = RunnerNode()
        except (NodeConfigError, ScenarioError) as exc:
            print(f"scenario_runner_node: error: {exc}", file=sys.stderr, flush=True)
            return 2
        executor = rc.make_executor()
        executor.add_node(node)
        logger = node.get_logger()
        logger.info(f"waiting for {rc.PATIENT_NODE} and {rc.CONTROLLER_NODE} "
                    f"(namespace {node.get_namespace()})")
        node.wait_ready(executor)
        scenario, kind = node.effective_scenario()
        out = node.open_outputs(scenario, kind)
        logger.info(f"running {scenario.name} / {kind}: {scenario.n_steps} steps -> {out}")
        wall0 = time.monotonic()
        node.run_steps(executor, scenario, kind)
        wall = time.monotonic() - wall0
        node.finish(executor, True, "complete")
        logger.info(f"complete: {scenario.n_steps} steps, {scenario.duration_s:g} s sim in "
                    f"{wall:.2f} s wall ({scenario.duration_s / max(wall, 1e-9):.0f}x real time) "
                    f"-> {out}")
        return 0
    except RunFailed as exc:
        print(f"scenario_runner_node: error: {exc}", file=sys.stderr, flush=True)
        if node is not None:
            node.finish(executor, False, f"error: {exc}")
        return 1
    except KeyboardInterrupt:
        if node is not None:
            node.finish(None, False, "interrupted (SIGINT)")
        log("scenario_runner_node: interrupted; result folder marked incomplete",
            file=sys.stderr, flush=True)
        return 130
    finally:
        rc.teardown(executor, node)


if __name__ == "__main__":
    sys.exit(main())
