"""The live view's derived channels and the shipped Foxglove layout (no ROS, no server)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import pytest

from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.engine.results import ResultWriter
from scenarios.engine.running_metrics import MetricsSoFar
from scenarios.ros.live_channels import (
    DERIVED_CHANNELS,
    FIELD_TEXT,
    LAYOUT_PATH,
    MAP_CHANNEL,
    METRICS_CHANNEL,
    qualified,
    records_of,
    row_messages,
    row_stamp_ns,
    running_metrics,
)


def _rows(duration_s: float = 60.0, name: str = "paper_disturbance_noise") -> list[StepRecord]:
    return simulate(load_scenario(name).with_overrides(duration_s=duration_s), "pi").records


def test_every_field_is_a_column_or_a_metric_with_a_unit_text() -> None:
    known = set(StepRecord.columns()) | {f.name for f in dataclasses.fields(MetricsSoFar)}
    for ch in DERIVED_CHANNELS:
        assert ch.topic.startswith("live/") and ch.fields[0] == "t_s", ch.topic
        assert set(ch.fields) <= known, ch.topic
        schema = ch.json_schema()
        assert list(schema["properties"]) == list(ch.fields) == schema["required"]
        assert all(FIELD_TEXT[f] for f in ch.fields)
    assert {f.name for f in dataclasses.fields(MetricsSoFar)} == set(METRICS_CHANNEL.fields)


def test_messages_carry_the_row_exactly_and_nan_as_null() -> None:
    scenario = load_scenario("paper_disturbance_noise")
    rec = dataclasses.replace(_rows()[30], u_a_ml_per_h=math.nan)
    metrics = running_metrics(scenario)
    metrics.add(rec)
    out = {ch.topic: json.loads(data) for ch, data in row_messages(rec, metrics.snapshot())}
    assert set(out) == {ch.topic for ch in DERIVED_CHANNELS}
    assert out[MAP_CHANNEL.topic]["map_mmhg"] == rec.map_mmhg  # repr round-trips the double
    assert out["live/infusion"]["u_a_ml_per_h"] is None
    assert out["live/mode"]["mode"] == rec.mode and out["live/metrics"]["samples"] == 1
    assert row_stamp_ns(rec, scenario) == 30 * 10**9


def test_records_of_reads_back_the_csv(tmp_path: Path) -> None:
    scenario = load_scenario("paper_disturbance_noise").with_overrides(duration_s=60.0)
    rows = simulate(scenario, "pi").records
    writer = ResultWriter(tmp_path, scenario, "pi")
    for rec in rows:
        writer.add(rec)
    writer.finalize(True, plots=False)
    back = records_of(tmp_path)
    assert len(back) == len(rows)
    for a, b in zip(back, rows, strict=True):
        for name in StepRecord.columns():
            x, y = getattr(a, name), getattr(b, name)
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), name


def test_qualified_names_follow_the_namespace() -> None:
    assert qualified("live/map", "") == "/live/map"
    assert qualified("live/map", "/bed2") == "/bed2/live/map"
    assert qualified("/clock", "/bed2") == "/clock"


# --- the shipped layout --------------------------------------------------------------------
def _panel_ids(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    return _panel_ids(node["first"]) + _panel_ids(node["second"])


def _paths(config: dict[str, Any]) -> list[str]:
    paths = [p["value"] for p in config.get("paths", [])]
    return paths + ([config["topicPath"]] if "topicPath" in config else [])


def test_layout_panels_use_only_channels_the_bed_serves() -> None:
    from map_interfaces.wire import TOPICS

    layout = json.loads(LAYOUT_PATH.read_text(encoding="utf-8"))
    ids = _panel_ids(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"]), "every panel placed once, with a config"
    kinds = {i.split("!")[0] for i in ids}
    assert {"Plot", "StateTransitions", "Table", "RawMessages"} <= kinds
    derived = {qualified(ch.topic, ""): ch for ch in DERIVED_CHANNELS}
    raw = {qualified(t, "") for t in TOPICS}
    used = set()
    for panel, config in layout["configById"].items():
        assert config.get("foxglovePanelTitle"), panel
        for path in _paths(config):
            topic, _, field = path.partition(".")
            used.add(topic)
            if topic in derived:
                assert field in derived[topic].fields or "topicPath" in config, path
            else:
                assert topic in raw and not field, path
    assert {"/live/map", "/live/infusion", "/live/scheduling", "/live/mode", "/live/alarms",
            "/live/metrics"} <= used


@pytest.mark.parametrize("value", ["/live/map.map_mmhg", "/live/map.reference_mmhg",
                                   "/live/infusion.infusion_ml_per_h"])
def test_layout_plots_map_reference_and_infusion(value: str) -> None:
    layout = json.loads(LAYOUT_PATH.read_text(encoding="utf-8"))
    plotted = [p["value"] for k, c in layout["configById"].items() if k.startswith("Plot!")
               for p in c["paths"]]
    assert value in plotted
