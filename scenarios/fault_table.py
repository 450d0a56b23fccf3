"""Fault scenarios: judge each run against its ``expect`` block and tabulate the evidence.

``map-testbed faults --out DIR`` runs every scenario under ``scenarios/faults/`` with each of its
controllers and writes ``DIR/fault_table.md`` and ``DIR/fault_table.json``: fault, expected
behaviour, observed time to detect (first required alarm after the fault starts), time to
fallback, time to recover, true-MAP minimum and maximum from the fault start on, samples lost
(rows expected minus rows written), and whether every criterion passed. Nothing in the table is
written by hand.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lpv_controller_node.gain_grid import GainGrid
from scenarios.closed_loop import StepRecord, simulate
from scenarios.schema import SCENARIO_DIR, Scenario, load_scenario

FAULT_DIR = SCENARIO_DIR / "faults"


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class FaultOutcome:
    scenario: str
    controller: str
    faults: str
    behaviour: str
    time_to_detect_s: float
    time_to_fallback_s: float
    time_to_recover_s: float
    map_true_min_mmhg: float
    map_true_max_mmhg: float
    max_rate_ml_per_h: float
    samples_lost: int
    alarms_raised: list[str] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


def _first(records: Sequence[StepRecord], t0: float, pred: object) -> float:
    for r in records:
        if r.t_s >= t0 and pred(r):  # type: ignore[operator]
            return r.t_s - t0
    return math.nan


def evaluate(scenario: Scenario, controller: str, records: Sequence[StepRecord]) -> FaultOutcome:
    """Judge a run of a fault scenario against ``scenario.expect``."""
    exp = scenario.expect
    if exp is None or not scenario.faults:
        raise ValueError(f"{scenario.name}: not a fault scenario (needs faults and expect)")
    start = min(f.start_s for f in scenario.faults)
    end = max(f.start_s + f.duration_s for f in scenario.faults)
    raised = sorted({k for r in records for k in r.alarms.split("|") if k})
    wanted = set(exp.alarms)
    detect = _first(records, start, lambda r: bool(wanted & set(r.alarms.split("|")))) \
        if wanted else _first(records, start, lambda r: bool(r.alarms))
    fallback = _first(records, start, lambda r: r.mode == "fallback")
    recover = _first(records, end, lambda r: r.mode == "auto") if end < records[-1].t_s else math.nan
    y = [r.map_true_mmhg for r in records if r.t_s >= start]  # judged from the fault start
    rate_max = max(r.infusion_ml_per_h for r in records)
    limit = scenario.controller.limits.max_rate_ml_per_h
    checks = [
        Check("samples_lost", len(records) == scenario.n_steps,
              f"{scenario.n_steps - len(records)} of {scenario.n_steps}"),
        Check("rate_within_limits", all(0 <= r.infusion_ml_per_h <= limit for r in records),
              f"max {rate_max:.1f} ml/h, limit {limit}"),
        Check("rejected_not_integrated", _rejected_not_integrated(records), "x_e frozen on rejection"),
    ]
    for kind in exp.alarms:
        checks.append(Check(f"alarm:{kind}", kind in raised, f"raised: {raised or 'none'}"))
    if exp.no_alarms:
        checks.append(Check("no_alarms", not raised, f"raised: {raised or 'none'}"))
    if exp.detect_within_s is not None:
        checks.append(Check("detect_within_s", detect <= exp.detect_within_s,
                            f"{detect:.1f} s <= {exp.detect_within_s} s"))
    if exp.fallback_within_s is not None:
        checks.append(Check("fallback_within_s", fallback <= exp.fallback_within_s,
                            f"{fallback:.1f} s <= {exp.fallback_within_s} s"))
    if exp.no_fallback:
        checks.append(Check("no_fallback", math.isnan(fallback), f"fallback after {fallback} s"))
    if exp.recovers_within_s is not None:
        checks.append(Check("recovers_within_s", recover <= exp.recovers_within_s,
                            f"{recover:.1f} s <= {exp.recovers_within_s} s"))
    if exp.map_true_min_mmhg is not None:
        checks.append(Check("map_true_min_mmhg", min(y) >= exp.map_true_min_mmhg,
                            f"{min(y):.1f} >= {exp.map_true_min_mmhg}"))
    if exp.map_true_max_mmhg is not None:
        checks.append(Check("map_true_max_mmhg", max(y) <= exp.map_true_max_mmhg,
                            f"{max(y):.1f} <= {exp.map_true_max_mmhg}"))
    return FaultOutcome(
        scenario=scenario.name, controller=controller,
        faults=", ".join(sorted({f.kind for f in scenario.faults})), behaviour=exp.behaviour.strip(),
        time_to_detect_s=detect, time_to_fallback_s=fallback, time_to_recover_s=recover,
        map_true_min_mmhg=min(y), map_true_max_mmhg=max(y), max_rate_ml_per_h=rate_max,
        samples_lost=scenario.n_steps - len(records), alarms_raised=raised, checks=checks)


_NOT_REJECTIONS = {"scheduling_out_of_box", "fallback_safe_rate", "recovered"}


def _rejected_not_integrated(records: Sequence[StepRecord]) -> bool:
    """A step whose sample was rejected (or that ran in FALLBACK) leaves the integrator unchanged.

    ``x_e_mmhg_s`` is the integrator state at each step's time, so a sample at step k that was
    integrated shows up as a change between rows k and k + 1; a bumpless re-seed on recovery is
    the one allowed change.
    """
    for cur, nxt in zip(records, records[1:], strict=False):
        rejected = cur.mode != "auto" or bool(set(cur.alarms.split("|")) - _NOT_REJECTIONS - {""})
        if rejected and "recovered" not in nxt.alarms and nxt.x_e_mmhg_s != cur.x_e_mmhg_s:
            return False
    return True


def fault_scenarios() -> list[Path]:
    return sorted(FAULT_DIR.glob("*.yaml"))


def run_fault_table(out_dir: str | Path, *, gain_grid: GainGrid | None = None,
                    paths: Sequence[Path] | None = None) -> list[FaultOutcome]:
    """Run every fault scenario with each of its controllers; write the table; return outcomes."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    outcomes = []
    for path in paths or fault_scenarios():
        scenario = load_scenario(path)
        for kind in scenario.controllers:
            res = simulate(scenario, kind, gain_grid=gain_grid)
            outcomes.append(evaluate(scenario, kind, res.records))
    (out / "fault_table.json").write_text(json.dumps(
        [{**asdict(o), "passed": o.passed} for o in outcomes], indent=2, default=_nan_null) + "\n")
    (out / "fault_table.md").write_text(render_markdown(outcomes))
    return outcomes


def _nan_null(v: object) -> object:
    return None if isinstance(v, float) and math.isnan(v) else str(v)


def _s(v: float) -> str:
    return "-" if math.isnan(v) else f"{v:.0f}"


def render_markdown(outcomes: Sequence[FaultOutcome]) -> str:
    lines = [
        "# Fault table",
        "",
        "Generated by `map-testbed faults --out DIR` (in-process closed loop, the stepping function "
        "the ROS nodes share). Times in seconds from the first fault start (detect, fallback) or "
        "from the last fault end (recover); '-' = did not happen.",
        "",
        "| scenario | controller | detect [s] | fallback [s] | recover [s] | MAP min-max [mmHg] "
        "| max rate [ml/h] | samples lost | alarms | pass |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        lines.append(
            f"| {o.scenario} | {o.controller} | {_s(o.time_to_detect_s)} | "
            f"{_s(o.time_to_fallback_s)} | {_s(o.time_to_recover_s)} | "
            f"{o.map_true_min_mmhg:.1f}-{o.map_true_max_mmhg:.1f} | {o.max_rate_ml_per_h:.1f} | "
            f"{o.samples_lost} | {', '.join(o.alarms_raised) or 'none'} | "
            f"{'PASS' if o.passed else 'FAIL'} |")
    lines += ["", "## Expected behaviour and criteria", ""]
    seen = set()
    for o in outcomes:
        if o.scenario in seen:
            continue
        seen.add(o.scenario)
        lines += [f"### {o.scenario} ({o.faults})", "", o.behaviour, ""]
        for oo in outcomes:
            if oo.scenario == o.scenario:
                failed = [c for c in oo.checks if not c.passed]
                crit = "; ".join(f"{c.name}: {c.detail}" for c in oo.checks)
                lines.append(f"- {oo.controller}: {'PASS' if not failed else 'FAIL'} ({crit})")
        lines.append("")
    return "\n".join(lines)
