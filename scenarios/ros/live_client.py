"""A minimal client of the Foxglove WebSocket protocol (v1), for the tests and the benchmark.

It speaks the protocol the way Foxglove and Lichtblick do (subprotocol ``foxglove.sdk.v1``):
reads ``serverInfo`` and ``advertise``, subscribes to the channels it is asked for as soon as they
are advertised, and keeps every binary message frame (opcode 1: subscription id, log time [ns],
payload) and time frame (opcode 2); it can also try what a viewer must not be able to do
(advertise a client channel, publish on it, ask for parameters or a service) so that a test can
show the server refuses. One reader thread; ``websockets`` (a dev dependency) is imported on use.
"""

from __future__ import annotations

import json
import re
import struct
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from scenarios.ros.live import SUBPROTOCOL

#: The runner's log line with the live view's address (scenarios.ros.live.open_live).
_URL_LINE = re.compile(r"live view \(Foxglove WebSocket, view only\): (ws://\S+)")
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02
OP_CLIENT_MESSAGE = 0x01
OP_SERVICE_CALL_REQUEST = 0x02


def live_url_from_log(log_path: str | Path, timeout_s: float = 60.0) -> str:
    """Wait until the runner's log names its live view's address; return it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            m = _URL_LINE.search(Path(log_path).read_text(errors="replace"))
        except OSError:
            m = None
        if m:
            return m.group(1)
        time.sleep(0.05)
    raise TimeoutError(f"no live-view address in {log_path} after {timeout_s:g} s")


class LiveClient:
    """Connect to ``url``, subscribe to ``topics`` (None: every channel), keep what arrives.

    ``messages[topic]`` is the list of ``(log_time_ns, payload)`` in arrival order; ``times``
    the server's time broadcasts [ns]; ``statuses`` its status messages (``op: status``).
    """

    def __init__(self, url: str, topics: Iterable[str] | None = None) -> None:
        self.url = url
        self.wanted = None if topics is None else set(topics)
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self.times: list[int] = []
        self.statuses: list[dict[str, Any]] = []
        self.other_ops: list[dict[str, Any]] = []
        self._subs: dict[int, str] = {}
        self._lock = threading.Lock()
        self._ws: Any = None
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self, timeout_s: float = 10.0) -> LiveClient:
        """Connect (retrying until ``timeout_s``) and start reading; wait for ``serverInfo``."""
        from websockets.sync.client import connect

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._ws = connect(self.url, subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                                   open_timeout=timeout_s, max_size=None).__enter__()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self._thread = threading.Thread(target=self._read, name="live-client", daemon=True)
        self._thread.start()
        self.wait_for(lambda: bool(self.server_info), timeout_s, "serverInfo")
        return self

    def _read(self) -> None:
        try:
            for frame in self._ws:
                if isinstance(frame, str):
                    self._on_json(json.loads(frame))
                elif frame[0] == OP_MESSAGE_DATA:
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    with self._lock:
                        self.messages[self._subs.get(sub, f"?{sub}")].append(
                            (log_time, bytes(frame[13:])))
                elif frame[0] == OP_TIME:
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])
        except Exception as exc:  # the connection closed: keep what arrived
            from websockets.exceptions import ConnectionClosedOK

            if not isinstance(exc, ConnectionClosedOK):
                self.error = exc

    def _on_json(self, msg: dict[str, Any]) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            new = []
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
                if self.wanted is None or ch["topic"] in self.wanted:
                    sub = len(self._subs) + 1
                    self._subs[sub] = ch["topic"]
                    new.append({"id": sub, "channelId": ch["id"]})
            if new:
                self.send_json({"op": "subscribe", "subscriptions": new})
        elif op == "status":
            self.statuses.append(msg)
        else:
            self.other_ops.append(msg)

    def send_json(self, msg: dict[str, Any]) -> None:
        self._ws.send(json.dumps(msg))

    def send_binary(self, data: bytes) -> None:
        self._ws.send(data)

    def try_publish(self, topic: str, encoding: str, schema_name: str, payload: bytes,
                    channel_id: int = 1) -> None:
        """What a viewer must not be able to do: advertise ``topic`` and send ``payload`` on it."""
        self.send_json({"op": "advertise", "channels": [{
            "id": channel_id, "topic": topic, "encoding": encoding, "schemaName": schema_name}]})
        self.send_binary(bytes([OP_CLIENT_MESSAGE]) + struct.pack("<I", channel_id) + payload)

    def try_calls(self) -> None:
        """Ask for parameters, set one, and call a service (by id 1)."""
        self.send_json({"op": "getParameters", "parameterNames": [], "id": "get"})
        self.send_json({"op": "setParameters", "parameters": [{"name": "x", "value": 1}],
                        "id": "set"})
        encoding = b"cdr"
        self.send_binary(bytes([OP_SERVICE_CALL_REQUEST]) + struct.pack(
            "<III", 1, 1, len(encoding)) + encoding + b"\x00\x01\x00\x00")

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str = "") -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f"live client: no {what or 'condition'} after {timeout_s:g} s")
            time.sleep(0.02)

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        with self._lock:
            return list(self.messages.get(topic, []))

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self) -> LiveClient:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
