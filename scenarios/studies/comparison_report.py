"""docs/comparison.md and its fronts figure from a :class:`~scenarios.studies.comparison.StudyResult`.

Every number is computed from the study's per-patient tables; nothing is typed by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lpv_controller_node.registry import display_name  # noqa: E402
from scenarios.engine.formatting import interval, md_table, percent, sig  # noqa: E402
from scenarios.engine.plots import COLORS  # noqa: E402
from scenarios.studies.comparison import (  # noqa: E402
    CHALLENGER,
    CLASSICAL,
    K_ESTIMATE_OFF_PCT,
    NOMINAL,
    ROBUSTNESS,
    WIN_TARGET,
    StudyResult,
    quantiles,
)

FRONTS_FIGURE = "comparison_fronts.png"
ESTIMATOR_VARIANTS = ("tracking-estimator", "disturbance-estimator")
VARIANT_TEXT = {
    "tracking": "paper_tracking", "disturbance": "paper_disturbance_noise",
    "underestimate": "delay under-estimated 2x (paper_delay_underestimate)",
    "K0.7": "K told 0.7 x the truth (paper_tracking)", "K1.4": "K told 1.4 x (paper_tracking)",
    "tracking-estimator": "paper_tracking on the estimator",
    "disturbance-estimator": "paper_disturbance_noise on the estimator",
}


def _knob_text(params: str | dict[str, Any]) -> str:
    p = json.loads(params) if isinstance(params, str) else params
    return ", ".join(f"{k} = {'2x design' if str(v).endswith('2x.json') or v == '@design_2x' else v}"
                     for k, v in sorted(p.items())) or "as shipped"


def plot_fronts(res: StudyResult, path: Path) -> Path:
    """Median nominal IAE against the 90th-percentile overshoot under the 2x delay error, one
    curve per family along its main knob (other knobs: one curve each), R's limit as a line."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5), sharex=True)
    tr = res.training
    limit = res.spec.requirement.overshoot_p90_pct
    for ax, v in zip(axes, NOMINAL, strict=True):
        for fam in res.spec.families:
            g = tr[tr.law == fam.law].copy()
            if g.empty:
                continue
            g["p"] = g["params"].map(json.loads)
            g["main"] = g["p"].map(lambda p, m=fam.main: p.get(m))
            g["rest"] = g["p"].map(lambda p, m=fam.main: json.dumps(
                {k: val for k, val in p.items() if k != m}, sort_keys=True))
            color = COLORS.get(fam.law, "k")
            for j, (rest, h) in enumerate(g.groupby("rest", sort=True)):
                h = h.sort_values("main")
                style = ("-", "--", ":", "-.")[j % 4]
                lab = display_name(fam.law) + ("" if rest == "{}" else f" ({_knob_text(rest)})")
                ax.plot(h["underestimate_overshoot_p90"], h[f"{v}_iae_median"], style, marker="o",
                        ms=4, color=color, lw=1.2, label=lab)
            sel = res.selected.get(fam.law)
            if sel is not None:
                row = g[g["params"] == json.dumps(sel, sort_keys=True)].iloc[0]
                ax.plot(row["underestimate_overshoot_p90"], row[f"{v}_iae_median"], marker="*",
                        ms=16, color=color, mec="k", ls="none")
        ax.axvline(limit, color="k", lw=0.8, ls="--")
        ax.text(limit, ax.get_ylim()[1], " R: 10 %", va="top", fontsize=8)
        ax.set_xlabel("90th-percentile overshoot, delay under-estimated 2x [%]")
        ax.set_ylabel(f"median IAE, {VARIANT_TEXT[v]} [mmHg s]")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"trade-off fronts, training seed {res.spec.training_seed} "
                      f"({res.spec.train_patients} patients); star: selected under R", fontsize=9)
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=3, frameon=False)
    fig.tight_layout(rect=(0, 0.06 + 0.025 * math.ceil(len(labels) / 3), 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _training_table(res: StudyResult) -> list[str]:
    rows = []
    for _, r in res.training.iterrows():
        fails = [k[2:] for k in ("R_overshoot", "R_oscillation", "R_hypotension", "R_drug")
                 if not r[k]]
        chosen = res.selected.get(r["law"]) == json.loads(r["params"])
        rows.append([display_name(r["law"]) + (" **selected**" if chosen else ""),
                     _knob_text(r["params"]), sig(r["tracking_iae_median"], 4),
                     sig(r["disturbance_iae_median"], 4), sig(r["underestimate_overshoot_p90"], 3),
                     "yes" if r["meets_R"] else "no (" + ", ".join(fails) + ")", sig(r["J"], 4)])
    return md_table(["law", "setting", "median IAE tracking", "median IAE disturbance",
                     "p90 overshoot 2x [%]", "meets R", "J"], rows)


def _report_table(res: StudyResult, seed: int) -> list[str]:
    rows = []
    for label, df in res.reporting[seed].items():
        q = quantiles(df)
        law = res.labels[label][0]
        name = f"{display_name(law)} ({label.split('(')[1]}"
        cells = [name]
        cells += [sig(q[f"{v}_iae_median"], 4) for v in (*NOMINAL, "tracking-estimator",
                                                         "disturbance-estimator")]
        cells += [f"{sig(q[f'{v}_overshoot_p90'], 3)} / {sig(q[f'{v}_iae_median'], 4)}"
                  for v in ROBUSTNESS]
        cells.append(", ".join(f"{int(q[f'{v}_unreachable_patients'])}" for v in ("tracking",
                                                                               "underestimate")))
        cells.append(", ".join(f"{int(q.get(f'{v}_K_estimate_off_patients', 0))}"
                               for v in ESTIMATOR_VARIANTS))
        rows.append(cells)
    return md_table(["law", "IAE tracking", "IAE disturbance", "IAE tracking (est.)",
                     "IAE disturbance (est.)",
                     *[f"{v}: p90 overshoot [%] / IAE" for v in ROBUSTNESS],
                     "unreachable patients (tracking, 2x)",
                     f"K estimate off > {K_ESTIMATE_OFF_PCT:g} % (patients; tracking, "
                     "disturbance, est.)"], rows)


def _verdict_table(res: StudyResult, seed: int) -> list[str]:
    rows = []
    for w in res.verdicts:
        if w["seed"] != seed:
            continue
        rows.append([f"{display_name(CHALLENGER)} vs {display_name(w['rival'])}",
                     VARIANT_TEXT[w["variant"]],
                     f"{percent(w['fraction'])} {interval([w['ci'][0] * 100, w['ci'][1] * 100], 3)} %",
                     f"{sig(w['median_a'], 4)} vs {sig(w['median_b'], 4)}",
                     "**holds**" if w["holds"] else "**lost**"])
    return md_table(["pair", "scenario", "LPV lower IAE in [95 % Wilson]", "median IAE",
                     f"criterion (>= {WIN_TARGET:.0%} and lower median)"], rows)


def _verdict(res: StudyResult, ok_all: bool) -> list[str]:
    """Which pairings hold, which are lost, and what the tables say about the losses."""
    if ok_all:
        return ["Every pairing holds on both reporting seeds."]
    lost = [w for w in res.verdicts if not w["holds"]]
    out = [f"{len(res.verdicts) - len(lost)} of {len(res.verdicts)} pairings hold. Lost: "
           + "; ".join(f"seed {w['seed']}, {display_name(CHALLENGER)} vs "
                       f"{display_name(w['rival'])} on {VARIANT_TEXT[w['variant']]} "
                       f"({percent(w['fraction'])} of patients, medians {sig(w['median_a'], 4)} "
                       f"vs {sig(w['median_b'], 4)})" for w in lost) + "."]
    lpv = f"{CHALLENGER} (selected)"
    for variant in sorted({w["variant"] for w in lost if w["variant"] in ESTIMATOR_VARIANTS}):
        counts = []
        for seed in res.spec.reporting_seeds:
            tables = res.reporting[seed]
            cells = [f"{display_name(res.labels[label][0])} "
                     f"{int(quantiles(tables[label]).get(f'{variant}_K_estimate_off_patients', 0))}"
                     for label in (lpv, *(f"{c} (selected)" for c in CLASSICAL))
                     if label in tables]
            counts.append(f"seed {seed}: " + ", ".join(cells))
        out += ["", f"On {VARIANT_TEXT[variant]}, patients whose scheduled K was off by more "
                f"than {K_ESTIMATE_OFF_PCT:g} % for at least a tenth of the run (90th percentile of "
                "its error after the first 10 min of infusion), of "
                f"{res.spec.report_patients}: " + "; ".join(counts) + ". The estimator is the "
                "same for every law; what differs is the loop it sits in."]
    k_rows = []
    for seed in res.spec.reporting_seeds:
        tables = res.reporting[seed]
        for label in (lpv, *(f"{c} (selected)" for c in CLASSICAL)):
            if label in tables:
                q = quantiles(tables[label])
                k_rows.append([str(seed), display_name(res.labels[label][0]),
                               *(sig(q[f"{v}_overshoot_p90"], 3) for v in ("K0.7", "K1.4"))])
    out += ["", "R names the delay mismatch only. Under a K mismatch (not in R), the 90th-"
            "percentile overshoot [%]:", "",
            *md_table(["seed", "law", "K told 0.7 x", "K told 1.4 x"], k_rows)]
    return out


def write_report(res: StudyResult, out_dir: str | Path, command: str) -> Path:
    """docs/comparison.md (and ``figures/comparison_fronts.png``) in ``out_dir``."""
    out = Path(out_dir)
    fig = plot_fronts(res, out / "figures" / FRONTS_FIGURE)
    spec, req = res.spec, res.spec.requirement
    ok_all = bool(res.verdicts) and all(w["holds"] for w in res.verdicts)
    lines = [
        "# The LPV laws against the strongest classical laws, at equal robustness",
        "",
        f"Generated by `{command}` (resumable). Training seed {spec.training_seed} "
        f"({spec.train_patients} patients) tunes every family; reporting seeds "
        f"{', '.join(map(str, spec.reporting_seeds))} ({spec.report_patients} patients each) "
        "were never used for tuning. Every figure below comes from the per-patient tables of "
        "those cohorts (`scenarios/studies/comparison.py`).",
        "",
        "## The requirement R",
        "",
        f"R: {req.text()}. Overshoot is the corrected metric of `scenarios/engine/metrics.py`: "
        "from where MAP is when a step begins, counted once MAP crosses the new reference; a "
        "step MAP cannot reach with the pump at its limit is *unreachable* and left out of the "
        "overshoot statistics (IAE, time below 65 mmHg and drug keep every patient).",
        "",
        "Selection: in each family the setting that meets R on the training seed with the "
        "lowest J = median IAE on paper_tracking / the fixed PI's + the same on "
        "paper_disturbance_noise (exact scheduling).",
        "",
        "## Families and knobs",
        "",
        *md_table(["law", "knobs swept"], [[display_name(f.law), f.knobs_doc]
                                           for f in spec.families]),
        "",
        "## Trade-off fronts (training seed)",
        "",
        f"![fronts](figures/{fig.name})",
        "",
        *_training_table(res),
        "",
        "Selected under R: " + "; ".join(f"{display_name(k)}: {_knob_text(v)}"
                                         for k, v in res.selected.items()) + ".",
        "",
    ]
    missing = [f.law for f in spec.families if f.law not in res.selected]
    if missing:
        lines += [f"No setting of {', '.join(missing)} meets R on the training seed: "
                  "the family has no entry at equal robustness.", ""]
    for seed in spec.reporting_seeds:
        lines += [f"## Reporting seed {seed}", "",
                  "Median IAE [mmHg s] on the nominal scenarios (exact scheduling, then on the "
                  "estimator), and under each robustness condition the 90th-percentile "
                  "overshoot and the median IAE:", "", *_report_table(res, seed), "",
                  f"Item 5 ({display_name(CHALLENGER)} against the selected classical laws):",
                  "", *_verdict_table(res, seed), ""]
    lines += ["## Verdict", "", *_verdict(res, ok_all), ""]
    path = out / "comparison.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
