"""Beds that cannot be confused (issue 19), with real processes over DDS: a second bed in one
namespace is refused with one line, a duplicate started mid-run stops the run (never complete)
naming it, namespaced beds in one domain are unaffected, a fuzzing publisher crashes nothing and
is named, and a runner that fails before its first step still leaves a folder."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.graph_guard import FIX
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.engine.results import read_manifest
from scenarios.ros.harness import MODULES, Harness
from scenarios.studies.fault_table import records_from_run

from .conftest import write_scenario
from .test_run import _max_abs_diff
from .test_stopping import wait_rows

pytestmark = pytest.mark.ros
FUZZER = str(Path(__file__).with_name("fuzzer.py"))
FIXES = ("-r __ns:=/bed2", "ROS_DOMAIN_ID")


def log_lines(out: Path) -> list[str]:
    return [ln for log in sorted((out / "logs").glob("*.log"))
            for ln in log.read_text(errors="replace").splitlines()]


def assert_names_duplicate_topic_and_fix(line: str) -> None:
    assert re.search(r"nodes named '/\w+'", line), line  # the duplicate
    assert re.search(r"'/[\w/]+/info' publishers: ", line), line  # the topic
    assert FIX in line and all(f in line for f in FIXES), line  # the fix


def same_rows(got: list[StepRecord], want: list[StepRecord]) -> None:
    """Every numeric column and the mode equal (alarms may differ: the pump names intruders)."""
    assert len(got) == len(want) > 0
    for name in StepRecord.columns():
        a, b = [getattr(r, name) for r in got], [getattr(r, name) for r in want]
        if name == "mode":
            assert a == b
        elif not isinstance(b[0], str):
            np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float), err_msg=name)


def test_two_beds_without_namespaces_are_refused(tmp_path: Path) -> None:
    """The slip of the issue: two beds started in one domain without namespaces, different
    laws. Neither runs; each says why in one line; the runners leave folders saying it."""
    path = write_scenario(tmp_path / "bed.yaml", duration_s=600.0)
    with Harness(path, tmp_path / "a", controller="pi", real_time_factor=50.0, plots=False) as a, \
            Harness(path, tmp_path / "b", controller="lpv", real_time_factor=50.0, plots=False,
                    domain_id=a.domain_id) as b:
        results = {"a": a.wait(90), "b": b.wait(90)}
    refused = []
    for bed, result in results.items():
        manifest = read_manifest(tmp_path / bed)
        assert result.returncode == 1, result.message
        assert manifest["complete"] is False and manifest["n_steps_written"] < 600
        assert "second bed in namespace '/'" in manifest["reason"], manifest["reason"]
        assert all(f in manifest["reason"] for f in FIXES), manifest["reason"]
        refused += [ln for ln in log_lines(tmp_path / bed)
                    if re.match(r"^\w+: error: refusing to start: ", ln)]
    # the bed started second never ran a step (the first one may have, if it was much faster)
    assert read_manifest(tmp_path / "b")["reason"].startswith("failed before start: ")
    assert read_manifest(tmp_path / "b")["n_steps_written"] == 0
    assert refused
    for line in refused:
        assert re.match(r"^\w+: error: refusing to start: second bed in namespace '/' of ROS "
                        r"domain \d+: ", line), line
        assert_names_duplicate_topic_and_fix(line)


def test_two_namespaced_beds_in_one_domain_equal_their_solo_runs(short_scenario: Path,
                                                                  tmp_path: Path) -> None:
    """docs/ros.md's several beds by hand: distinct namespaces in one domain do not disturb each
    other; each series equals the in-process run of its own law."""
    scenario = load_scenario(short_scenario)
    beds = {"pi": "/bed1", "lpv": "/bed2"}
    with Harness(short_scenario, tmp_path / "pi", controller="pi", namespace=beds["pi"],
                 record=False, plots=False) as a, \
            Harness(short_scenario, tmp_path / "lpv", controller="lpv", namespace=beds["lpv"],
                    record=False, plots=False, domain_id=a.domain_id) as b:
        results = {"pi": a.wait(120), "lpv": b.wait(120)}
    for kind, result in results.items():
        assert result.ok, result.message
        manifest = read_manifest(tmp_path / kind)
        assert manifest["complete"] is True and manifest["controller"] == kind
        assert manifest["ros"]["namespace"] == beds[kind]
        assert manifest["malformed_messages"] == {}
        diffs = _max_abs_diff(tmp_path / kind, simulate(scenario, kind).records)
        worst = max(diffs, key=lambda c: diffs[c])
        assert diffs[worst] <= 1e-9, f"{kind}: {worst} differs by {diffs[worst]}"


@pytest.mark.slow  # 12-17 s on 2 shared cores
def test_a_duplicate_started_mid_run_stops_the_run_naming_it(tmp_path: Path) -> None:
    path = write_scenario(tmp_path / "bed.yaml", duration_s=600.0)
    out = tmp_path / "run"
    with Harness(path, out, controller="pi", real_time_factor=50.0, plots=False) as h:
        wait_rows(out / "timeseries.csv", 20)
        log = tmp_path / "duplicate.log"
        with log.open("wb") as f:
            duplicate = subprocess.Popen(
                [sys.executable, "-m", MODULES[n.PATIENT_NODE], "--ros-args", "--params-file",
                 str(out / "logs" / f"{n.PATIENT_NODE}.params.yaml")], env=h.env,
                stdout=f, stderr=subprocess.STDOUT)
            try:
                result = h.wait(60)
                duplicate.wait(30)
            finally:
                if duplicate.poll() is None:
                    duplicate.kill()
        err = log.read_text()
    assert result.returncode == 1, result.message
    manifest = read_manifest(out)
    assert manifest["complete"] is False and 20 <= manifest["n_steps_written"] < 600
    reason = manifest["reason"]
    assert "second bed in namespace '/'" in reason and "'/map_patient_node'" in reason, reason
    assert all(f in reason for f in FIXES), reason
    # the duplicate refused in one line and never answered a step: the rows kept are the bed's
    assert duplicate.returncode == 1, err
    line = next(ln for ln in err.splitlines() if "error:" in ln)
    assert line.startswith("map_patient_node: error: refusing to start: "), err
    assert "second bed in namespace '/'" in line, line  # its own view, or the bed's reason
    assert_names_duplicate_topic_and_fix(line)
    rows = records_from_run(out)
    same_rows(rows, simulate(load_scenario(path), "pi").records[:len(rows)])


@pytest.mark.slow  # 12-17 s on 2 shared cores
def test_a_fuzzing_publisher_crashes_nothing_and_is_named(tmp_path: Path) -> None:
    """Malformed messages on every topic the nodes subscribe to (tests/scenarios/ros/fuzzer.py):
    first on those a foreign publisher may use (counted, alarmed, the bed goes on undisturbed),
    then on every topic (the run stops naming the foreign node). No traceback anywhere."""
    path = write_scenario(tmp_path / "bed.yaml", duration_s=600.0)
    out = tmp_path / "run"
    with Harness(path, out, controller="pi", real_time_factor=50.0, plots=False) as h:
        wait_rows(out / "timeseries.csv", 20)
        fuzz = subprocess.run([sys.executable, FUZZER, "1.5", "2.0"], env=h.env,
                              capture_output=True, text=True, timeout=90)
        result = h.wait(60)
    assert fuzz.returncode == 0, fuzz.stdout + fuzz.stderr
    logs = "\n".join(log_lines(out))
    assert "Traceback" not in logs and "Traceback" not in fuzz.stderr
    assert result.returncode == 1, result.message
    assert all(code in (0, 1) for code in result.node_returncodes.values()), result.message
    manifest = read_manifest(out)
    assert manifest["complete"] is False
    assert "/fuzzer (gid " in manifest["reason"], manifest["reason"]
    counts: dict[str, dict[str, int]] = manifest["malformed_messages"]
    assert counts[n.RUNNER_NODE]["/alarms"] > 0 and counts[n.RUNNER_NODE]["/infusion_rate"] > 0
    assert counts[n.PATIENT_NODE]["/infusion_rate"] > 0  # reported in its per-step status
    assert counts[n.CONTROLLER_NODE]["/controller/operator"] > 0
    assert "malformed message on '/infusion_rate' dropped" in logs and "/fuzzer (gid" in logs
    # until phase 2 (the control plane) the bed ran undisturbed: its rows are the in-process ones
    phase2_ns = int(next(ln for ln in fuzz.stdout.splitlines()
                         if ln.startswith("phase2")).split()[1])
    rows = [r for r in records_from_run(out) if r.t_s * 1e9 < phase2_ns]
    assert len(rows) > 30
    same_rows(rows, simulate(load_scenario(path), "pi").records[:len(rows)])


@pytest.mark.parametrize("case", ["impostor", "alone"])
def test_a_runner_that_fails_before_its_first_step_leaves_a_folder(
        case: str, short_scenario: Path, tmp_path: Path, ros_env: dict[str, str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The issue's foreign node with one malformed latched ``patient/info`` before the start (the
    runner names it), and a runner left alone (its ready timeout): a folder with the manifest."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context

    out = tmp_path / "run"
    domain = int(ros_env["ROS_DOMAIN_ID"])
    files = Harness(short_scenario, out, controller="pi", domain_id=domain,
                    ready_timeout_s=2.0 if case == "alone" else 30.0).write_params()
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    impostor: Any = None
    try:
        if case == "impostor":
            impostor = rclpy.create_node("impostor", context=ctx)
            impostor.create_publisher(DiagnosticArray, n.PATIENT_INFO_TOPIC,
                                      w.INFO_QOS).publish(DiagnosticArray())  # latched, no status
        runner = subprocess.run([sys.executable, "-m", MODULES[n.RUNNER_NODE], "--ros-args",
                                 "--params-file", str(files[n.RUNNER_NODE])], env=ros_env,
                                capture_output=True, text=True, timeout=90)
    finally:
        if impostor is not None:
            impostor.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert runner.returncode == 1, runner.stderr
    errors = [ln for ln in runner.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1 and "Traceback" not in runner.stderr, runner.stderr
    manifest = read_manifest(out)
    assert manifest["complete"] is False and manifest["n_steps_written"] == 0
    assert manifest["reason"].startswith("failed before start: "), manifest["reason"]
    assert errors[0] == f"scenario_runner_node: error: {manifest['reason'][21:]}"
    if case == "impostor":
        assert manifest["reason"].startswith("failed before start: foreign publisher on "
                                             "'/patient/info': /impostor (gid ")
        # its latched message is counted if it arrived before the runner named the publisher
        assert manifest["malformed_messages"] in ({}, {n.RUNNER_NODE: {"/patient/info": 1}})
    else:
        assert "nodes not ready after 2 s" in manifest["reason"]
