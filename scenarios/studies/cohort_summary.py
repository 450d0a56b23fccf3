"""Cohort statistics, summary (Markdown + JSON) and distribution plots from a per-patient table.

Paired comparison: for each scenario, metric and controller, patient ``i`` under the controller
is compared with the same patient under the PI baseline. A metric that was not reached (NaN, e.g.
never settled) counts as the worst value. A controller "beats" the PI when its value is strictly
better; ties (equal values, both unreached) are counted separately and are not wins. The win
fraction ``wins / n`` gets a Wilson score interval (:func:`wilson_interval`, 95 % by default).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.stats import norm

from lpv_controller_node.registry import display_name
from scenarios.engine.formatting import interval, jsonable, md_table, percent, sig
from scenarios.studies.cohort import COMPARED_METRICS, MetricSpec
from scenarios.studies.envelope import DesignEnvelope

CONFIDENCE = 0.95


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``.

    ``p = (p^ + z^2/2n +- z sqrt(p^(1-p^)/n + z^2/4n^2)) / (1 + z^2/n)``, ``z`` the two-sided
    normal quantile (Wilson 1927). ``n = 0`` gives ``(nan, nan)``.
    """
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"successes={successes}, n={n}: need 0 <= successes <= n")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence}: must be in (0, 1)")
    if n == 0:
        return math.nan, math.nan
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class PairedResult:
    """``controller`` vs ``baseline`` on one metric of one scenario, over ``n`` paired patients."""

    scenario: str
    metric: str
    label: str
    higher_is_better: bool
    controller: str
    baseline: str
    n: int
    wins: int
    ties: int
    losses: int
    win_fraction: float
    ci_low: float
    ci_high: float
    median: float
    baseline_median: float
    not_reached: int
    baseline_not_reached: int


def _worst(values: np.ndarray, higher_is_better: bool) -> np.ndarray:
    return np.where(np.isnan(values), -np.inf if higher_is_better else np.inf, values)


def paired_comparison(df: pd.DataFrame, metrics: Sequence[MetricSpec] = COMPARED_METRICS,
                      a: str = "lpv", b: str = "pi") -> list[PairedResult]:
    """Per scenario and metric: how often controller ``a`` beats ``b`` on the same patient."""
    out: list[PairedResult] = []
    for scenario in sorted(df["scenario"].unique()):
        sub = df[df["scenario"] == scenario]
        left = sub[sub["controller"] == a].set_index("patient").sort_index()
        right = sub[sub["controller"] == b].set_index("patient").sort_index()
        common = left.index.intersection(right.index)
        for m in metrics:
            if m.name not in sub or sub[m.name].isna().all():
                continue  # e.g. post-disturbance IAE without disturbances
            x = left.loc[common, m.name].to_numpy(float)
            y = right.loc[common, m.name].to_numpy(float)
            xw, yw = _worst(x, m.higher_is_better), _worst(y, m.higher_is_better)
            better = xw > yw if m.higher_is_better else xw < yw
            worse = xw < yw if m.higher_is_better else xw > yw
            wins, losses = int(np.sum(better)), int(np.sum(worse))
            n = len(common)
            lo, hi = wilson_interval(wins, n)
            out.append(PairedResult(
                scenario, m.name, m.label, m.higher_is_better, a, b, n, wins, n - wins - losses,
                losses,
                wins / n if n else math.nan, lo, hi,
                float(np.nanmedian(x)) if np.isfinite(x).any() else math.nan,
                float(np.nanmedian(y)) if np.isfinite(y).any() else math.nan,
                int(np.sum(np.isnan(x))), int(np.sum(np.isnan(y)))))
    return out


def exposure_summary(df: pd.DataFrame, envelopes: Mapping[str, DesignEnvelope]) -> list[dict[str, Any]]:
    """Per (scenario, controller): runs leaving the design box or exceeding rate bounds, and maxima."""
    rows = []
    for (scenario, controller), sub in df.groupby(["scenario", "controller"], sort=True):
        env = envelopes[str(scenario)]
        rows.append({
            "scenario": scenario, "controller": controller, "n": len(sub),
            "outside_box_patients": sub.loc[sub["outside_design_box"], "patient"].astype(int).tolist(),
            "outside_box_K_patients": sub.loc[sub["outside_box_K"], "patient"].astype(int).tolist(),
            "outside_box_T_patients": sub.loc[sub["outside_box_T"], "patient"].astype(int).tolist(),
            "outside_box_tau_patients": sub.loc[sub["outside_box_tau"], "patient"].astype(int).tolist(),
            "exceeds_rates_patients": sub.loc[sub["exceeds_rate_bounds"], "patient"].astype(int).tolist(),
            "exceeds_dK_dt_count": int(sub["exceeds_dK_dt"].sum()),
            "exceeds_dT_dt_count": int(sub["exceeds_dT_dt"].sum()),
            "exceeds_dtau_dt_count": int(sub["exceeds_dtau_dt"].sum()),
            "K_range_observed_mmhg_h_per_ml": [float(sub["K_min_mmhg_h_per_ml"].min()),
                                               float(sub["K_max_mmhg_h_per_ml"].max())],
            "max_abs_dK_dt_observed_mmhg_h_per_ml_per_s":
                float(sub["max_abs_dK_dt_mmhg_h_per_ml_per_s"].max()),
            "max_abs_dT_dt_observed_s_per_s": float(sub["max_abs_dT_dt_s_per_s"].max()),
            "max_abs_dtau_dt_observed_s_per_s": float(sub["max_abs_dtau_dt_s_per_s"].max()),
            "bound_dK_dt_mmhg_h_per_ml_per_s": env.max_dK_dt_mmhg_h_per_ml_per_s,
            "bound_dT_dt_s_per_s": env.max_dT_dt_s_per_s,
            "bound_dtau_dt_s_per_s": env.max_dtau_dt_s_per_s,
        })
    return rows


def _ids(ids: Sequence[int], limit: int = 25) -> str:
    shown = ", ".join(str(i) for i in ids[:limit])
    return (shown + f", ... (+{len(ids) - limit})") if len(ids) > limit else (shown or "none")


def win_table_md(results: Sequence[PairedResult]) -> list[str]:
    return md_table(
        ("scenario", "metric", "controller", "its median", "PI median", "n/r (it / PI)",
         "beats PI", "ties", f"win fraction [{percent(CONFIDENCE)} Wilson CI]"),
        [(r.scenario, f"{r.label}{' (higher better)' if r.higher_is_better else ''}",
          r.controller, sig(r.median, 3), sig(r.baseline_median, 3),
          f"{r.not_reached} / {r.baseline_not_reached}", f"{r.wins}/{r.n}", r.ties,
          f"{r.win_fraction:.2f} [{r.ci_low:.2f}, {r.ci_high:.2f}]") for r in results])


def all_paired(df: pd.DataFrame, baseline: str = "pi",
               metrics: Sequence[MetricSpec] = COMPARED_METRICS) -> list[PairedResult]:
    """Every controller of the table against ``baseline``, scenario by scenario."""
    if baseline not in set(df["controller"]):
        return []
    others = sorted(c for c in df["controller"].unique() if c != baseline)
    results = [r for c in others for r in paired_comparison(df, metrics, a=c, b=baseline)]
    return sorted(results, key=lambda r: (r.scenario, r.metric, others.index(r.controller)))


def exposure_md(rows: Sequence[Mapping[str, Any]], envelopes: Mapping[str, DesignEnvelope]) -> list[str]:
    env = next(iter(envelopes.values()))
    lines = [f"Design box: K in {interval(env.K_range_mmhg_h_per_ml, 6)} "
             f"mmHg h/ml, T in {interval(env.T_range_s, 6)} s, tau in "
             f"{interval(env.tau_range_s, 6)} s ({env.sources.get('box')}); rate "
             f"bounds |dK/dt| <= {env.max_dK_dt_mmhg_h_per_ml_per_s:g} mmHg h/ml/s "
             f"({env.sources.get('dK_dt')}), |dT/dt| <= {env.max_dT_dt_s_per_s:g} s/s "
             f"({env.sources.get('dT_dt')}), |dtau/dt| <= {env.max_dtau_dt_s_per_s:g} s/s "
             f"({env.sources.get('dtau_dt')}). Rates are finite differences of the true K, T, tau "
             f"over one control period.", "",
             *md_table(("scenario", "controller", "outside box (K / T / tau)",
                        "max abs dK/dt [mmHg h/ml/s]", "max abs dT/dt [s/s]", "max abs dtau/dt [s/s]",
                        "runs over a rate bound (K / T / tau)"), [(
                 r["scenario"], r["controller"],
                 f"{len(r['outside_box_patients'])}/{r['n']} ({len(r['outside_box_K_patients'])} / "
                 f"{len(r['outside_box_T_patients'])} / {len(r['outside_box_tau_patients'])})",
                 f"{r['max_abs_dK_dt_observed_mmhg_h_per_ml_per_s']:.3g}",
                 f"{r['max_abs_dT_dt_observed_s_per_s']:.3g}",
                 f"{r['max_abs_dtau_dt_observed_s_per_s']:.3g}",
                 f"{r['exceeds_dK_dt_count']} / {r['exceeds_dT_dt_count']} / "
                 f"{r['exceeds_dtau_dt_count']}") for r in rows]),
             ""]
    for r in rows:
        lines.append(f"- {r['scenario']} / {r['controller']}: patients outside the box: "
                     f"{_ids(r['outside_box_patients'])}; over a rate bound: "
                     f"{_ids(r['exceeds_rates_patients'])}")
    return lines


def plot_distributions(df: pd.DataFrame, path: Path, scenario: str,
                       metrics: Sequence[MetricSpec] = COMPARED_METRICS) -> Path:
    """Box plots of each metric by controller for one scenario (NaN = not reached, left out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenarios.engine.plots import COLORS

    sub = df[df["scenario"] == scenario]
    shown = [m for m in metrics if m.name in sub and not sub[m.name].isna().all()]
    controllers = sorted(sub["controller"].unique(), key=lambda c: (c != "lpv", c))
    ncol = 4
    nrow = max(1, math.ceil(len(shown) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, shown, strict=False):
        data = [sub.loc[sub["controller"] == c, m.name].dropna().to_numpy() for c in controllers]
        box = ax.boxplot(data, patch_artist=True, widths=0.6)
        ax.set_xticks(range(1, len(controllers) + 1), [display_name(c) for c in controllers],
                      rotation=20, fontsize=8)
        for patch, c in zip(box["boxes"], controllers, strict=True):
            patch.set_facecolor(COLORS.get(c, "tab:gray"))
            patch.set_alpha(0.45)
        ax.set_title(m.label, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(shown):]:
        ax.axis("off")
    n = sub["patient"].nunique()
    fig.suptitle(f"{scenario}: {n} patients", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_rates(df: pd.DataFrame, envelope: DesignEnvelope, path: Path) -> Path:
    """Histograms of each run's largest |dK/dt|, |dT/dt| against the design rate bounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenarios.engine.plots import COLORS

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, col, bound, label in (
        (axes[0], "max_abs_dK_dt_mmhg_h_per_ml_per_s", envelope.max_dK_dt_mmhg_h_per_ml_per_s,
         "max |dK/dt| [mmHg h/ml/s]"),
        (axes[1], "max_abs_dT_dt_s_per_s", envelope.max_dT_dt_s_per_s, "max |dT/dt| [s/s]"),
        (axes[2], "max_abs_dtau_dt_s_per_s", envelope.max_dtau_dt_s_per_s, "max |dtau/dt| [s/s]"),
    ):
        hi = max(float(df[col].max()), bound) * 1.05
        bins = np.linspace(0.0, hi if hi > 0 else 1.0, 30)
        for c in sorted(df["controller"].unique()):
            ax.hist(df.loc[df["controller"] == c, col], bins=bins, alpha=0.5, label=display_name(c),
                    color=COLORS.get(c, "tab:gray"))
        ax.axvline(bound, color="k", ls="--", lw=1.2, label="design bound")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Largest parameter rates per run (all scenarios) vs design bounds", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_summary(df: pd.DataFrame, envelopes: Mapping[str, DesignEnvelope], out_dir: Path, *,
                  settings: Mapping[str, Any], figure_dir: Path | None = None,
                  figure_prefix: str = "cohort_", link_prefix: str = "",
                  heading_level: int = 1) -> dict[str, Any]:
    """Write ``cohort_summary.md`` / ``.json`` and the figures; return the summary document.

    Figures go to ``figure_dir`` (default ``out_dir``); Markdown links are ``link_prefix + name``.
    """
    fig_dir = figure_dir or out_dir
    figures: dict[str, str] = {}
    for scenario in sorted(df["scenario"].unique()):
        p = plot_distributions(df, fig_dir / f"{figure_prefix}{scenario}.png", str(scenario))
        figures[str(scenario)] = p.name
    figures["rates"] = plot_rates(df, next(iter(envelopes.values())),
                                  fig_dir / f"{figure_prefix}rates.png").name
    paired = all_paired(df)
    exposure = exposure_summary(df, envelopes)
    doc = jsonable({
        "settings": dict(settings),
        "n_runs": len(df), "n_incomplete": int((~df["complete"]).sum()),
        "interval": f"Wilson score interval, {percent(CONFIDENCE)}, on the paired win fraction "
                    "(the controller strictly better than the PI on the same patient; ties are "
                    "not wins)",
        "paired": [asdict(r) for r in paired],
        "exposure": exposure,
        "envelopes": {k: {**asdict(v), "sources": dict(v.sources)} for k, v in envelopes.items()},
        "figures": figures,
    })
    (out_dir / "cohort_summary.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    h = "#" * heading_level
    rel = link_prefix
    md = [f"{h} Cohort study", "",
          f"{settings.get('n_patients')} patients (Table I, seed {settings.get('seed')}) x "
          f"{len(df['scenario'].unique())} scenarios x controllers "
          f"{', '.join(sorted(df['controller'].unique()))}; {len(df)} runs, "
          f"{doc['n_incomplete']} incomplete. {doc['interval']}. n/r = not reached (counted as the "
          f"worst value in the comparison, left out of the medians).", ""]
    if paired:
        md += [f"{h}# Each controller vs the PI baseline, paired by patient", "",
               *win_table_md(paired), ""]
    md += [f"{h}# Distributions", ""]
    for s, name in figures.items():
        if s != "rates":
            md += [f"![{s}]({rel}{name})", ""]
    md += ["", f"{h}# Design box and parameter rates", "", *exposure_md(exposure, envelopes), "",
           f"![rates]({rel}{figures['rates']})", ""]
    (out_dir / "cohort_summary.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    doc["markdown"] = md
    return doc
