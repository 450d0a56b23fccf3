"""The live view's derived channels and the shipped Foxglove layout (no ROS, no server)."""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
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


# --- the shipped layout against the SDK's typed layout (foxglove.layouts) --------------------
# foxglove-sdk ships no JSON schema of a layout file and no parser: `foxglove.layouts` holds the
# typed dataclasses (generated from Foxglove's layout schema, "Version: 0.62.0" in 0.30.3) that
# build a layout and serialise it. Its panel configs are the configs an exported layout file
# holds, so each panel of ours is rebuilt from them, field by field against their type hints,
# and must serialise back to the same config; the panel tree becomes the SDK's split containers.
#: Keys of an exported layout's panel config that hold the panel's title (the SDK's panel `title`):
#: Foxglove's, and Lichtblick's since 1.15.0.
TITLE_KEYS = ("foxglovePanelTitle", "lichtblickPanelTitle")


def _sdk_panel_classes() -> dict[str, type]:
    """Panel type ('Plot', ...) -> the SDK's panel class."""
    import foxglove.layouts as fl

    kinds = {}
    for cls in vars(fl).values():
        if isinstance(cls, type) and issubclass(cls, fl.BasePanel) and cls is not fl.Panel \
                and dataclasses.is_dataclass(cls):
            kinds[cls()._to_dict()["panelType"]] = cls
    return kinds


def _typed(hint: Any, value: Any, where: str) -> Any:
    """``value`` checked against the SDK's type ``hint``, with its dataclasses built."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _typed(option, value, where)
            except AssertionError:
                pass
        raise AssertionError(f"{where}: {value!r} is not a {hint}")
    if origin is typing.Literal:
        assert value in args, f"{where}: {value!r} is not one of {args}"
        return value
    if origin is list:
        assert isinstance(value, list), f"{where}: not a list"
        return [_typed(args[0], v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        assert isinstance(value, dict), f"{where}: not an object"
        return {k: _typed(args[1], v, f"{where}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(hint):
        return _sdk_object(hint, value, where)
    if hint is Any:
        return value
    if hint is float:
        assert isinstance(value, int | float) and not isinstance(value, bool), f"{where}: {value!r}"
        return value
    assert hint in (bool, str, int, type(None)), f"{where}: no check for {hint}"
    assert type(value) is hint, f"{where}: {value!r} is not a {hint.__name__}"
    return value


def _sdk_object(cls: Any, data: Any, where: str) -> Any:
    """The SDK dataclass ``cls`` built from the camelCase object ``data``; every key must be one
    of its fields, and the object must serialise back to ``data``."""
    assert isinstance(data, dict), f"{where}: not an object"
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        name = "".join(f"_{c.lower()}" if c.isupper() else c for c in key)
        assert name in hints, f"{where}: {key!r} is not a field of the SDK's {cls.__name__}"
        kwargs[name] = _typed(hints[name], value, f"{where}.{key}")
    obj = cls(**kwargs)
    assert json.loads(obj.to_json()) == data, f"{where}: does not serialise back"
    return obj


def _sdk_content(node: Any, panels: dict[str, Any]) -> Any:
    """The mosaic tree of the layout file as the SDK's split containers."""
    import foxglove.layouts as fl

    if isinstance(node, str):
        return panels[node]
    first = node["splitPercentage"]
    return fl.SplitContainer(direction=node["direction"], items=[
        fl.SplitItem(proportion=first, content=_sdk_content(node["first"], panels)),
        fl.SplitItem(proportion=100 - first, content=_sdk_content(node["second"], panels))])


def _sdk_panels_in(content: dict[str, Any]) -> list[dict[str, Any]]:
    if content["type"] == "panel":
        return [content]
    return [p for item in content["items"] for p in _sdk_panels_in(item["content"])]


def test_layout_is_valid_for_the_sdks_typed_layout() -> None:
    import foxglove.layouts as fl

    layout = json.loads(LAYOUT_PATH.read_text(encoding="utf-8"))
    classes = _sdk_panel_classes()
    panels, configs = {}, {}
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        assert kind in classes, f"{panel_id}: the SDK has no panel {kind!r}"
        configs[panel_id] = config = dict(config)
        titles = {config.pop(key, None) for key in TITLE_KEYS}
        assert len(titles) == 1 and None not in titles, f"{panel_id}: one title under {TITLE_KEYS}"
        cls = classes[kind]
        typed_config = _sdk_object(typing.get_type_hints(cls)["config"], config, panel_id)
        panels[panel_id] = cls(config=typed_config, title=titles.pop())
    typed = fl.Layout(content=_sdk_content(layout["layout"], panels))
    placed = _sdk_panels_in(json.loads(typed.to_json())["content"])
    assert sorted(p["title"] for p in placed) == sorted(p.title for p in panels.values())
    assert sorted(json.dumps(p["config"], sort_keys=True) for p in placed) == sorted(
        json.dumps(c, sort_keys=True) for c in configs.values())
