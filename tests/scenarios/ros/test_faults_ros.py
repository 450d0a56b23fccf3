"""Fault injection across processes: equal to in-process; pump watchdog and controller restart;
intruder publisher; latched mode/alarm topics and the operator interface; bad files."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from map_interfaces.errors import ScenarioError
from map_interfaces.names import CONTROLLER_NODE
from map_interfaces.scenario import load_scenario, resolve_scenario_path
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.ros.harness import Harness, run_scenario
from scenarios.studies.fault_table import (
    RECORDED_STEP_TOPICS,
    fault_scenarios,
    recording_counts,
    records_from_run,
    run_ros,
)

from .conftest import SHORT, write_scenario

pytestmark = pytest.mark.ros

#: Every in-process fault kind, one after the other, in one short run.
MULTI_FAULTS = [
    {"kind": "sensor_dropout", "start_s": 100, "duration_s": 20},
    {"kind": "nan_burst", "start_s": 160, "duration_s": 3},
    {"kind": "spike", "start_s": 200, "duration_s": 100, "spike_interval_s": 40},
    {"kind": "frozen_value", "start_s": 320, "duration_s": 40},
    {"kind": "pump_occlusion", "start_s": 400, "duration_s": 60, "delivered_fraction": 0.2},
    {"kind": "transducer_offset", "start_s": 480, "offset_mmhg": 8},
    {"kind": "scheduling_bias", "start_s": 520, "K_scale": 0.3, "tau_bias_s": -20},
]


def _assert_same_series(run_dir: Path, records: list[StepRecord]) -> None:
    got = records_from_run(run_dir)
    assert len(got) == len(records)
    for name in StepRecord.columns():
        a = [getattr(r, name) for r in got]
        b = [getattr(r, name) for r in records]
        if isinstance(b[0], str):
            assert a == b, name
            continue
        x, y = np.asarray(a, float), np.asarray(b, float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), name
        ok = ~np.isnan(x)
        assert np.max(np.abs(x[ok] - y[ok]), initial=0.0) <= 1e-9, name


@pytest.mark.parametrize("kind", ["pi", "lpv"])
def test_every_in_process_fault_across_processes_equals_simulate(kind: str,
                                                                 tmp_path: Path) -> None:
    path = write_scenario(tmp_path / "multi.yaml", name="multi_fault", duration_s=600.0,
                          seed=5, reference=[{"t_s": 0, "map_mmhg": 70},
                                             {"t_s": 20, "map_mmhg": 85}],
                          noise={"intensity_mmhg2_s": 0.05}, disturbances=[],
                          faults=MULTI_FAULTS)
    out = tmp_path / kind
    result = run_scenario(path, out, controller=kind, plots=False, timeout_s=180)
    assert result.ok, result.message
    reference = simulate(load_scenario(path), kind).records
    _assert_same_series(out, reference)
    kinds = {k for r in reference for k in r.faults.split("|") if k}
    assert kinds == {f["kind"] for f in MULTI_FAULTS}
    alarms = {k for r in reference for k in r.alarms.split("|") if k}
    assert {"stale_measurement", "non_finite_measurement", "spike", "frozen_signal"} <= alarms
    # the recording holds every step of every per-step topic: no sample lost
    counts = recording_counts(out)
    assert all(counts[t] == 600 for t in RECORDED_STEP_TOPICS), counts
    assert counts["infusion_rate[controller]"] == 600


def test_shipped_fault_scenario_across_processes(tmp_path: Path) -> None:
    """A shipped scenario, full length: same series as in-process and its criteria pass."""
    path = resolve_scenario_path("nan_burst")
    outcome = run_ros(path, "pi", tmp_path / "nan")
    assert outcome.passed, [c for c in outcome.checks if not c.passed]
    assert outcome.samples_lost == 0 and outcome.path == "ros2"
    _assert_same_series(tmp_path / "nan", simulate(load_scenario(path), "pi").records)


def test_process_level_scenarios_are_shipped_and_refused_in_process() -> None:
    kinds = {f.kind for p in fault_scenarios(include_process_level=True)
             for f in load_scenario(p).faults}
    assert {"controller_restart", "intruder_publisher"} <= kinds
    for name in ("controller_restart", "intruder_publisher"):
        with pytest.raises(ScenarioError, match="three-process run"):
            simulate(load_scenario(name), "pi")


def test_controller_killed_and_restarted(tmp_path: Path) -> None:
    path = resolve_scenario_path("controller_restart")
    out = tmp_path / "restart"
    outcome = run_ros(path, "pi", out)
    assert outcome.passed, [c for c in outcome.checks if not c.passed]
    rec = records_from_run(out)
    gap = [r for r in rec if r.mode == "no_command"]
    assert gap and gap[0].t_s >= 300.0 and outcome.commands_missing == len(gap)
    # the pump held the last rate for watchdog_s, then the safe rate, and said so
    before = next(r for r in reversed(rec) if r.t_s < gap[0].t_s)
    watchdog = next(r for r in gap if "pump_watchdog" in r.alarms)
    assert 5.0 <= watchdog.t_s - before.t_s <= 7.0
    assert all(r.delivered_ml_per_h == before.infusion_ml_per_h for r in gap
               if r.t_s < watchdog.t_s)
    assert all(r.delivered_ml_per_h == 20.0 for r in gap if r.t_s >= watchdog.t_s)
    # the restarted controller's first applied command equals the delivered rate: no jump (a
    # first answer that came after the step's timeout is re-synchronised at the next step)
    first = next(i for i, r in enumerate(rec) if "controller_resync" in r.alarms)
    assert rec[first].mode == "auto"
    assert abs(rec[first].infusion_ml_per_h - rec[first - 1].delivered_ml_per_h) < 1e-6
    assert (out / "logs" / f"{CONTROLLER_NODE}.restart1.log").exists()
    assert rec[-1].t_s == 899.0 and rec[-1].mode == "auto"


@pytest.mark.slow
@pytest.mark.parametrize(("name", "policy", "expected_ml_per_h"), [
    ("watchdog_hold", "hold", None), ("watchdog_stop", "stop", 0.0),
    ("intruder_safe_rate", "safe_rate", 20.0), ("intruder_stop", "stop", 0.0)])
def test_pump_policies(name: str, policy: str, expected_ml_per_h: float | None,
                       tmp_path: Path) -> None:
    """The watchdog actions and intruder actions: each a fault scenario whose criteria pass, plus
    an independent look at the rows."""
    scenario = load_scenario(name)
    assert policy in (scenario.pump.watchdog_action, scenario.pump.intruder_action)
    out = tmp_path / name
    outcome = run_ros(resolve_scenario_path(name), "pi", out)
    assert outcome.passed, [c for c in outcome.checks if not c.passed]
    rec = records_from_run(out)
    if name.startswith("watchdog"):
        i = next(i for i, r in enumerate(rec) if "pump_watchdog" in r.alarms)
        assert rec[i - 1].mode == "no_command"  # it fired in a silent run
        last = i
        while rec[last + 1].mode == "no_command":
            last += 1
        # the rate the pump had when its watchdog fired (the killed controller's last answer may
        # reach it in the first silent step, after the runner's grace)
        held = rec[i - 1].delivered_ml_per_h
        after = {r.delivered_ml_per_h for r in rec[i:last + 1]}
        assert after == {held if expected_ml_per_h is None else expected_ml_per_h}
    else:
        alarm = next(r for r in rec if "intruder_publisher" in r.alarms)
        during = {r.delivered_ml_per_h for r in rec if alarm.t_s <= r.t_s < 600.0}
        assert during == {expected_ml_per_h}
        # before the detection the pump applied the controller's own commands, never the intruder's
        assert all(r.delivered_ml_per_h == r.infusion_ml_per_h for r in rec if r.t_s < alarm.t_s)


def test_intruder_publisher_is_detected_and_ignored(tmp_path: Path) -> None:
    path = resolve_scenario_path("intruder_publisher")
    out = tmp_path / "intruder"
    outcome = run_ros(path, "pi", out)
    assert outcome.passed, [c for c in outcome.checks if not c.passed]
    from scenarios.ros.recording import read_messages

    msgs = read_messages(out / "recording.mcap")
    foreign = [m for t, _, m in msgs if t == "/infusion_rate"
               and not m.header.frame_id.startswith("lpv_controller_node:")]
    assert foreign and all(m.position[0] == 120.0 for m in foreign)  # it did publish
    alarms = [m for t, _, m in msgs if t == "/alarms"
              and m.status[0].name == "intruder_publisher"]
    assert alarms and alarms[0].status[0].level in (2, b"\x02")  # ERROR = high priority
    assert "fault_agent" in " ".join(m.status[0].message for m in alarms)


_CONSOLE = """
import rclpy, time
from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from map_interfaces import wire as rc
from map_interfaces.names import OPERATOR_TOPIC
rclpy.init(domain_id=DOMAIN)
n = rclpy.create_node("operator_console")
got = []
for topic in ("/controller/mode", "/alarms"):
    n.create_subscription(DiagnosticArray, topic, lambda m, t=topic: got.append((t, m)),
                          rc.EVENT_QOS)
p = n.create_publisher(KeyValue, OPERATOR_TOPIC, rc.COMMAND_QOS)

def spin(s):
    end = time.monotonic() + s
    while time.monotonic() < end:
        rclpy.spin_once(n, timeout_sec=0.02)

end = time.monotonic() + 15  # joined late: what arrives now was latched
while time.monotonic() < end and {t for t, _ in got} != {"/controller/mode", "/alarms"}:
    rclpy.spin_once(n, timeout_sec=0.02)
spin(0.5)
replayed = len(got)
p.publish(KeyValue(key="manual", value="12.5"))
spin(1.5)
p.publish(KeyValue(key="auto", value=""))
spin(0.3)
for t, m in got[:replayed]:
    s = m.status[0]
    print(t + "\t" + s.name + "\t" + s.message + "\t"
          + dict((kv.key, kv.value) for kv in s.values).get("reason", ""))
"""


def _env(domain_id: int) -> dict[str, str]:
    import os

    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def test_mode_and_alarms_latched_and_operator_requests(tmp_path: Path) -> None:
    """Late joiners get the mode history and the alarms; MANUAL / AUTO over a topic, bumpless."""
    path = write_scenario(tmp_path / "op.yaml", duration_s=600.0, disturbances=[],
                          faults=[{"kind": "nan_burst", "start_s": 5, "duration_s": 2}])
    out = tmp_path / "op"
    with Harness(path, out, controller="pi", real_time_factor=40.0, plots=False) as h:
        csv = out / "timeseries.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (csv.exists() and csv.stat().st_size > 0):
            time.sleep(0.1)
        console = subprocess.run(
            [sys.executable, "-c", _CONSOLE.replace("DOMAIN", str(h.domain_id))],
            capture_output=True, text=True, timeout=60, env=_env(h.domain_id))
        result = h.wait(120)
    assert result.ok, result.message
    replayed = [line.split("\t") for line in console.stdout.splitlines()]
    assert ["/controller/mode", "lpv_controller_node", "auto", "first valid measurement"] \
        in replayed, console.stdout + console.stderr
    assert any(r[:2] == ["/alarms", "non_finite_measurement"] for r in replayed), replayed
    rec = records_from_run(out)
    manual = [r for r in rec if r.mode == "manual"]
    assert manual and all(r.infusion_ml_per_h == 12.5 for r in manual)
    back = next(i for i, r in enumerate(rec) if r.t_s > manual[-1].t_s)
    assert rec[back].mode == "auto"
    assert abs(rec[back].infusion_ml_per_h - 12.5) < 1.0  # bumpless return to AUTO
    from scenarios.ros.recording import read_messages

    reasons = [m.status[0].values for t, _, m in read_messages(out / "recording.mcap")
               if t == "/controller/mode"]
    texts = [dict((kv.key, kv.value) for kv in v).get("reason", "") for v in reasons]
    assert "operator: manual 12.5 ml/h" in texts and "operator: auto" in texts


@pytest.mark.parametrize(("case", "needle"), [
    ("scenario_wrong_type", "duration_s"),
    ("scenario_schema_version", "schema_version"),
    ("gain_grid_not_json", "gain grid"),
    ("params_file_not_yaml", "params file"),
])
def test_bad_files_fail_at_start_with_one_message(case: str, needle: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    data = dict(SHORT)
    if case == "scenario_wrong_type":
        data["duration_s"] = "long"
    elif case == "scenario_schema_version":
        data["schema_version"] = 7
    elif case == "gain_grid_not_json":
        (tmp_path / "grid.json").write_text('{"schema_version": 1, "K": [1, 2', encoding="utf-8")
        data["controller"] = {"gain_grid": str(tmp_path / "grid.json")}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    if case == "params_file_not_yaml":
        (tmp_path / "p.yaml").write_text("a: [\n", encoding="utf-8")
        res = subprocess.run([sys.executable, "-m", "map_patient_node.node", "--ros-args",
                              "--params-file", str(tmp_path / "p.yaml")],
                             capture_output=True, text=True, timeout=60, env=_env(99))
    else:
        res = subprocess.run([str(Path(sys.executable).parent / "map-testbed"), "run",
                              str(path), "--out", str(out), "--controller", "lpv"],
                             capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    errors = [ln for ln in res.stderr.splitlines() if "error" in ln.lower()]
    assert errors and needle in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert not (out / "manifest.json").exists()  # nothing half-started
