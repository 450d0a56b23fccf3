"""The ``lpv-2dof`` part of docs/synthesis.md (called by ``map-testbed synthesis-report``).

Static derivations come from ``docs/synthesis_lpv_2dof.md`` (included verbatim); the generated
part reads the shipped design file (bands, certificates, checks, derived bounds), simulates a
cohort sample for the certificate coverage, and, for every ``map-testbed cohort`` output folder
given (``--two-dof-cohort DIR``), checks the derived bounds against the visited ranges and rates
and judges issue 10's "Done when" criteria with the cohort's Wilson intervals.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from gain_synthesis.derived_bounds import derive_bounds
from lpv_controller_node.two_dof_design import DEFAULT_TWO_DOF_DESIGN_PATH, load_two_dof_design
from map_interfaces.scenario import load_scenario
from scenarios.engine.closed_loop import simulate
from scenarios.engine.formatting import interval, sig
from scenarios.studies.cohort import DEFAULT_SCENARIOS, patient_scenario
from scenarios.studies.two_dof_coverage import run_coverage

STATIC_PART = "synthesis_lpv_2dof.md"
NEW, BASE, PAPER = "lpv-2dof", "pi", "lpv"


#: Significant digits (4 unless given) and intervals of them; "inf" where not finite.
_g = partial(sig, missing="inf")
_iv = partial(interval, missing="inf")


def design_sections() -> list[str]:
    """Bands, certificates and independent checks of the shipped design file."""
    d = load_two_dof_design()
    x = d.extra
    lines = ["### Shipped design (generated)", "",
             f"File `lpv_controller_node/data/{DEFAULT_TWO_DOF_DESIGN_PATH.name}`; certified "
             f"loop: **{d.certified_loop}**; the law's slew limit "
             f"{_g(d.pump_slew_ml_per_h_per_s)} ml/h per s; band hysteresis "
             f"{_g(d.scheduling.hysteresis_s)} s; scheduling clamps K "
             f"{_iv(d.scheduling.K_range_mmhg_h_per_ml)} mmHg h/ml, T "
             f"{_iv(d.scheduling.T_range_s)} s, tau_hat {_iv(d.scheduling.tau_range_s)} s. "
             f"Synthesis wall time (recorded) "
             f"{_g(x.get('provenance', {}).get('synthesis_time_s'), 3)} s.", "",
             "| band | tau_hat edges [s] | kn_x [1/s] | kn_e [1/s^2] | design delays [s] "
             "(gamma) | shipped certificate: delays tau [s], total d [s] | rho | gamma | "
             "lambda2 [s], lambda3, kappa | rho margin |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for b, rec in zip(d.bands, x["band_records"], strict=True):
        c, dc = rec["certificate"], rec["design_certificate"]
        lines.append(
            f"| {rec['name']} | {_iv((b.tau_hat_lo_s, b.tau_hat_hi_s))} | {_g(b.kn_x_per_s)} | "
            f"{_g(b.kn_e_per_s2)} | {_iv(dc['tau_range_s'])} ({_g(dc['gamma'])}) | "
            f"{_iv(c['tau_range_s'])}, {_iv(c['d_range_s'])} | {_iv(c['rho_range'])} | "
            f"{_g(c['gamma'])} | {_g(c['lambda2_s'])}, {_g(c['lambda3'])}, {_g(c['kappa'])} | "
            f"{_iv(rec['rho_margin']) if 'rho_margin' in rec else '-'} |")
    lines += ["", "Independent frozen checks (grid of K x T x constant delays over each "
              "certificate's delay range):", "",
              "| band | certificate | sampled 1 s loop: max spectral radius | continuous: "
              "rightmost root [1/s] | frozen H-inf | gamma |", "|---|---|---|---|---|---|"]
    for v in x.get("verification", []):
        lines.append(f"| {v['band']} | {v['certificate']} | {_g(v['sampled_radius_max'], 6)} | "
                     f"{_g(v['rightmost_root_max_per_s'])} | {_g(v['frozen_hinf_max'])} | "
                     f"{_g(v['gamma'])} |")
    return lines + [""]


def coverage_sections(n_patients: int, seed: int) -> list[str]:
    """Certificate coverage of ``n_patients`` cohort patients x the paper scenarios."""
    lines = [f"### Certificate coverage on a cohort sample (generated: {n_patients} patients, "
             f"seed {seed}, simulated now)", "",
             "Per sample: total loop delay, drift ratio rho of K/T and 1/T against the "
             "certificate of the band in use when the arriving rate was decided "
             "(`scenarios.studies.two_dof_coverage`).", "",
             "| scenario | runs fully covered | samples outside (delay / rho / 1/T) | worst delay "
             "excess [s] | rho visited | highest band |", "|---|---|---|---|---|---|"]
    for name in DEFAULT_SCENARIOS:
        cov, base = [], load_scenario(name)
        for i in range(n_patients):
            sc = patient_scenario(base, i, seed)
            cov.append(run_coverage(simulate(sc, NEW).records, sample_period_s=sc.control_period_s))
        lines.append(
            f"| {name} | {sum(c.covered for c in cov)}/{len(cov)} | "
            f"{sum(c.outside for c in cov)} of {sum(c.samples for c in cov)} "
            f"({sum(c.outside_delay for c in cov)} / {sum(c.outside_rho for c in cov)} / "
            f"{sum(c.outside_theta1 for c in cov)}) | "
            f"{_g(max(c.worst_delay_excess_s for c in cov), 3)} | "
            f"[{_g(min(c.rho_visited[0] for c in cov))}, {_g(max(c.rho_visited[1] for c in cov))}]"
            f" | {max(c.max_band for c in cov)} |")
    return lines + [""]


def load_cohort(folder: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """per_patient.csv and cohort_summary.json of a ``map-testbed cohort`` folder."""
    df = pd.read_csv(folder / "per_patient.csv")
    summary = json.loads((folder / "cohort_summary.json").read_text(encoding="utf-8"))
    return df, summary


def _paired(summary: dict[str, Any], scenario: str, metric: str, controller: str = NEW
            ) -> dict[str, Any] | None:
    for p in summary["paired"]:
        if p["scenario"] == scenario and p["metric"] == metric and p["controller"] == controller:
            return dict(p)
    return None


def _win(p: dict[str, Any] | None) -> str:
    if p is None:
        return "-"
    return (f"{p['win_fraction']:.3f} [{p['ci_low']:.3f}, {p['ci_high']:.3f}] "
            f"({p['wins']}/{p['n']})")


def criteria_rows(df: pd.DataFrame, summary: dict[str, Any]) -> list[tuple[str, str, bool]]:
    """(criterion, measured, met) for issue 10's "Done when" list on one cohort."""
    rows: list[tuple[str, str, bool]] = []
    for sc in ("paper_tracking", "paper_disturbance_noise"):
        p = _paired(summary, sc, "iae_mmhg_s")
        if p is None:
            continue
        ok = p["win_fraction"] >= 0.6 and p["median"] <= p["baseline_median"]
        rows.append((f"{sc}: IAE win >= 60 %, median <= PI",
                     f"win {_win(p)}; median {_g(p['median'])} vs PI "
                     f"{_g(p['baseline_median'])} mmHg s", ok))
    p = _paired(summary, "paper_delay_underestimate", "max_overshoot_pct")
    if p is not None:
        rows.append(("paper_delay_underestimate: overshoot win >= 80 %",
                     f"win {_win(p)}; median {_g(p['median'])} vs PI "
                     f"{_g(p['baseline_median'])} %", p["win_fraction"] >= 0.8))
        sub = df[df.scenario == "paper_delay_underestimate"]
        osc = {c: sub[sub.controller == c]["oscillation_crossings"] for c in (NEW, BASE)}
        n_new = int((osc[NEW] > osc[BASE].max()).sum()) if len(osc[BASE]) else 0
        rows.append(("paper_delay_underestimate: no sustained oscillation",
                     f"reference crossings per run: median {_g(osc[NEW].median())}, max "
                     f"{_g(osc[NEW].max())} (PI: {_g(osc[BASE].median())}, "
                     f"{_g(osc[BASE].max())}); runs above the PI's max: {n_new}",
                     bool(osc[NEW].max() <= max(osc[BASE].max(), 2.0))))
    for sc in sorted(df.scenario.unique()):
        sub = df[df.scenario == sc]
        a = sub[sub.controller == NEW].set_index("patient").sort_index()
        b = sub[sub.controller == BASE].set_index("patient").sort_index()
        a, b = a.align(b, join="inner", axis=0)
        below = (float(a.time_below_hypotension_s.sum()), float(b.time_below_hypotension_s.sum()))
        worse = int((a.time_below_hypotension_s > b.time_below_hypotension_s).sum())
        rows.append((f"{sc}: time below 65 mmHg <= PI",
                     f"total {below[0]:.0f} s vs PI {below[1]:.0f} s; patients with more: "
                     f"{worse}/{len(a)}", below[0] <= below[1]))
        ratio = a.total_drug_ml.sum() / max(b.total_drug_ml.sum(), 1e-9)
        per = a.total_drug_ml.values / np.maximum(b.total_drug_ml.values, 1e-9)
        rows.append((f"{sc}: drug <= +10 %",
                     f"total ratio {ratio:.3f}; per patient median {np.median(per):.3f}, max "
                     f"{np.max(per):.3f}, above 1.1: {int((per > 1.1).sum())}", ratio <= 1.1))
    return rows


def bounds_rows(df: pd.DataFrame, slew_ml_per_h_per_s: float | None) -> list[str]:
    """Visited ranges and largest rates per (scenario, controller) vs the derived bounds; the
    box is the shipped design's (its scheduling box, which the certificates cover)."""
    box = load_two_dof_design().scheduling
    out = []
    for (sc, c), g in df.groupby(["scenario", "controller"]):
        if c not in (NEW, BASE):
            continue
        scale = 2.0 if sc == "paper_delay_underestimate" else 1.0
        b = derive_bounds(T_range_s=box.T_range_s, delay_scale=scale,
                          slew_ml_per_h_per_s=slew_ml_per_h_per_s if c == NEW else None)
        tau_bound = (b.dtau_dt_max_slew_s_per_s if b.dtau_dt_max_slew_s_per_s is not None
                     else b.dtau_dt_max_zoh_s_per_s)
        out.append(
            f"| {sc} | {c} | [{_g(g.K_min_mmhg_h_per_ml.min())}, "
            f"{_g(g.K_max_mmhg_h_per_ml.max())}] in {_iv(box.K_range_mmhg_h_per_ml)} | "
            f"{_g(g.max_abs_dK_dt_mmhg_h_per_ml_per_s.max())} <= {_g(b.dK_dt_max)} | "
            f"[{_g(g.T_min_s.min())}, {_g(g.T_max_s.max())}] in {_iv(box.T_range_s)} | "
            f"{_g(g.max_abs_dT_dt_s_per_s.max())} <= {_g(b.dT_dt_max_s_per_s)} | "
            f"{_g(g.max_abs_dtau_dt_s_per_s.max())} <= {_g(tau_bound)} |")
    return out


def cohort_sections(folders: Sequence[Path]) -> list[str]:
    """Derived bounds vs the cohorts, and the criteria, for each given cohort folder."""
    if not folders:
        return ["### Held-out cohorts", "", "No cohort folder given: run "
                "`map-testbed cohort --patients 200 --seed 2001 --controllers lpv-2dof,pi,lpv "
                "--out DIR` (and seed 2002), then `map-testbed synthesis-report "
                "--two-dof-cohort DIR ...`.", ""]
    slew = load_two_dof_design().pump_slew_ml_per_h_per_s
    lines = ["### Derived bounds vs the visited ranges and rates (generated from the cohorts)",
             "", "Rates are the cohort's per-run maxima (finite differences at the 1 s period). "
             "The delay-rate bound of lpv-2dof uses its slew limit; the PI has none, so its "
             "bound is the ZOH one (above 1). `paper_delay_underestimate` has delay scale 2.", "",
             "| scenario | controller | K visited in box | max \\|dK/dt\\| <= bound | T visited "
             "in box | max dT/dt <= bound | max \\|dtau/dt\\| <= bound |",
             "|---|---|---|---|---|---|---|"]
    cohorts = [(f, *load_cohort(f)) for f in folders]
    for _, df, _ in cohorts:
        lines += bounds_rows(df, slew)
    lines += [""]
    for f, df, summary in cohorts:
        s = summary["settings"]
        lines += [f"### Held-out cohort: seed {s.get('seed')}, {s.get('n_patients')} patients "
                  f"(`map-testbed cohort`, folder `{f.name}`)", "",
                  f"{summary['interval']}.", "",
                  "| criterion (issue 10) | measured | met |", "|---|---|---|"]
        lines += [f"| {c} | {m} | {'yes' if ok else '**no**'} |"
                  for c, m, ok in criteria_rows(df, summary)]
        lines += ["", "Median IAE [mmHg s] per controller (paper-structure LPV, lpv-2dof, PI):",
                  ""]
        for sc in sorted(df.scenario.unique()):
            sub = df[df.scenario == sc]
            med = {c: sub[sub.controller == c].iae_mmhg_s.median() for c in (PAPER, NEW, BASE)}
            lines.append(f"- {sc}: " + ", ".join(f"{c} {_g(v)}" for c, v in med.items()))
        lines += [""]
    return lines


def two_dof_sections(docs: Path, cohorts: Sequence[Path] = (), n_patients: int = 6,
                     seed: int = 3003) -> list[str]:
    """All lpv-2dof sections of docs/synthesis.md."""
    static = (docs / STATIC_PART).read_text(encoding="utf-8").rstrip().splitlines()
    return [*static, "", *design_sections(), *coverage_sections(n_patients, seed),
            *cohort_sections([Path(c) for c in cohorts])]
