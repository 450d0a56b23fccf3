"""MCAP recording of a run (ROS 2 profile, CDR messages, ``ros2msg`` schemas).

The runner writes every topic of the run to ``DIR/recording.mcap``: the messages it receives come
from *raw* subscriptions (the CDR bytes exactly as they travelled, like rosbag2 stores them), the
messages it publishes are serialised once and the same bytes are both published and recorded.
Schemas are the full ``.msg`` definitions with their dependencies, concatenated the way rosbag2
and Foxglove expect (``===...=== MSG: pkg/Type`` separators), read from the installed
``share/<pkg>/msg`` files.

Log and publish times are the message's sim-time stamp [ns] (the run's time axis), so a player
replays the run on its own clock; the header stamps carry the same value.

Chunks are small (:data:`CHUNK_BYTES`) and the file is flushed every :data:`FLUSH_EVERY` messages,
so a runner killed without a chance to close (SIGKILL) still leaves the messages of every
complete chunk; :func:`read_messages` reads such a file without its summary.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Protocol

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

_SEPARATOR = "=" * 80 + "\n"
CHUNK_BYTES = 128 * 1024
FLUSH_EVERY = 2000
_BUILTINS = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
             "int32", "uint32", "int64", "uint64", "string", "wstring"}


def _msg_file(pkg: str, name: str) -> Path:
    from ament_index_python.packages import get_package_share_directory

    try:
        share = Path(get_package_share_directory(pkg))
    except Exception:  # AMENT_PREFIX_PATH unset (PyPI wheels): the venv prefix holds share/
        import sys

        share = Path(sys.prefix) / "share" / pkg
    return share / "msg" / f"{name}.msg"


def _field_types(text: str, pkg: str) -> list[str]:
    """Non-builtin field types of a .msg text as ``pkg/Name``."""
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1]:
            continue  # constants: "byte OK=0"
        base = re.sub(r"\[.*\]$", "", parts[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in _BUILTINS:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        if "/" not in base:
            base = f"{pkg}/{base}"
        out.append(base.replace("/msg/", "/"))
    return out


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of ``pkg/msg/Name`` (or ``pkg/Name``) with its dependencies."""
    pkg, name = type_name.replace("/msg/", "/").split("/")
    main = _msg_file(pkg, name).read_text(encoding="utf-8")
    parts = [main.rstrip("\n") + "\n"]
    seen = {f"{pkg}/{name}"}
    queue = _field_types(main, pkg)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dpkg, dname = dep.split("/")
        text = _msg_file(dpkg, dname).read_text(encoding="utf-8")
        parts.append(f"{_SEPARATOR}MSG: {dep}\n{text.rstrip(chr(10))}\n")
        queue.extend(_field_types(text, dpkg))
    return "".join(parts)


def ros_type_name(msg_type: Any) -> str:
    """``pkg/msg/Name`` of a generated rclpy message class."""
    module = msg_type.__module__.split(".")[0]
    return f"{module}/msg/{msg_type.__name__}"


def _qos_yaml(qos: Any) -> str:
    """``offered_qos_profiles`` channel metadata in rosbag2's YAML form."""
    history = {"KEEP_LAST": 1, "KEEP_ALL": 2}.get(qos.history.name, 1)
    reliability = {"RELIABLE": 1, "BEST_EFFORT": 2}.get(qos.reliability.name, 1)
    durability = {"TRANSIENT_LOCAL": 1, "VOLATILE": 2}.get(qos.durability.name, 2)
    return (f"- history: {history}\n  depth: {qos.depth}\n  reliability: {reliability}\n"
            f"  durability: {durability}\n  deadline:\n    sec: 2147483647\n"
            "    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
            "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n"
            "    nsec: 4294967295\n  avoid_ros_namespace_conventions: false\n")


class McapRecorder:
    """Appends raw CDR messages to an MCAP file; :meth:`close` writes the summary (flush)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="map-testbed scenarios.ros.recording")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.count = 0
        self.closed = False

    def channel(self, topic: str, msg_type: Any, qos: Any = None) -> int:
        """Register (once) the channel of fully qualified ``topic`` carrying ``msg_type``."""
        if topic in self._channels:
            return self._channels[topic]
        type_name = ros_type_name(msg_type)
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                type_name, SchemaEncoding.ROS2, message_definition(type_name).encode())
            self._schemas[type_name] = schema_id
        metadata = {"offered_qos_profiles": _qos_yaml(qos)} if qos is not None else {}
        cid = self._writer.register_channel(topic, MessageEncoding.CDR, schema_id, metadata)
        self._channels[topic] = cid
        self._seq[cid] = 0
        return cid

    def write(self, channel_id: int, time_ns: int, data: bytes) -> None:
        if self.closed:
            return
        seq = self._seq[channel_id] = self._seq[channel_id] + 1
        self._writer.add_message(channel_id, log_time=time_ns, data=data,
                                 publish_time=time_ns, sequence=seq)
        self.count += 1
        if self.count % FLUSH_EVERY == 0:
            self._file.flush()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._file.close()


class MessageSink(Protocol):
    """What else gets every recorded message (the live view, :mod:`scenarios.ros.live`)."""

    def write(self, topic: str, ns: int, data: bytes) -> None: ...

    def close(self) -> None: ...


class RunRecording:
    """The runner's recording: raw CDR messages per topic, kept in memory until :meth:`open`.

    Messages that arrive before the result folder exists (readiness, latched infos) are kept and
    written first (:meth:`start`); channels are registered on first use with the topic's type and
    publisher QoS (:data:`map_interfaces.wire.TOPICS`), under the fully qualified topic name.
    ``live`` (a :class:`scenarios.ros.live.LiveView`) gets every message as it is written, the
    same bytes and stamp; :meth:`close` closes it too.
    """

    def __init__(self, qualify: Any, live: MessageSink | None = None) -> None:
        self._qualify = qualify
        self._live = live
        self._recorder: McapRecorder | None = None
        self._channels: dict[str, int] = {}
        self._pending: list[tuple[str, int, bytes]] = []
        self._off = False

    def start(self, path: str | Path | None) -> None:
        """Open ``path`` and write what was kept first; None: recording is off, forget it."""
        pending, self._pending = self._pending, []
        if path is None:
            self._off = True  # keep nothing from now on (the live view still gets every message)
            return
        self._recorder = McapRecorder(path)
        for topic, ns, data in pending:
            self._record(topic, ns, data)

    def write(self, topic: str, ns: int, data: bytes) -> None:
        if self._live is not None:
            self._live.write(topic, ns, data)
        self._record(topic, ns, data)

    def _record(self, topic: str, ns: int, data: bytes) -> None:
        if self._recorder is None:
            if not self._off:
                self._pending.append((topic, ns, data))
            return
        cid = self._channels.get(topic)
        if cid is None:
            from map_interfaces.wire import TOPICS

            msg_type, qos = TOPICS[topic]
            cid = self._channels[topic] = self._recorder.channel(self._qualify(topic), msg_type,
                                                                 qos)
        self._recorder.write(cid, ns, data)

    def close(self) -> None:
        if self._recorder is not None:
            self._recorder.close()
        if self._live is not None:
            self._live.close()


def read_messages(path: str | Path) -> list[tuple[str, int, Any]]:
    """Decode every message of an MCAP file: ``(topic, log_time_ns, ros_msg)`` in log order.

    A file cut short (its writer was killed) has no summary: its complete chunks are read in
    file order, and what follows the last complete record is ignored.
    """
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: list[tuple[str, int, Any]] = []
    with Path(path).open("rb") as f:
        try:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _s, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                out.append((channel.topic, message.log_time, decoded))
            return out
        except (McapError, EOFError):
            pass
        f.seek(0)
        out.clear()
        try:
            stream = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
            for _s, channel, message, decoded in stream.iter_decoded_messages(log_time_order=False):
                out.append((channel.topic, message.log_time, decoded))
        except (McapError, EOFError):
            pass  # the cut: everything before it is kept
    return sorted(out, key=lambda m: m[1])
