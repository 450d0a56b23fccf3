"""The live view against the official Foxglove WebSocket client library (``@foxglove/ws-protocol``
under node, ``foxglove_client/client.js``): the library's default subprotocol is refused, what
Lichtblick 1.22.0 and later offer connects, and on a real ``map-testbed run --live`` the values the
library's client decodes on ``/map`` (CDR, with the advertised ``ros2msg`` schema, as a viewer
does) and ``/live/map`` (JSON) are the run's ``timeseries.csv``.

Needs node and npm; the client's packages are installed from its lock file on first use
(``npm ci --prefix tests/scenarios/ros/foxglove_client``). Without node the tests skip, unless
``MAP_TESTBED_REQUIRE_NODE=1`` (``.ci/run``), which makes that a failure.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from map_interfaces.names import RUNNER_NODE
from map_interfaces.scenario import load_scenario
from map_interfaces.units import pa_to_mmhg
from scenarios.engine.results import read_timeseries
from scenarios.ros.live import LEGACY_SUBPROTOCOL, SUBPROTOCOL, VIEWER_HINT, LiveView
from scenarios.ros.live_channels import MAP_CHANNEL
from scenarios.ros.live_client import live_url_from_log

CLIENT_DIR = Path(__file__).with_name("foxglove_client")
LIBRARY = "@foxglove/ws-protocol"
REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def node_client() -> list[str]:
    """The command that runs the node client, its packages installed from the lock file.

    Without node (or npm) the tests skip, unless ``MAP_TESTBED_REQUIRE_NODE=1`` (``.ci/run`` sets
    it: CI must not skip them). Missing packages are installed once with ``npm ci``.
    """
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        why = ("node and npm are needed: the live-view conformance test runs the official "
               f"Foxglove client library ({LIBRARY}) under node")
        if os.environ.get("MAP_TESTBED_REQUIRE_NODE") == "1":
            pytest.fail(f"{why} (MAP_TESTBED_REQUIRE_NODE=1)", pytrace=False)
        pytest.skip(why)
    with open(CLIENT_DIR / ".install.lock", "w") as lock:  # one install at a time (xdist)
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (CLIENT_DIR / "node_modules" / LIBRARY / "package.json").is_file():
            res = subprocess.run([npm, "ci", "--prefix", str(CLIENT_DIR), "--no-audit",
                                  "--no-fund"], capture_output=True, text=True, timeout=600)
            if res.returncode != 0:
                pytest.fail(f"`npm ci --prefix {CLIENT_DIR.relative_to(REPO)}` failed: "
                            f"{res.stderr.strip()[-300:]}", pytrace=False)
    return [node, str(CLIENT_DIR / "client.js")]


def _args(url: str, offers: list[str], topics: tuple[str, ...] = (), *extra: str) -> list[str]:
    return ["--url", url, *(a for o in offers for a in ("--offer", o)),
            *(a for t in topics for a in ("--topic", t)), *extra]


def _events(stdout: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in stdout.splitlines() if line.strip()]


def _one(events: list[dict[str, Any]], kind: str) -> dict[str, Any]:
    found = [e for e in events if e["event"] == kind]
    assert len(found) == 1, (kind, events)
    return found[0]


@pytest.mark.parametrize("offers, connects", [
    (["default"], False),                       # the library's default: the old name only
    (["default", SUBPROTOCOL], True),           # what Lichtblick 1.22.0 and later offer
], ids=["library-default", "lichtblick-1.22"])
def test_which_subprotocol_offers_the_server_takes(node_client: list[str], offers: list[str],
                                                    connects: bool) -> None:
    scenario = load_scenario("paper_tracking").with_overrides(duration_s=10.0)
    view = LiveView(lambda t: t if t.startswith("/") else f"/{t}", scenario, port=0)
    try:
        proc = subprocess.run([*node_client, *_args(view.url, offers), "--exit-on-server-info",
                               "--timeout-s", "20"], capture_output=True, text=True, timeout=60)
    finally:
        view.close()
    events = _events(proc.stdout)
    hello = _one(events, "hello")
    assert hello["libraryVersion"] == "0.8.0"
    assert hello["defaultSubprotocol"] == LEGACY_SUBPROTOCOL  # the fact VIEWER_HINT states
    if connects:
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert _one(events, "open")["protocol"] == SUBPROTOCOL
        assert _one(events, "serverInfo")["capabilities"] == ["time"]
    else:
        assert proc.returncode == 1, proc.stdout + proc.stderr
        assert "Unexpected server response: 400" in _one(events, "error")["message"]
        assert not [e for e in events if e["event"] in ("open", "serverInfo")]


def _rows_by_ns(run_dir: Path) -> dict[int, dict[str, Any]]:
    series = read_timeseries(run_dir)
    return {int(round(t * 1e9)): {k: v[i] for k, v in series.items()}
            for i, t in enumerate(series["t_s"])}


@pytest.mark.ros
@pytest.mark.slow  # about 20 s: three processes start, 60 steps at 20 steps/s
def test_the_official_client_decodes_the_runs_values(node_client: list[str], short_scenario: Path,
                                                     tmp_path: Path) -> None:
    """``map-testbed run --live`` (paced, 60 steps) with the library's client subscribed to
    ``/map`` and ``/live/map``: every value it decodes is the CSV's for the same stamp."""
    out = tmp_path / "live"
    cmd = [sys.executable, "-m", "scenarios.cli", "run", str(short_scenario), "--out", str(out),
           "--controller", "pi", "--duration-s", "60", "--real-time-factor", "20", "--live",
           "--live-port", "0"]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as run:
        try:
            url = live_url_from_log(out / "logs" / f"{RUNNER_NODE}.log", 60.0)
            client = subprocess.run([*node_client, *_args(url, [SUBPROTOCOL], (
                "/map", "/live/map"), "--timeout-s", "120")], capture_output=True, text=True,
                timeout=180)
            _, stderr = run.communicate(timeout=180)
        finally:
            run.kill()
    assert run.returncode == 0, stderr
    assert f"map-testbed run: live view: {VIEWER_HINT}" in stderr  # next to the address line
    assert client.returncode == 0, client.stdout[-2000:] + client.stderr
    events = _events(client.stdout)
    assert _one(events, "open")["protocol"] == SUBPROTOCOL
    assert _one(events, "serverInfo")["capabilities"] == ["time"]
    advertised = {ch["topic"]: ch for e in events if e["event"] == "advertise"
                  for ch in e["channels"]}
    assert (advertised["/map"]["encoding"], advertised["/map"]["schemaEncoding"],
            advertised["/map"]["schemaName"]) == ("cdr", "ros2msg", "sensor_msgs/msg/FluidPressure")
    assert (advertised["/live/map"]["encoding"], advertised["/live/map"]["schemaEncoding"]) == (
        "json", "jsonschema")
    rows = _rows_by_ns(out)
    got: dict[str, list[tuple[int, Any]]] = {"/map": [], "/live/map": []}
    for e in events:
        if e["event"] == "message":
            got[e["topic"]].append((int(e["logTimeNs"]), e["data"]))
    for topic, messages in got.items():
        assert len(messages) >= 30, f"only {len(messages)} of 60 steps on {topic}"
        assert len({ns for ns, _ in messages}) == len(messages), topic
    for ns, msg in got["/map"]:  # sensor_msgs/FluidPressure [Pa], decoded by the viewer's reader
        stamp = msg["header"]["stamp"]
        assert stamp["sec"] * 10**9 + stamp["nanosec"] == ns
        assert msg["header"]["frame_id"] == "" and msg["variance"] == 0
        assert pa_to_mmhg(msg["fluid_pressure"]) == rows[ns]["map_mmhg"], ns  # bit for bit
    for ns, values in got["/live/map"]:  # JSON [mmHg]
        assert set(values) == set(MAP_CHANNEL.fields)
        for key in MAP_CHANNEL.fields:
            assert values[key] == rows[ns][key], (ns, key)
    times = [int(e["timestampNs"]) for e in events if e["event"] == "time"]
    assert times and max(times) == max(rows)  # the viewer's clock ends on the last row


def test_readme_and_docs_quote_the_viewer_hint() -> None:
    for doc in ("README.md", "docs/ros.md"):
        assert VIEWER_HINT in (REPO / doc).read_text(encoding="utf-8"), doc
