"""Live view of a running bed over the Foxglove WebSocket protocol: view only, loopback by default.

With the runner parameter ``live`` (``map-testbed run --live``) the runner serves, from its own
process, a Foxglove WebSocket server (``foxglove-sdk``; Foxglove, Lichtblick or any client of the
protocol connect to ``ws://127.0.0.1:8765`` if they offer the subprotocol :data:`SUBPROTOCOL`, see
:data:`VIEWER_HINT`). Channels:

- every topic of the recording, under its fully qualified name, as the **same CDR bytes** the
  runner records, with the same ``ros2msg`` schema text
  (:func:`scenarios.ros.recording.message_definition`), so ROS-aware panels decode them;
- the derived JSON channels of :mod:`scenarios.ros.live_channels` (MAP in mmHg, infusion,
  scheduling, mode, alarms, metrics so far), built from each step's row.

Each message's log time is its sim-time stamp [ns] (as in the MCAP recording) and the server
broadcasts the sim time (``time`` capability), so the viewer's clock is the bed's ``/clock``.

Pacing: :class:`LiveView` sits beside :class:`scenarios.ros.recording.RunRecording`, which hands
it every message (``write``), and the runner hands it every row (``add``). Nothing here blocks or
waits for a viewer: a step is *shown* when at least ``1 / live_max_rate_hz`` wall seconds passed
since the last shown step (decided when the step's ``/clock`` goes out); the per-step messages
and rows of other steps are not sent (the recording and the CSV keep every one). Events
(``controller/mode``, ``alarms``), infos and the operator's requests are always sent, and the
last row is sent at the end. A paced run (``--real-time-factor``) slower than the limit shows
every step. A shown step's messages are kept until its row and then sent in one burst, with the
sim time (at most :data:`TIME_RATE_HZ` broadcasts per second): each burst wakes the SDK's sender
once (~40 us), where one wake per message would cost that for every message. Sending is
``Channel.log`` into the SDK, whose own threads serve the clients from a bounded backlog per
client (the oldest message is dropped when a client lags), so a slow viewer never slows the
lockstep.

Safety: the server is **view only**. It advertises the ``time`` capability only (no
``clientPublish``, ``parameters``, ``services``, ``connectionGraph``, ``assets``) and registers no
listener, so the SDK refuses a client's ``advertise``, message, parameter and service frames with
a status message; nothing a client sends reaches ROS (the server has no publisher, the runner's
publishers carry only its own ``/clock``, ``scenario/step``, ``runner/info`` and
``scenario/command_timeout``). It binds to 127.0.0.1 unless ``live_host`` says otherwise; any
other address is logged as a warning, since the protocol has no authentication.
"""

from __future__ import annotations

import ipaddress
import time
from collections.abc import Callable
from typing import Any

from map_interfaces import names as n
from map_interfaces.errors import NodeConfigError
from map_interfaces.scenario import Scenario
from scenarios.engine.closed_loop import StepRecord
from scenarios.ros.live_channels import (
    DERIVED_CHANNELS,
    row_messages,
    row_stamp_ns,
    running_metrics,
)
from scenarios.ros.lockstep import ANSWERS

#: Topics that carry one message per step: sent for shown steps only.
PER_STEP_TOPICS = frozenset({n.CLOCK_TOPIC, n.STEP_TOPIC, n.COMMAND_TIMEOUT_TOPIC,
                             *(t for t, _ in ANSWERS)})
DEFAULT_PORT = 8765
#: Most sim-time broadcasts per wall second (each costs ~0.1 ms in the SDK; a clock needs few) [1/s].
TIME_RATE_HZ = 10.0
#: Wall time given to the SDK to send the last messages before the server stops [s].
FLUSH_S = 0.2
#: WebSocket subprotocol a client must offer: the SDK's name of the Foxglove WebSocket protocol (v1).
#: foxglove-sdk 0.30.3 also accepts "foxglove.sdk.v1.1" and refuses every other offer with HTTP 400.
SUBPROTOCOL = "foxglove.sdk.v1"
#: The protocol's older name, which this server refuses (HTTP 400): what Lichtblick 1.21.0 and older
#: offer, and the default of the official client library (``@foxglove/ws-protocol`` 0.8.0,
#: ``FoxgloveClient.SUPPORTED_SUBPROTOCOL``).
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
#: Which viewers connect, in one line: printed by ``map-testbed run --live`` next to the address,
#: logged by the runner next to the URL, quoted by README and docs/ros.md (a test checks).
VIEWER_HINT = (f"viewers must offer the WebSocket subprotocol {SUBPROTOCOL} (the current Foxglove app, "
               f"Lichtblick 1.22.0 or later); Lichtblick 1.21 and older offer only "
               f"{LEGACY_SUBPROTOCOL} and are refused")


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class LiveView:
    """The runner's live sink: a Foxglove WebSocket server fed with the bed's messages and rows.

    Parameters
    ----------
    qualify:
        Relative topic -> fully qualified name (the runner's ``resolve_topic_name``).
    scenario:
        The run's scenario (control period; target band and threshold of the metrics).
    host, port:
        Address to bind (``port`` 0 = any free port; :attr:`port` tells which).
    max_rate_hz:
        Most steps shown per wall second; 0 = every step [1/s].
    name:
        Server name the viewer shows.
    """

    def __init__(self, qualify: Callable[[str], str], scenario: Scenario, *,
                 host: str = "127.0.0.1", port: int = DEFAULT_PORT, max_rate_hz: float = 100.0,
                 name: str = "map-testbed") -> None:
        import foxglove
        from foxglove import Channel, Context, Schema

        from map_interfaces.wire import TOPICS
        from scenarios.ros.recording import message_definition, ros_type_name

        if not host.strip():
            raise NodeConfigError("parameter 'live_host': must be an address to bind, got ''")
        self.scenario = scenario
        self.host = host
        self.min_interval_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        context = self._context = Context()  # kept: channels and server live in it
        try:
            self.server = foxglove.start_server(
                name=name, host=host, port=port, capabilities=[foxglove.Capability.Time],
                context=context)
        except RuntimeError as exc:
            reason = str(exc).removeprefix("FoxgloveError: ")
            param, value = (("live_port", port) if "in use" in reason or "denied" in reason
                            else ("live_host", host))
            raise NodeConfigError(f"parameter '{param}': must be a free TCP port on an address "
                                  f"of this machine ({reason}), got {value!r}") from None
        self.port: int = self.server.port
        schemas: dict[str, Any] = {}
        self.raw: dict[str, Any] = {}
        for topic, (msg_type, _qos) in TOPICS.items():
            type_name = ros_type_name(msg_type)
            if type_name not in schemas:
                schemas[type_name] = Schema(name=type_name, encoding="ros2msg",
                                            data=message_definition(type_name).encode())
            self.raw[topic] = Channel(qualify(topic), schema=schemas[type_name],
                                      message_encoding="cdr", context=context)
        self.derived = {ch.topic: Channel(qualify(ch.topic), message_encoding="json", schema=Schema(
            name=ch.schema_name, encoding="jsonschema", data=ch.schema_bytes()), context=context)
            for ch in DERIVED_CHANNELS}
        self.metrics = running_metrics(scenario)
        self.shown_steps = 0
        self._open = True  # messages before the first step (infos) are sent
        self._last_shown = self._last_time = -float("inf")
        self._unsent: StepRecord | None = None
        self._batch: list[tuple[str, int, bytes]] = []
        self._last_row: StepRecord | None = None
        self.closed = False

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def write(self, topic: str, ns: int, data: bytes) -> None:
        """One message as recorded (raw CDR, stamp [ns]): events and infos at once, the per-step
        topics of a shown step with its row (one burst per step wakes the SDK's sender once)."""
        if topic not in PER_STEP_TOPICS:
            self._log(topic, ns, data)
            return
        if topic == n.CLOCK_TOPIC:
            now = time.monotonic()
            self._open = now - self._last_shown >= self.min_interval_s
            if self._open:
                self._last_shown = now
                self.shown_steps += 1
        if self._open:
            self._batch.append((topic, ns, data))

    def _log(self, topic: str, ns: int, data: bytes) -> None:
        channel = self.raw.get(topic)
        if channel is not None and not self.closed:
            channel.log(data, log_time=ns)

    def add(self, rec: StepRecord) -> None:
        """One row: the metrics so far always, the derived messages on shown steps."""
        self.metrics.add(rec)
        self._last_row = rec
        if self._open:
            self._send(rec)
        else:
            self._unsent = rec

    def _send(self, rec: StepRecord | None) -> None:
        """The step's messages kept so far, its derived messages and (10 Hz) the sim time."""
        self._unsent = None
        batch, self._batch = self._batch, []
        for topic, ns, data in batch:
            self._log(topic, ns, data)
        if rec is None or self.closed:
            return
        ns = row_stamp_ns(rec, self.scenario)
        for ch, data in row_messages(rec, self.metrics.snapshot()):
            self.derived[ch.topic].log(data, log_time=ns)
        now = time.monotonic()
        if now - self._last_time >= 1.0 / TIME_RATE_HZ:
            self._last_time = now
            self.server.broadcast_time(ns)

    def close(self) -> None:
        """Send the last row if it was not shown, then stop the server."""
        if self.closed:
            return
        self._send(self._unsent)  # the last row if it was not shown, messages kept without a row
        if self._last_row is not None:  # the viewer's clock ends on the last row
            self.server.broadcast_time(row_stamp_ns(self._last_row, self.scenario))
        self.closed = True
        if any(ch.has_sinks() for ch in self.derived.values()):
            time.sleep(FLUSH_S)  # the SDK's threads send what is queued; stop() drops it
        self.server.stop()


class NoLiveView:
    """The sink when the live view is off: every call does nothing."""

    url = ""
    port = 0

    def write(self, topic: str, ns: int, data: bytes) -> None:
        pass

    def add(self, rec: StepRecord) -> None:
        pass

    def close(self) -> None:
        pass


def open_live(settings: Any, scenario: Scenario, qualify: Callable[[str], str],
              log: Any) -> LiveView | NoLiveView:
    """The runner's live sink from its parameters (``live``, ``live_host``, ``live_port``,
    ``live_max_rate_hz``); logs the URL (a warning for a non-loopback address)."""
    if not settings.live:
        return NoLiveView()
    view = LiveView(qualify, scenario, host=settings.live_host, port=settings.live_port,
                    max_rate_hz=settings.live_max_rate_hz,
                    name=f"map-testbed {qualify('map').rsplit('/', 1)[0] or '/'}")
    log.info(f"live view (Foxglove WebSocket, view only): {view.url}")
    log.info(f"live view: {VIEWER_HINT}")
    if not is_loopback(settings.live_host):
        log.warning(f"live view bound to {settings.live_host}: reachable from other machines, "
                    "without authentication (view only: no client can publish or call anything)")
    return view
