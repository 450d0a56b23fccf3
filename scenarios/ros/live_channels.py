"""The live view's derived channels, without rclpy: what a person plots, in the result folder's
units, and the finished-run file that carries them (``map-testbed foxglove DIR``).

The ROS topics travel to the viewer unchanged (CDR, ``ros2msg`` schemas, :mod:`scenarios.ros.live`);
beside them each step's row (:class:`scenarios.engine.closed_loop.StepRecord`, the row written to
``timeseries.csv``) is split into a few JSON channels with a JSON schema, so that a plot needs no
unit conversion (MAP in mmHg, not Pa) and no decoding of ``DiagnosticArray`` strings:

==================  ==========================================================================
channel (relative)  fields
==================  ==========================================================================
``live/map``        measured and true MAP, reference, output disturbance [mmHg]
``live/infusion``   commanded and delivered rate, u_a before the actuator filter [ml/h]
``live/scheduling`` true K, T, tau and the controller's estimates
``live/mode``       controller mode, saturation and clamp flags, integrator x_e [mmHg s]
``live/alarms``     alarms raised at the step, active injected faults
``live/metrics``    run metrics so far (:class:`scenarios.engine.running_metrics.MetricsSoFar`)
==================  ==========================================================================

Every field is named as its ``timeseries.csv`` column, floats are written with ``repr`` (exact),
NaN as ``null``; the log time of a step's messages is its sim-time stamp [ns], as in the MCAP
recording, so the shipped layout (:data:`LAYOUT_PATH`) shows a live bed and a finished run alike.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from map_interfaces.scenario import Scenario
from map_interfaces.stamps import period_ns, s_to_stamp
from scenarios.engine.closed_loop import StepRecord
from scenarios.engine.formatting import jsonable
from scenarios.engine.running_metrics import MetricsSoFar, RunningMetrics

#: The shipped Foxglove layout (plots, state transitions, metrics table) for the default namespace.
LAYOUT_PATH = Path(__file__).with_name("foxglove_layout.json")
#: Name of the finished-run file with the recording and the derived channels.
VIEW_FILE = "foxglove.mcap"
SCHEMA_PREFIX = "map_testbed/"

#: Description with unit of every row column and metric a derived channel carries.
FIELD_TEXT = {
    "t_s": "simulated time of the step [s]",
    "map_mmhg": "measured MAP, what the controller sees [mmHg]",
    "map_true_mmhg": "true MAP of the virtual patient [mmHg]",
    "reference_mmhg": "MAP reference [mmHg]",
    "output_disturbance_mmhg": "output disturbance d_o [mmHg]",
    "infusion_ml_per_h": "commanded infusion rate, held over the period [ml/h]",
    "delivered_ml_per_h": "rate the pump delivers (after pump faults) [ml/h]",
    "u_a_ml_per_h": "controller command before the actuator filter [ml/h]",
    "K_mmhg_h_per_ml": "true drug sensitivity K [mmHg h/ml]",
    "K_est_mmhg_h_per_ml": "K the controller is told [mmHg h/ml]",
    "T_s": "true lag T [s]", "T_est_s": "T the controller is told [s]",
    "tau_s": "true transport delay tau [s]", "tau_est_s": "tau the controller is told [s]",
    "mode": "controller mode (auto, manual, fallback, stopped, no_command, external)",
    "saturated": "the command hit a pump limit [0/1]",
    "scheduling_clamped": "the scheduling values were clamped to the design box [0/1]",
    "x_e_mmhg_s": "tracking-error integrator x_e [mmHg s]",
    "alarms": "alarm kinds raised at this step, '|'-separated ('' = none)",
    "faults": "injected faults active at this step, '|'-separated ('' = none)",
    "samples": "rows so far [-]",
    "iae_mmhg_s": "integral of |reference - true MAP| so far [mmHg s]",
    "time_in_band_fraction": "fraction of the rows so far within the target band [-]",
    "time_in_band_s": "time within the target band so far [s]",
    "time_below_hypotension_s": "time below the hypotension threshold so far [s]",
    "total_drug_ml": "drug infused so far [ml]",
    "infusion_variability_ml_per_h": "RMS of the rate change between rows so far [ml/h]",
    "max_infusion_ml_per_h": "highest commanded rate so far [ml/h]",
    "map_min_mmhg": "lowest true MAP so far [mmHg]", "map_max_mmhg": "highest true MAP so far [mmHg]",
    "non_auto_samples": "rows so far with the controller not in AUTO [-]",
    "alarms_raised": "alarms raised so far [-]",
}
_TEXT_FIELDS = frozenset({"mode", "alarms", "faults"})
_INT_FIELDS = frozenset({"saturated", "scheduling_clamped", "samples", "non_auto_samples",
                         "alarms_raised"})


@dataclass(frozen=True)
class DerivedChannel:
    """One JSON channel of the live view: relative topic, schema name, fields (row columns)."""

    topic: str
    schema_name: str
    title: str
    fields: tuple[str, ...]

    def json_schema(self) -> dict[str, Any]:
        def kind(name: str) -> Any:
            if name in _TEXT_FIELDS:
                return "string"
            return "integer" if name in _INT_FIELDS else ["number", "null"]
        return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": self.title,
                "type": "object", "required": list(self.fields),
                "properties": {f: {"type": kind(f), "description": FIELD_TEXT[f]}
                               for f in self.fields}}

    def schema_bytes(self) -> bytes:
        return json.dumps(self.json_schema(), separators=(",", ":")).encode()

    def encode(self, values: dict[str, Any]) -> bytes:
        """The JSON message of these fields from ``values`` (NaN and inf as null)."""
        return json.dumps(jsonable({f: values[f] for f in self.fields}), allow_nan=False,
                          separators=(",", ":")).encode()


MAP_CHANNEL = DerivedChannel("live/map", SCHEMA_PREFIX + "LiveMap", "MAP and reference [mmHg]", (
    "t_s", "map_mmhg", "map_true_mmhg", "reference_mmhg", "output_disturbance_mmhg"))
INFUSION_CHANNEL = DerivedChannel("live/infusion", SCHEMA_PREFIX + "LiveInfusion",
                                  "Infusion rate [ml/h]", (
                                      "t_s", "infusion_ml_per_h", "delivered_ml_per_h",
                                      "u_a_ml_per_h"))
SCHEDULING_CHANNEL = DerivedChannel(
    "live/scheduling", SCHEMA_PREFIX + "LiveScheduling", "Scheduling parameters, true and told", (
        "t_s", "K_mmhg_h_per_ml", "K_est_mmhg_h_per_ml", "T_s", "T_est_s", "tau_s", "tau_est_s"))
MODE_CHANNEL = DerivedChannel("live/mode", SCHEMA_PREFIX + "LiveMode", "Controller mode", (
    "t_s", "mode", "saturated", "scheduling_clamped", "x_e_mmhg_s"))
ALARMS_CHANNEL = DerivedChannel("live/alarms", SCHEMA_PREFIX + "LiveAlarms",
                                "Alarms raised and faults active", ("t_s", "alarms", "faults"))
METRICS_CHANNEL = DerivedChannel("live/metrics", SCHEMA_PREFIX + "LiveMetrics", "Metrics so far",
                                 tuple(f.name for f in dataclasses.fields(MetricsSoFar)))
#: The channels built from one row, then the metrics channel.
ROW_CHANNELS = (MAP_CHANNEL, INFUSION_CHANNEL, SCHEDULING_CHANNEL, MODE_CHANNEL, ALARMS_CHANNEL)
DERIVED_CHANNELS = (*ROW_CHANNELS, METRICS_CHANNEL)


def running_metrics(scenario: Scenario) -> RunningMetrics:
    """Metrics so far with the scenario's band and threshold (as the result folder's)."""
    return RunningMetrics(scenario.control_period_s, target_band_mmhg=scenario.target_band_mmhg,
                          hypotension_threshold_mmhg=scenario.hypotension_threshold_mmhg)


def row_messages(rec: StepRecord, metrics: MetricsSoFar | None
                 ) -> Iterator[tuple[DerivedChannel, bytes]]:
    """The derived messages of one row (and the metrics so far, when given)."""
    values = rec.__dict__
    for ch in ROW_CHANNELS:
        yield ch, ch.encode(values)
    if metrics is not None:
        yield METRICS_CHANNEL, METRICS_CHANNEL.encode(metrics.__dict__)


def row_stamp_ns(rec: StepRecord, scenario: Scenario) -> int:
    """The sim-time stamp [ns] of a row (the log time of its messages)."""
    h = scenario.control_period_s
    return s_to_stamp(rec.t_s, h, period_ns(h))


def records_of(run_dir: str | Path) -> list[StepRecord]:
    """The rows of a result folder's ``timeseries.csv`` as :class:`StepRecord`."""
    from scenarios.engine.results import TEXT_COLUMNS, read_timeseries

    series = read_timeseries(run_dir)
    columns = StepRecord.columns()
    n = len(series["t_s"]) if "t_s" in series else 0

    def cast(name: str, v: Any) -> Any:
        if name in TEXT_COLUMNS:
            return str(v)
        return int(v) if name in _INT_FIELDS else float(v)
    # columns appended later (the estimator's sd) keep their defaults in older folders
    present = [c for c in columns if c in series]
    return [StepRecord(**{c: cast(c, series[c][i]) for c in present}) for i in range(n)]


def write_view_file(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """``DIR/foxglove.mcap``: the run's ``recording.mcap`` plus the derived channels.

    The recording's schemas, channels and messages are copied byte for byte; the derived
    channels are rebuilt from ``timeseries.csv`` by the code the live view uses, so the shipped
    layout shows a finished run as it showed the live bed. Messages are merged in log-time
    order. Needs neither rclpy nor a server.
    """
    import heapq

    from mcap.reader import make_reader
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer

    from map_interfaces.scenario import parse_scenario
    from scenarios.engine.results import read_manifest

    run = Path(run_dir)
    target = Path(out) if out is not None else run / VIEW_FILE
    manifest = read_manifest(run)
    scenario = parse_scenario(manifest["scenario"], source=str(run / "manifest.json"))
    namespace = (manifest.get("ros") or {}).get("namespace", "") or ""
    metrics = running_metrics(scenario)
    derived: list[tuple[int, str, bytes]] = []
    for rec in records_of(run):
        metrics.add(rec)
        ns = row_stamp_ns(rec, scenario)
        derived += [(ns, ch.topic, data) for ch, data in row_messages(rec, metrics.snapshot())]
    with (run / "recording.mcap").open("rb") as src, target.open("wb") as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="", library="map-testbed scenarios.ros.live_channels")
        ids = {ch.topic: writer.register_channel(
            qualified(ch.topic, namespace), MessageEncoding.JSON,
            writer.register_schema(ch.schema_name, SchemaEncoding.JSONSchema, ch.schema_bytes()))
            for ch in DERIVED_CHANNELS}
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}

        def recorded() -> Iterator[tuple[int, int, bytes]]:
            for schema, channel, message in make_reader(src).iter_messages(log_time_order=True):
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                                schema.data)
                if channel.id not in channels:
                    channels[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding,
                        schemas.get(channel.schema_id, 0), dict(channel.metadata))
                yield message.log_time, channels[channel.id], message.data

        for ns, cid, data in heapq.merge(recorded(), ((ns, ids[t], d) for ns, t, d in derived),
                                         key=lambda m: m[0]):
            writer.add_message(cid, log_time=ns, data=data, publish_time=ns)
        writer.finish()
    return target


def qualified(topic: str, namespace: str) -> str:
    """Fully qualified name of a relative topic in ``namespace`` (as rclpy resolves it)."""
    if topic.startswith("/"):
        return topic
    return f"{namespace.rstrip('/')}/{topic}" if namespace not in ("", "/") else f"/{topic}"
