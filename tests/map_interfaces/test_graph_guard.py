"""The graph guard (map_interfaces.graph_guard, issue 19) with real nodes in ONE process and one
DDS domain: a second node of a bed name is refused in one line naming it, the topic and the
fix; a foreign publisher is named, before and during the run; a new controller is a restart only
just after a step without a command; malformed messages (also on /clock) are dropped, counted
and alarmed once per topic. The multi-process cases are in tests/scenarios/ros/test_beds.py."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.graph_guard import FIX, GraphGuard
from map_interfaces.messages import StepCommand
from map_interfaces.values import BedAlarmKind

pytestmark = pytest.mark.ros

SCENARIO = {"schema_version": 1, "name": "guard", "duration_s": 10.0, "seed": 3,
            "reference": [{"t_s": 0, "map_mmhg": 70}], "controllers": ["pi"]}


def _patient(context: Any, tmp_path: Path) -> Any:
    from rclpy.parameter import Parameter

    from map_patient_node.node import PatientNode

    path = tmp_path / "guard.yaml"
    path.write_text(yaml.safe_dump(SCENARIO), encoding="utf-8")
    return PatientNode(context=context,
                       parameter_overrides=[Parameter("scenario_file", value=str(path))])


def _until(cond: Any, what: str, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_a_second_node_of_a_bed_name_is_refused_in_one_line(
        context: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first, second = _patient(context, tmp_path), _patient(context, tmp_path)
    try:
        _until(lambda: first.guard.instances()[n.PATIENT_NODE] == 2, "both on the graph")
        first.poll()  # not ready: the graph is judged before anything else
        err = capsys.readouterr().err.strip()
        assert first.error is not None and not first._ready
        assert err == (f"map_patient_node: error: refusing to start: second bed in namespace '/' "
                       f"of ROS domain {context.get_domain_id()}: 2 nodes named "
                       f"'/map_patient_node' ('/patient/info' publishers: "
                       f"{first.guard.labels(n.PATIENT_INFO_TOPIC).split(': ', 1)[1]}); {FIX}")
        assert err.count("/map_patient_node (gid ") == 2
    finally:
        first.destroy_node()
        second.destroy_node()


def test_a_foreign_publisher_is_named_before_and_during_the_run(context: Any,
                                                                tmp_path: Path) -> None:
    from rclpy.node import Node

    patient = _patient(context, tmp_path)
    other = Node("console", context=context)
    try:
        assert patient.guard.readiness() is None  # nobody else publishes its control plane
        pub = other.create_publisher(JointState, n.STEP_TOPIC, w.STEP_QOS)
        _until(lambda: patient.guard.readiness() is not None and patient.guard.readiness() != "",
               "the console named on the graph")
        text = patient.guard.readiness()
        assert text is not None and text.startswith(
            "foreign publisher on '/scenario/step': /console (gid ")
        assert "(only this bed's scenario_runner_node may publish it); stop it, or " + FIX in text
        other.destroy_publisher(pub)
        _until(lambda: patient.guard.readiness() is None, "the console gone")
        patient.guard.start()
        assert patient.guard.check() is None
        other.create_publisher(JointState, n.COMMAND_TIMEOUT_TOPIC, w.STEP_QOS)
        _until(lambda: patient.guard.check() is not None, "a foreign publisher during the run")
        assert str(patient.guard.check()).startswith(
            "foreign publisher on '/scenario/command_timeout': /console (gid ")
    finally:
        patient.destroy_node()
        other.destroy_node()


def test_a_new_controller_is_a_restart_only_after_a_step_without_a_command(
        context: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rclpy.node import Node

    import map_interfaces.graph_guard as gg

    patient = _patient(context, tmp_path)
    controllers = [Node(n.CONTROLLER_NODE, context=context)]
    try:
        _until(lambda: patient.guard.instances()[n.CONTROLLER_NODE] == 1, "the controller")
        patient.guard.start()
        patient.guard.controller_silent()  # a step went on without a command: a restart comes
        controllers.append(Node(n.CONTROLLER_NODE, context=context))
        _until(lambda: patient.guard.instances()[n.CONTROLLER_NODE] == 2, "the restarted one")
        assert patient.guard.check() is None and patient.guard.baseline[n.CONTROLLER_NODE] == 2
        controllers.pop(0).destroy_node()  # the killed one leaves the graph (late)
        _until(lambda: patient.guard.check() is None
               and patient.guard.baseline[n.CONTROLLER_NODE] == 1, "the old one gone")
        monkeypatch.setattr(gg, "RESTART_WINDOW_S", 0.0)  # long after the last silent step
        controllers.append(Node(n.CONTROLLER_NODE, context=context))
        _until(lambda: patient.guard.instances()[n.CONTROLLER_NODE] == 2, "a second controller")
        text = patient.guard.check()
        assert text is not None and "a new node joined the run: 2 nodes named " \
            "'/lpv_controller_node' ('/controller/info' publishers: " in text and FIX in text
    finally:
        patient.destroy_node()
        for c in controllers:
            c.destroy_node()


def test_malformed_messages_are_dropped_counted_and_alarmed_once_per_topic(
        context: Any, tmp_path: Path) -> None:
    patient = _patient(context, tmp_path)
    alarms: list[tuple[BedAlarmKind, str]] = []
    patient.guard.alarm = lambda kind, text: alarms.append((kind, text))
    try:
        bad = JointState(name=list(StepCommand.__dataclass_fields__), position=[1.0])
        for _ in range(3):
            patient.sub_step.callback(bad)
        patient.sub_timeout.callback(w.joint_state(0, ["step_index"], [-1.0]))
        assert not patient.measured  # nothing malformed reached the step
        patient.sub_step.callback(w.encode_step(0, StepCommand(70.0, 0.0, 0)))
        patient._time_source._clock_sub.callback(Clock(clock=Time(sec=-1)))
        patient._time_source._clock_sub.callback(w.encode_clock(5 * 10**9))
        assert patient.guard.counts == {"/scenario/step": 3, "/scenario/command_timeout": 1,
                                        "/clock": 1}
        assert [k for k, _ in alarms] == [BedAlarmKind.MALFORMED_MESSAGE] * 3
        assert alarms[0][1].startswith("malformed message on '/scenario/step' dropped "
                                       "(JointState: 3 names but 1 positions); '/scenario/step' "
                                       "publishers: ")
        assert patient.measured and patient.k == 0  # the well-formed step was measured
        assert patient.get_clock().now().nanoseconds == 5 * 10**9  # a valid /clock still reads
        assert w.counts_of(w.counts_text(patient.guard.counts)) == patient.guard.counts
    finally:
        patient.destroy_node()


def test_the_guard_watches_only_the_control_plane() -> None:
    guard = GraphGuard(object(), lambda kind, text: None)
    for topic in w.TOPICS:
        guard.watch(topic)
    assert set(guard.topics) == set(n.PUBLISHER_OF) - {n.INFUSION_TOPIC}
    assert set(n.INFO_TOPIC_OF) == set(n.BED_NODES)
