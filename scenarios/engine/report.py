"""Comparison of several runs (e.g. LPV vs PI): one overlay figure and one metrics table."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from lpv_controller_node.registry import display_name
from scenarios.engine.formatting import md_table, sig
from scenarios.engine.plots import Series, plot_comparison
from scenarios.engine.results import read_manifest, read_timeseries

TABLE_METRICS = (
    ("mean_rise_time_s", "rise [s]"),
    ("mean_settling_time_s", "settling [s]"),
    ("max_overshoot_pct", "overshoot [%]"),
    ("mean_steady_state_error_mmhg", "SSE [mmHg]"),
    ("iae_mmhg_s", "IAE [mmHg s]"),
    ("time_in_band_fraction", "in band"),
    ("time_below_hypotension_s", "< 65 mmHg [s]"),
    ("total_drug_ml", "drug [ml]"),
    ("infusion_variability_ml_per_h", "rate var. [ml/h]"),
)


def run_label(manifest: dict[str, object]) -> str:
    label = f"{display_name(str(manifest.get('controller', '?')))} ({manifest.get('path', '?')})"
    if not manifest.get("complete", False):
        label += " INCOMPLETE"
    return label


def metrics_table(run_dirs: Sequence[Path]) -> str:
    """Markdown table of the key metrics of each run."""
    rows = []
    for d in run_dirs:
        manifest = read_manifest(d)
        mpath = d / "metrics.json"
        metrics = json.loads(mpath.read_text()) if mpath.exists() else {}
        rows.append([f"{run_label(manifest)} `{d.name}`",
                     *(sig(metrics.get(k), 3) for k, _ in TABLE_METRICS)])
    return "\n".join(md_table(["run", *(h for _, h in TABLE_METRICS)], rows))


def write_comparison(run_dirs: Sequence[str | Path], out_dir: str | Path,
                     title: str | None = None, stem: str = "comparison") -> list[Path]:
    """Overlay ``run_dirs`` in ``out_dir/<stem>.png`` and tabulate them in ``out_dir/<stem>.md``."""
    dirs = [Path(d) for d in run_dirs]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs: list[tuple[str, Series]] = []
    names = set()
    for d in dirs:
        manifest = read_manifest(d)
        names.add(str(manifest.get("scenario_name", "?")))
        runs.append((run_label(manifest), read_timeseries(d)))
    heading = title or " / ".join(sorted(names))
    png = plot_comparison(runs, heading, out / f"{stem}.png")
    md = out / f"{stem}.md"
    md.write_text(f"# {heading}\n\n![comparison]({png.name})\n\n{metrics_table(dirs)}\n",
                  encoding="utf-8")
    return [png, md]
