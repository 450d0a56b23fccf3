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
from typing import Any

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.registry import slug
from map_interfaces.scenario import Scenario, load_scenario, shipped_scenario_dirs
from map_interfaces.values import NO_COMMAND, NOT_SAMPLE_REJECTIONS
from scenarios.engine.closed_loop import StepRecord, simulate
from scenarios.engine.formatting import fixed, jsonable, md_table
from scenarios.engine.law_options import with_law_params

FAULT_DIR = shipped_scenario_dirs()[1]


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
    path: str = "in-process"
    commands_missing: int = 0
    resync_jump_ml_per_h: float = math.nan

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


def _first(records: Sequence[StepRecord], t0: float, pred: object) -> float:
    for r in records:
        if r.t_s >= t0 and pred(r):  # type: ignore[operator]
            return r.t_s - t0
    return math.nan




def evaluate(scenario: Scenario, controller: str, records: Sequence[StepRecord], *,
             samples_lost: int | None = None, path: str = "in-process") -> FaultOutcome:
    """Judge a run of a fault scenario against ``scenario.expect``.

    ``samples_lost`` defaults to rows expected minus rows given; a three-process run passes the
    count from its recording.
    """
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
    lost = scenario.n_steps - len(records) if samples_lost is None else samples_lost
    lost = max(lost, scenario.n_steps - len(records))
    jump = max((abs(b.delivered_ml_per_h - a.delivered_ml_per_h)
                for a, b in zip(records, records[1:], strict=False)
                if "controller_resync" in b.alarms.split("|")), default=math.nan)
    missing = sum(r.mode == NO_COMMAND for r in records)
    checks = [
        Check("samples_lost", lost == 0, f"{lost} of {scenario.n_steps}"),
        Check("rate_within_limits", all(0 <= r.infusion_ml_per_h <= limit for r in records),
              f"max {rate_max:.1f} ml/h, limit {limit}"),
        Check("rejected_not_integrated", _rejected_not_integrated(records), "x_e frozen on rejection"),
    ]
    for kind in exp.alarms:
        checks.append(Check(f"alarm:{kind}", kind in raised, f"raised: {raised or 'none'}"))
    for kind in exp.absent_alarms:
        checks.append(Check(f"no_alarm:{kind}", kind not in raised, f"raised: {raised or 'none'}"))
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
    if exp.max_resync_jump_ml_per_h is not None:
        checks.append(Check("max_resync_jump_ml_per_h", jump <= exp.max_resync_jump_ml_per_h,
                            f"{jump:.3f} <= {exp.max_resync_jump_ml_per_h} ml/h at the restart"))
    if exp.delivered_after_detect_ml_per_h is not None:
        rate = exp.delivered_after_detect_ml_per_h
        window = [r for r in records if start + detect <= r.t_s < end] if detect == detect else []
        wrong = [r.t_s for r in window if r.delivered_ml_per_h != rate]
        checks.append(Check("delivered_after_detect_ml_per_h", bool(window) and not wrong,
                            f"{len(window)} steps from detection to the fault end, "
                            f"{len(wrong)} not at {rate:g} ml/h"))
    if exp.delivered_holds_last_command:
        # every run of silent steps (a late answer under load is one too) holds the rate the
        # pump had: the one delivered just before, or a command that reached the pump in the
        # silent step itself, after the runner's grace (the killed controller's last answer)
        silent = [i for i, r in enumerate(records) if r.t_s >= start and r.mode == NO_COMMAND]
        wrong = [records[i].t_s for i in silent if i == 0 or not _holds(records[i - 1], records[i])]
        checks.append(Check("delivered_holds_last_command", bool(silent) and not wrong,
                            f"{len(silent)} silent steps, {len(wrong)} not at the rate before"))
    if exp.delivered_equals_commanded:
        wrong = [r.t_s for r in records if r.mode != NO_COMMAND
                 and r.delivered_ml_per_h != r.infusion_ml_per_h]
        checks.append(Check("delivered_equals_commanded", not wrong,
                            f"{len(wrong)} steps differ" + (f" (first t = {wrong[0]:g} s)"
                                                            if wrong else "")))
    return FaultOutcome(
        scenario=scenario.name, controller=controller,
        faults=", ".join(sorted({f.kind for f in scenario.faults})), behaviour=exp.behaviour.strip(),
        time_to_detect_s=detect, time_to_fallback_s=fallback, time_to_recover_s=recover,
        map_true_min_mmhg=min(y), map_true_max_mmhg=max(y), max_rate_ml_per_h=rate_max,
        samples_lost=lost, alarms_raised=raised, checks=checks, path=path,
        commands_missing=missing, resync_jump_ml_per_h=jump)


def _holds(before: StepRecord, silent: StepRecord) -> bool:
    """A silent step's pump kept its rate: the one delivered before, or a command it received
    late in this step (its command changed, and it delivers that)."""
    late = silent.infusion_ml_per_h != before.infusion_ml_per_h
    return silent.delivered_ml_per_h == (silent.infusion_ml_per_h if late else
                                         before.delivered_ml_per_h)


def _rejected_not_integrated(records: Sequence[StepRecord]) -> bool:
    """A step whose sample was rejected (or that ran in FALLBACK) leaves the integrator unchanged.

    ``x_e_mmhg_s`` is the integrator state at each step's time, so a sample at step k that was
    integrated shows up as a change between rows k and k + 1; a bumpless re-seed on recovery is
    the one allowed change.
    """
    for cur, nxt in zip(records, records[1:], strict=False):
        if NO_COMMAND in (cur.mode, nxt.mode) or "controller_resync" in nxt.alarms:
            continue  # no controller state to compare / a restarted controller's re-seed
        rejected = cur.mode != "auto" or bool(set(cur.alarms.split("|")) - NOT_SAMPLE_REJECTIONS - {""})
        if rejected and "recovered" not in nxt.alarms and nxt.x_e_mmhg_s != cur.x_e_mmhg_s:
            return False
    return True


def is_process_level(scenario: Scenario) -> bool:
    return any(f.process_level for f in scenario.faults) or bool(
        scenario.expect is not None and scenario.expect.ros_only)


def fault_scenarios(include_process_level: bool = False) -> list[Path]:
    """The shipped fault scenarios; by default those the in-process loop can run."""
    paths = sorted(FAULT_DIR.glob("*.yaml"))
    if include_process_level:
        return paths
    return [p for p in paths if not is_process_level(load_scenario(p))]


def records_from_run(run_dir: str | Path) -> list[StepRecord]:
    """The rows of a result folder's ``timeseries.csv`` as :class:`StepRecord` objects."""
    from scenarios.engine.results import read_timeseries

    series = read_timeseries(run_dir)
    names = StepRecord.columns()
    n = len(series[names[0]])
    types = {name: f.type for name, f in StepRecord.__dataclass_fields__.items()}
    out = []
    for i in range(n):
        values: dict[str, Any] = {}
        for name in names:
            v = series[name][i]
            t = str(types[name])
            values[name] = ("" if isinstance(v, float) and math.isnan(v) else str(v)) \
                if t in ("str", "<class 'str'>") else (int(v) if t in ("int", "<class 'int'>")
                                                       else float(v))
        out.append(StepRecord(**values))
    return out


#: Pacing of runs with an intruder: discovering a new participant takes wall time (~0.1-1 s),
#: which at the unpaced speed (~1000 steps/s) would be hundreds of sim seconds.
INTRUDER_REAL_TIME_FACTOR = 50.0
#: Sim time paced after the last intruder leaves: the graph shows it gone up to ~2 s of wall time
#: later (100 s of sim at 50x); the rest of the run is unpaced.
INTRUDER_PACE_AFTER_S = 100.0


def intruder_pace_until_s(scenario: Scenario) -> float | None:
    """Sim time up to which a run with intruders is paced (None: no intruder, no pacing).

    Pacing starts at 0: the fault agent starts with the bed, and the pump must have discovered its
    participant before the intruder appears (pacing from 10 s before the intruder left a loaded
    machine 1.2 s of wall time for that, and the pump saw the intruder 96 s of sim late)."""
    ends = [f.start_s + f.duration_s for f in scenario.faults if f.kind == "intruder_publisher"]
    return max(ends) + INTRUDER_PACE_AFTER_S if ends else None

#: Per-step topics whose every step must be in the recording (samples lost otherwise).
RECORDED_STEP_TOPICS = ("map", "scheduling", "patient/truth", "pump/status", "scenario/step")


def recording_counts(run_dir: str | Path, namespace: str = "") -> dict[str, int]:
    """Distinct step stamps per per-step topic in ``recording.mcap`` (+ the controller's
    commands, ``infusion_rate[controller]``)."""
    from scenarios.ros.recording import read_messages

    prefix = namespace.rstrip("/") + "/"
    stamps: dict[str, set[int]] = {t: set() for t in (*RECORDED_STEP_TOPICS,
                                                       "infusion_rate[controller]")}
    for topic, _, msg in read_messages(Path(run_dir) / "recording.mcap"):
        name = topic[len(prefix):] if topic.startswith(prefix) else topic
        if name == "infusion_rate":
            if not str(msg.header.frame_id).startswith("lpv_controller_node:"):
                continue
            name = "infusion_rate[controller]"
        if name in stamps:
            st = msg.header.stamp
            fid = str(msg.header.frame_id)
            key = int(fid.split(":", 1)[1]) if fid.startswith("resent_at_ns:") else \
                int(st.sec) * 1_000_000_000 + int(st.nanosec)
            stamps[name].add(key)
    return {t: len(v) for t, v in stamps.items()}


def run_ros(scenario_path: Path, kind: str, out_dir: Path, *, timeout_s: float = 600.0,
            law_params: dict[str, dict[str, Any]] | None = None) -> FaultOutcome:
    """Run one fault scenario across three processes (plus the fault agent) and judge it."""
    from scenarios.ros.harness import run_scenario

    scenario = with_law_params(load_scenario(scenario_path), law_params or {})
    until_s = intruder_pace_until_s(scenario)
    result = run_scenario(scenario_path, out_dir, controller=kind, plots=False,
                          timeout_s=timeout_s,
                          scenario_overrides={"controller": scenario.controller.model_dump(
                              mode="json")} if law_params else None,
                          real_time_factor=INTRUDER_REAL_TIME_FACTOR if until_s else 0.0,
                          pace_until_s=until_s or 0.0)
    records = records_from_run(out_dir) if (out_dir / "timeseries.csv").exists() else []
    counts = recording_counts(out_dir) if (out_dir / "recording.mcap").exists() else {}
    recorded = min((counts.get(t, 0) for t in RECORDED_STEP_TOPICS), default=0)
    if not records:
        raise RuntimeError(f"{scenario.name} / {kind}: three-process run failed: "
                           f"{result.message}")
    outcome = evaluate(scenario, kind, records, samples_lost=scenario.n_steps - recorded,
                       path="ros2")
    if not result.ok:
        outcome.checks.append(Check("run_complete", False, result.message))
    return outcome


def run_fault_table(out_dir: str | Path, *, gain_grid: GainGrid | None = None,
                    paths: Sequence[Path] | None = None, ros: bool = False,
                    progress: object = None, controllers: Sequence[str] | None = None,
                    law_params: dict[str, dict[str, Any]] | None = None) -> list[FaultOutcome]:
    """Run every fault scenario with each of its controllers (or ``controllers``); write the
    table; return outcomes.

    Process-level scenarios (and every scenario with ``ros=True``) run across processes
    (:func:`run_ros`, result folders under ``OUT/runs/``); the others in-process.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    outcomes = []
    for path in paths or fault_scenarios(include_process_level=True):
        scenario = with_law_params(load_scenario(path), law_params or {})
        for kind in controllers or scenario.controllers:
            if callable(progress):
                progress(f"{scenario.name} / {kind}")
            if ros or is_process_level(scenario):
                outcomes.append(run_ros(Path(path), kind,
                                        out / "runs" / f"{Path(path).stem}_{slug(kind)}",
                                        law_params=law_params))
                continue
            res = simulate(scenario, kind, gain_grid=gain_grid)
            outcomes.append(evaluate(scenario, kind, res.records))
    (out / "fault_table.json").write_text(json.dumps(  # NaN (not measured) as null: valid JSON
        jsonable([{**asdict(o), "passed": o.passed} for o in outcomes]), indent=2,
        allow_nan=False) + "\n")
    (out / "fault_table.md").write_text(render_markdown(outcomes))
    return outcomes


def render_markdown(outcomes: Sequence[FaultOutcome]) -> str:
    lines = [
        "# Fault table",
        "",
        "Generated by `map-testbed faults --out DIR`: path `in-process` is the in-process closed "
        "loop (the stepping function the ROS nodes share), `ros2` a run across three processes "
        "(process-level faults always; every scenario with `--ros`). Times in sim seconds from "
        "the first fault start (detect, fallback) or from the last fault end (recover); '-' = "
        "did not happen. Samples lost: steps missing from the CSV or (ros2) from the MCAP "
        "recording; commands missing: steps the controller did not answer (the pump decided).",
        "",
        *md_table(("scenario", "controller", "path", "detect [s]", "fallback [s]", "recover [s]",
                   "MAP min-max [mmHg]", "max rate [ml/h]", "resync step [ml/h]", "samples lost",
                   "commands missing", "alarms", "pass"), [(
            o.scenario, o.controller, o.path, fixed(o.time_to_detect_s, 0),
            fixed(o.time_to_fallback_s, 0), fixed(o.time_to_recover_s, 0),
            f"{o.map_true_min_mmhg:.1f}-{o.map_true_max_mmhg:.1f}", f"{o.max_rate_ml_per_h:.1f}",
            fixed(o.resync_jump_ml_per_h, 2), o.samples_lost, o.commands_missing,
            ", ".join(o.alarms_raised) or "none", "PASS" if o.passed else "FAIL")
            for o in outcomes]),
        "", "## Expected behaviour and criteria", ""]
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
