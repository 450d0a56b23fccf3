"""The live view on a real bed (three processes over DDS): a Foxglove-protocol client receives the
MAP the run wrote, a fast run with the view on and a client subscribed to everything gives the
series ``simulate`` gives, and nothing a client sends reaches the pump."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import FluidPressure

from map_interfaces import wire as w
from map_interfaces.messages import InfusionCommand
from map_interfaces.names import RUNNER_NODE
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.results import read_manifest, read_timeseries
from scenarios.ros.harness import Harness
from scenarios.ros.live_channels import running_metrics, write_view_file
from scenarios.ros.live_client import LiveClient, live_url_from_log
from scenarios.ros.recording import read_messages
from tests.scenarios.ros.test_run import _max_abs_diff

pytestmark = pytest.mark.ros
LIVE = {"live": True, "live_port": 0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rows_by_ns(run_dir: Path) -> dict[int, dict[str, object]]:
    series = read_timeseries(run_dir)
    return {int(round(t * 1e9)): {k: v[i] for k, v in series.items()}
            for i, t in enumerate(series["t_s"])}


def test_live_map_equals_the_timeseries_rows(short_scenario: Path, tmp_path: Path) -> None:
    """``map-testbed run --live``, paced: every MAP sample the client gets is the CSV's."""
    out, port = tmp_path / "live", _free_port()
    cmd = [sys.executable, "-m", "scenarios.cli", "run", str(short_scenario), "--out", str(out),
           "--controller", "pi", "--duration-s", "60", "--real-time-factor", "20", "--live",
           "--live-port", str(port)]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            client = LiveClient(f"ws://127.0.0.1:{port}",
                                ["/map", "/live/map", "/live/metrics", "/clock"]).start(60.0)
            stdout, stderr = proc.communicate(timeout=180)
        finally:
            proc.kill()
        client.close()
    assert proc.returncode == 0, stderr
    assert f"live view (view only) at ws://127.0.0.1:{port}" in stderr
    rows = _rows_by_ns(out)
    maps = client.received("/map")
    assert len(maps) >= 30, f"only {len(maps)} of 60 steps reached the client"
    for ns, data in maps:
        msg = deserialize_message(data, FluidPressure)
        assert w.header_ns(msg) == ns
        assert w.decode_map(msg).map_mmhg == rows[ns]["map_mmhg"]  # bit for bit
    derived = client.received("/live/map")
    assert len(derived) >= 30
    for ns, data in derived:
        values = json.loads(data)
        for key in ("t_s", "map_mmhg", "map_true_mmhg", "reference_mmhg"):
            assert values[key] == rows[ns][key], (ns, key)
    assert sorted(ns for ns, _ in client.received("/clock"))[-1] == max(rows)
    # the metrics table after the last row: the metrics of the whole CSV
    metrics = running_metrics(load_scenario(short_scenario).with_overrides(duration_s=60.0))
    from scenarios.ros.live_channels import records_of

    for rec in records_of(out):
        metrics.add(rec)
    last = json.loads(client.received("/live/metrics")[-1][1])
    assert last["samples"] == 60 and last["iae_mmhg_s"] == metrics.snapshot().iae_mmhg_s
    # the finished run, for the same layout: the recording's bytes plus the derived channels
    view = write_view_file(out)
    counts: dict[str, int] = {}
    with view.open("rb") as f:
        for _s, channel, message in make_reader(f).iter_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/live/map":
                assert json.loads(message.data)["map_mmhg"] == rows[message.log_time]["map_mmhg"]
    assert counts["/live/map"] == counts["/live/metrics"] == counts["/map"] == 60


def test_a_fast_run_with_a_viewer_is_unchanged_and_viewers_cannot_command(
        short_scenario: Path, tmp_path: Path) -> None:
    """No pacing, a client subscribed to every channel that also tries to publish a pump command
    and to call parameters and services: the series equals ``simulate``, the recording holds
    every step, the pump applied only the controller's commands."""
    out = tmp_path / "fast"
    with Harness(short_scenario, out, controller="pi", plots=False,
                 node_params={RUNNER_NODE: LIVE}) as h:
        client = LiveClient(live_url_from_log(h.logs[RUNNER_NODE])).start()
        intruder = InfusionCommand(120.0, "lpv_controller_node:0000000000000000")
        payload = serialize_message(w.encode_infusion(5 * 10**9, intruder))
        for channel_id in (1, 2):
            client.try_publish("/infusion_rate", "cdr", "sensor_msgs/msg/JointState", payload,
                               channel_id)
        client.try_calls()
        result = h.wait(120)
        client.close()
    assert result.ok, result.message
    caps = set(client.server_info["capabilities"])
    assert caps == {"time"}, caps
    refusals = " ".join(s["message"] for s in client.statuses)
    assert "does not support clientPublish" in refusals and "parameters" in refusals
    assert len(client.received("/live/map")) >= 1 and client.error is None
    # the lockstep results: exactly simulate's
    reference = simulate(load_scenario(short_scenario), "pi")
    diffs = _max_abs_diff(out, reference.records)
    assert max(diffs.values()) == 0.0, diffs
    # the recording: every step, and only the controller's own commands
    messages = read_messages(out / "recording.mcap")
    per_topic: dict[str, list[object]] = {}
    for topic, _, msg in messages:
        per_topic.setdefault(topic, []).append(msg)
    for topic in ("/clock", "/scenario/step", "/map", "/infusion_rate", "/pump/status"):
        assert len(per_topic[topic]) == 150, topic
    tokens = {m.header.frame_id for m in per_topic["/infusion_rate"]}  # type: ignore[attr-defined]
    assert len(tokens) == 1 and intruder.token not in tokens
    rates = [m.position[0] for m in per_topic["/infusion_rate"]]  # type: ignore[attr-defined]
    assert rates == list(read_timeseries(out)["infusion_ml_per_h"])
    assert read_manifest(out)["complete"] is True


def test_a_taken_live_port_fails_the_run_naming_the_parameter(short_scenario: Path,
                                                              tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with Harness(short_scenario, tmp_path / "taken", controller="pi",
                     node_params={RUNNER_NODE: {"live": True, "live_port": port}}) as h:
            result = h.wait(60)
    assert result.returncode == 2, result.message
    assert "parameter 'live_port'" in result.message and "in use" in result.message


def test_a_bad_live_port_on_the_command_line_is_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", "paper_tracking",
                           "--out", str(tmp_path / "x"), "--live", "--live-port", "70000"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--live-port: must be <= 65535, got 70000" in lines[0], proc.stderr
    assert not (tmp_path / "x").exists()

