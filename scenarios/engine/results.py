"""Result folders: one folder per run, written incrementally so that nothing computed is lost.

Layout::

    DIR/manifest.json     scenario, seed, versions, gain-grid hash, complete flag and reason
    DIR/timeseries.csv    one row per control period (columns of StepRecord)
    DIR/metrics.json      scenarios.engine.metrics.RunMetrics
    DIR/map_infusion.png  MAP vs reference and infusion
    DIR/scheduling.png    K, T, tau (true and estimated) and d_o
    DIR/estimation.png    estimates with +-2 sd bands vs truth (runs scheduled on the estimator)
    DIR/summary.md        short human summary

The manifest is written first with ``"complete": false`` and rewritten at the end; rows are
flushed as they come, so a crash or Ctrl-C leaves a readable folder marked incomplete.
"""

from __future__ import annotations

import csv
import datetime as dt
import importlib.metadata
import json
import platform
import sys
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from lpv_controller_node.gain_grid import file_sha256
from lpv_controller_node.step import gain_grid_path
from map_interfaces.scenario import Scenario
from scenarios.engine.closed_loop import StepRecord
from scenarios.engine.formatting import md_table, sig
from scenarios.engine.metrics import (
    RunMetrics,
    Series,
    compute_metrics,
    estimation_metrics,
    scheduled_on_estimator,
)

MANIFEST_SCHEMA = 1
TEXT_COLUMNS = frozenset({"mode", "faults", "alarms", "scheduling_source"})
_VERSIONED = ("map-testbed", "numpy", "scipy", "cvxpy", "clarabel", "pydantic", "ros-jazzy-rclpy",
              "mcap")


def software_versions() -> dict[str, str]:
    versions = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in _VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


class ResultWriter:
    """Streams one run into ``out_dir``; call :meth:`finalize` (also on failure)."""

    def __init__(self, out_dir: str | Path, scenario: Scenario, controller_kind: str, *,
                 path_kind: str = "in-process", extra: dict[str, Any] | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.scenario = scenario
        self.controller_kind = controller_kind
        self.rows = 0
        self.manifest: dict[str, Any] = {
            "schema_version": MANIFEST_SCHEMA,
            "kind": "map-testbed/run",
            "scenario_name": scenario.name,
            "controller": controller_kind,
            "path": path_kind,
            "seed": scenario.seed,
            "n_steps_expected": scenario.n_steps,
            "n_steps_written": 0,
            "complete": False,
            "reason": "running",
            "started_at": _now(),
            "finished_at": None,
            "scenario": scenario.model_dump(mode="json"),
            "versions": software_versions(),
            **(extra or {}),
        }
        if controller_kind == "lpv":
            grid = gain_grid_path(scenario)
            self.manifest["gain_grid"] = {"path": str(grid), "sha256": file_sha256(grid)}
        self._write_manifest()
        self._csv_file: TextIO | None = (self.out_dir / "timeseries.csv").open(
            "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(StepRecord.columns())
        self._csv_file.flush()

    def _write_manifest(self) -> None:
        tmp = self.out_dir / "manifest.json.tmp"
        tmp.write_text(json.dumps(self.manifest, indent=2) + "\n", encoding="utf-8")
        tmp.replace(self.out_dir / "manifest.json")

    def add(self, record: StepRecord) -> None:
        if self._csv_file is None:
            raise RuntimeError("ResultWriter.add after finalize")
        self._csv.writerow([repr(v) if isinstance(v, float) else v for v in record.row()])
        self.rows += 1
        if self.rows % 100 == 0:
            self._csv_file.flush()

    def finalize(self, complete: bool, reason: str = "", *, plots: bool = True,
                 extra: dict[str, Any] | None = None) -> RunMetrics | None:
        """Close the CSV, compute metrics, draw plots, write summary and the final manifest."""
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
        complete = complete and self.rows == self.scenario.n_steps
        self.manifest.update(
            complete=complete,
            reason=reason or ("complete" if complete else "incomplete"),
            n_steps_written=self.rows,
            finished_at=_now(),
            **(extra or {}),
        )
        metrics: RunMetrics | None = None
        try:
            if self.rows > 0:
                series = read_timeseries(self.out_dir)
                metrics = metrics_of(series, self.scenario)
                doc: dict[str, Any] = {"complete": complete, **metrics.to_dict()}
                if scheduled_on_estimator(series):
                    doc["estimation"] = estimation_metrics(series).to_dict()
                (self.out_dir / "metrics.json").write_text(
                    json.dumps(doc, indent=2) + "\n", encoding="utf-8")
                if plots:
                    from scenarios.engine.plots import plot_run  # matplotlib: only to draw

                    title = f"{self.scenario.name} ({self.controller_kind})"
                    if not complete:
                        title += " [INCOMPLETE]"
                    plot_run(series, title, self.out_dir, self.controller_kind)
            self._write_summary(metrics)
        finally:
            self._write_manifest()
        return metrics

    def _write_summary(self, metrics: RunMetrics | None) -> None:
        m = self.manifest
        lines = [f"# {self.scenario.name}: {self.controller_kind}", ""]
        if not m["complete"]:
            lines += [f"**INCOMPLETE** ({m['reason']}): {m['n_steps_written']} of "
                      f"{m['n_steps_expected']} steps written.", ""]
        lines += [self.scenario.description.strip(), "",
                  f"- path: {m['path']}, seed {m['seed']}, control period "
                  f"{self.scenario.control_period_s} s, duration {self.scenario.duration_s} s"]
        if "gain_grid" in m:
            lines.append(f"- gain grid: `{m['gain_grid']['path']}` (sha256 "
                         f"{m['gain_grid']['sha256'][:12]})")
        if metrics is not None:
            lines += ["", *md_table(("metric", "value"), (
                (k, sig(v, missing="not reached")) for k, v in metrics.to_dict().items()
                if k != "steps"))]
            lines += ["", "![MAP and infusion](map_infusion.png)", "",
                      "![scheduling](scheduling.png)"]
            if (self.out_dir / "estimation.png").exists():
                lines += ["", "![estimates vs truth](estimation.png)"]
        (self.out_dir / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_timeseries(run_dir: str | Path) -> Series:
    """Columns of ``timeseries.csv``: numbers as float arrays, text columns as object arrays."""
    path = Path(run_dir) / "timeseries.csv"
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = list(reader)
    text = [name in TEXT_COLUMNS for name in header]
    parsed: list[list[object]] = []
    for row in rows:
        if len(row) != len(header):
            continue  # a row cut short by a crash
        try:
            parsed.append([v if is_text else float(v) for v, is_text in zip(row, text, strict=True)])
        except ValueError:
            continue  # a half-written last row
    out: Series = {}
    for i, name in enumerate(header):
        col = [r[i] for r in parsed]
        out[name] = np.asarray(col, dtype=object if text[i] else float)
    return out


def metrics_of(series: Series, scenario: Scenario) -> RunMetrics:
    return compute_metrics(
        series["t_s"], series["map_true_mmhg"], series["reference_mmhg"],
        series["infusion_ml_per_h"], [str(m) for m in series.get("mode", [])],
        period_s=scenario.control_period_s, target_band_mmhg=scenario.target_band_mmhg,
        hypotension_threshold_mmhg=scenario.hypotension_threshold_mmhg,
        max_rate_ml_per_h=scenario.controller.limits.max_rate_ml_per_h,
    )


def read_manifest(run_dir: str | Path) -> dict[str, Any]:
    data = json.loads((Path(run_dir) / "manifest.json").read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise ValueError(f"{run_dir}/manifest.json: not an object")
    return data

