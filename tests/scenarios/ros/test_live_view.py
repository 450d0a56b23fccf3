"""The live view's server in one process (no DDS): the recorded bytes and schemas reach a
Foxglove-protocol client, steps are decimated but events and the last row never are, a client
can neither publish nor call anything, and a bad address names its parameter."""

from __future__ import annotations

import functools
import json
import socket
from collections.abc import Iterator
from types import SimpleNamespace

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import FluidPressure

from map_interfaces import names as n
from map_interfaces import wire as w
from map_interfaces.errors import NodeConfigError
from map_interfaces.messages import AlarmEvent, MapSample
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.ros.live import LiveView, NoLiveView, is_loopback, open_live
from scenarios.ros.live_channels import DERIVED_CHANNELS
from scenarios.ros.live_client import LiveClient
from scenarios.ros.recording import message_definition

SCENARIO = load_scenario("paper_tracking").with_overrides(duration_s=30.0)
ROWS = simulate(SCENARIO, "pi").records


def qualify(topic: str) -> str:
    return topic if topic.startswith("/") else f"/{topic}"


@pytest.fixture
def view() -> Iterator[LiveView]:
    v = LiveView(qualify, SCENARIO, port=0, max_rate_hz=0.0)
    yield v
    v.close()


@functools.cache  # serialize_message leaves CDR padding bytes uninitialised: serialise once
def _map_bytes(k: int) -> bytes:
    ns = k * 10**9
    return serialize_message(w.encode_map(MapSample(ns, ns, ROWS[k].map_mmhg)))


def _wait_subscribed(client: LiveClient, v: LiveView) -> None:
    """Until the server has the client's subscriptions (messages before that go nowhere)."""
    client.wait_for(lambda: all(ch.has_sinks() for ch in (*v.raw.values(), *v.derived.values())),
                    5.0, "subscriptions")


def _step(v: LiveView, k: int) -> None:
    ns = k * 10**9
    v.write(n.CLOCK_TOPIC, ns, serialize_message(w.encode_clock(ns)))
    v.write(n.MAP_TOPIC, ns, _map_bytes(k))
    v.add(ROWS[k])


def test_channels_carry_the_recorded_bytes_and_schemas(view: LiveView) -> None:
    with LiveClient(view.url) as client:
        assert client.server_info["capabilities"] == ["time"]
        client.wait_for(lambda: "/live/metrics" in client.channels, 5.0, "advertise")
        ch = client.channels["/map"]
        assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == (
            "cdr", "ros2msg", "sensor_msgs/msg/FluidPressure")
        assert ch["schema"] == message_definition("sensor_msgs/msg/FluidPressure")
        assert {qualify(c.topic) for c in DERIVED_CHANNELS} <= set(client.channels)
        assert {qualify(t) for t in w.TOPICS} <= set(client.channels)
        _wait_subscribed(client, view)
        for k in range(5):
            _step(view, k)
        client.wait_for(lambda: len(client.received("/live/metrics")) == 5, 5.0, "rows")
        got = client.received("/map")
        assert [t for t, _ in got] == [k * 10**9 for k in range(5)]
        assert [d for _, d in got] == [_map_bytes(k) for k in range(5)]  # the same bytes
        assert w.decode_map(deserialize_message(got[3][1], FluidPressure)).map_mmhg == \
            ROWS[3].map_mmhg
        rows = [json.loads(d) for _, d in client.received("/live/map")]
        assert [r["map_mmhg"] for r in rows] == [ROWS[k].map_mmhg for k in range(5)]
        client.wait_for(lambda: bool(client.times), 5.0, "time")
        assert client.times[0] == 0  # the sim time, at most TIME_RATE_HZ broadcasts a second
        view.close()
        client.wait_for(lambda: client.times[-1] == 4 * 10**9, 5.0, "the last row's time")


def test_decimation_keeps_events_and_the_last_row() -> None:
    v = LiveView(qualify, SCENARIO, port=0, max_rate_hz=1e-6)  # only the first step is shown
    client = LiveClient(v.url).start()
    try:
        client.wait_for(lambda: "/live/map" in client.channels, 5.0, "advertise")
        _wait_subscribed(client, v)
        for k in range(10):
            _step(v, k)
        alarm = w.encode_alarm(5 * 10**9, AlarmEvent("map_low", "high", 5.0, "test", "low"))
        v.write(n.ALARMS_TOPIC, 5 * 10**9, serialize_message(alarm))
        assert v.shown_steps == 1
        v.close()  # sends the last row, which was not shown
        client.wait_for(lambda: len(client.received("/live/metrics")) == 2, 5.0, "last row")
    finally:
        client.close()
    assert [t for t, _ in client.received("/map")] == [0]
    assert [t for t, _ in client.received("/live/map")] == [0, 9 * 10**9]
    assert [t for t, _ in client.received("/alarms")] == [5 * 10**9]
    last = json.loads(client.received("/live/metrics")[-1][1])
    assert last["samples"] == 10  # the metrics saw every row


def test_a_client_cannot_publish_or_call_anything(view: LiveView) -> None:
    with LiveClient(view.url) as client:
        caps = set(client.server_info["capabilities"])
        assert not caps & {"clientPublish", "parameters", "parametersSubscribe", "services",
                           "connectionGraph", "assets"}
        client.try_publish("/infusion_rate", "cdr", "sensor_msgs/msg/JointState", b"\0\1\0\0")
        client.try_calls()
        client.wait_for(lambda: len(client.statuses) >= 4, 5.0, "refusals")
        text = " ".join(s["message"] for s in client.statuses)
        assert "does not support clientPublish" in text
        assert "does not support parameters" in text
        assert all(s["level"] == 2 for s in client.statuses)  # errors
        client.wait_for(lambda: bool(client.other_ops), 5.0, "service call failure")
        assert [(o["op"], o["message"]) for o in client.other_ops] == [
            ("serviceCallFailure", "Server does not support services")]


def test_a_taken_port_or_a_foreign_address_names_its_parameter() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(NodeConfigError, match=r"^parameter 'live_port': .*in use.*"):
            LiveView(qualify, SCENARIO, port=port)
    with pytest.raises(NodeConfigError, match=r"^parameter 'live_host': .*, got '192\.0\.2\.1'"):
        LiveView(qualify, SCENARIO, host="192.0.2.1", port=0)  # TEST-NET-1: not this machine
    with pytest.raises(NodeConfigError, match="^parameter 'live_host'"):
        LiveView(qualify, SCENARIO, host=" ", port=0)


def test_off_is_a_no_op_and_loopback_is_recognised() -> None:
    settings = SimpleNamespace(live=False)
    assert isinstance(open_live(settings, SCENARIO, qualify, None), NoLiveView)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")
