"""The runner's lockstep bookkeeping, without rclpy: answers by stamp, readiness of the run, the
effective scenario, the watchdog's diagnosis, the result row of each step and the pacing (spin
loops on any executor with ``spin_once``).

Per step ``k`` the runner waits until it holds, all for ``t_k``, the patient's ``map``,
``scheduling``, ``patient/truth`` and ``pump/status``, the controller's ``infusion_rate`` and
``controller/status``, and, when the scenario schedules on the estimator, the estimator's
``scheduling/estimate`` (decoded by :mod:`map_interfaces.wire`); :meth:`Answers.record` then
rebuilds the row the in-process loop writes (:func:`scenarios.engine.closed_loop.make_record`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lpv_controller_node.law import ControlOutput
from map_interfaces import names as n
from map_interfaces.errors import ScenarioError
from map_interfaces.messages import ControllerInfo, EstimatorInfo, PatientInfo
from map_interfaces.scenario import Scenario, parse_scenario
from map_interfaces.stamps import stamp_to_s
from map_interfaces.values import EXTERNAL, NO_COMMAND, ControllerMode
from map_patient_node.patient import Measurement
from scenarios.engine.closed_loop import StepRecord, make_record
from scenarios.engine.results import ResultWriter, read_manifest

#: (topic, owner) of every answer a step waits for.
ANSWERS = (
    (n.MAP_TOPIC, n.PATIENT_NODE),
    (n.SCHEDULING_TOPIC, n.PATIENT_NODE),
    (n.TRUTH_TOPIC, n.PATIENT_NODE),
    (n.INFUSION_TOPIC, n.CONTROLLER_NODE),
    (n.CONTROLLER_STATUS_TOPIC, n.CONTROLLER_NODE),
    (n.PUMP_STATUS_TOPIC, n.PATIENT_NODE),
    (n.ESTIMATE_TOPIC, n.ESTIMATOR_NODE),  # expected only when the scenario schedules on it
)
#: What the controller needs before it can answer (a missing one is not a silent controller).
MEASURE_TOPICS = (n.MAP_TOPIC, n.SCHEDULING_TOPIC, n.TRUTH_TOPIC, n.ESTIMATE_TOPIC)
CONTROL_TOPICS = (n.INFUSION_TOPIC, n.CONTROLLER_STATUS_TOPIC)
#: Sections of the scenario each node owns (the effective scenario merges them).
PATIENT_SECTIONS = ("seed", "patient", "noise", "oracle_error", "pump")
CONTROLLER_SECTIONS = ("controller", "scheduling")


def estimated(scenario: Scenario) -> bool:
    """The run schedules on the estimator: a fourth process answers every step."""
    return scenario.scheduling.source == "estimator"


def ready_owners(scenario: Scenario, external: bool) -> tuple[str, ...]:
    """The nodes whose latched info must say ready before the first step."""
    owners = (n.PATIENT_NODE,) if external else (n.PATIENT_NODE, n.CONTROLLER_NODE)
    return (*owners, n.ESTIMATOR_NODE) if estimated(scenario) else owners


#: The runner's own parameters: (name, default, description with unit, lower, upper bound).
RUNNER_SETTINGS: tuple[tuple[str, object, str, float | None, float | None], ...] = (
    ("out_dir", "", "Result folder; '' = results/<scenario>_<controller>_ros.", None, None),
    ("control_law", "", "Expected control law of the controller node; '' = any.", None, None),
    ("real_time_factor", 0.0, "Pacing: sim seconds per wall second; 0 = as fast as possible [-].",
     0.0, 1e6),
    ("pace_until_s", 0.0, "Sim time from which the steps run unpaced; 0 = paced to the end [s].",
     0.0, 1e9),
    ("watchdog_timeout_s", 10.0, "Wall time a node may take to answer one step [s].", 0.01, 3600.0),
    ("ready_timeout_s", 60.0, "Wall time to wait for the other nodes [s].", 0.1, 3600.0),
    ("record", True, "Write every topic to OUT_DIR/recording.mcap [bool].", None, None),
    ("plots", True, "Draw the PNG plots at the end [bool].", None, None),
    ("command_grace_s", 0.0, "Wall time to wait for the controller's command before the step goes "
     "on without one (the pump's watchdog decides); 0 = a silent controller fails the run [s].",
     0.0, 3600.0),
    ("external_controller", "", "Node name of an outside controller that follows the minimal "
     "contract (docs/controllers.md); '' = the shipped lpv_controller_node.", None, None),
    ("live", False, "Serve the bed live over the Foxglove WebSocket protocol, view only "
     "(scenarios.ros.live) [bool].", None, None),
    ("live_host", "127.0.0.1", "Address the live view binds to; anything but loopback is "
     "reachable from other machines.", None, None),
    ("live_port", 8765, "TCP port of the live view; 0 = any free port (logged) [-].", 0, 65535),
    ("live_max_rate_hz", 100.0, "Most steps per wall second the live view shows (the recording "
     "keeps every step); 0 = every step [1/s].", 0.0, 1e6),
)


@dataclass(frozen=True)
class RunnerSettings:
    """The runner's own parameters (:data:`RUNNER_SETTINGS`), as declared."""

    out_dir: str
    control_law: str
    real_time_factor: float
    pace_until_s: float
    watchdog_timeout_s: float
    ready_timeout_s: float
    record: bool
    plots: bool
    command_grace_s: float
    external_controller: str
    live: bool
    live_host: str
    live_port: int
    live_max_rate_hz: float


class RunFailed(RuntimeError):
    """The run cannot go on; the message names the node and the step."""


#: What a step waits for when an outside controller (minimal contract) commands the pump: the
#: patient's answers only; the command is the one the pump applied (``pump/status``).
EXTERNAL_ANSWERS = tuple((t, o) for t, o in ANSWERS if t not in CONTROL_TOPICS)


class Answers:
    """Decoded answers by topic and step stamp; answers for steps already written are dropped.

    ``external`` (the minimal contract): no ``controller/status``, and the row's command is the
    one the pump reports it received (the pump identifies its commander on the graph).
    """

    def __init__(self, scenario: Scenario, period_ns: int, external: bool = False) -> None:
        self.scenario = scenario
        self.h_ns = period_ns
        self.external = external
        self.estimated = estimated(scenario)
        self.expected = tuple(a for a in (EXTERNAL_ANSWERS if external else ANSWERS)
                              if self.estimated or a[0] != n.ESTIMATE_TOPIC)
        self.store: dict[str, dict[int, Any]] = {t: {} for t, _ in ANSWERS}
        self.now_ns = 0
        # alarms of controller answers that came too late for their own row (a controller that
        # joins the run mid-step answers after the command timeout): reported on the next row
        self.carried_alarms: list[str] = []

    def put(self, topic: str, ns: int, value: Any) -> str | None:
        """Keep an answer of step ``ns``. An answer no node of this bed sends - for a step not
        started yet, or a second one for a step - is not kept: its text is returned."""
        if ns > self.now_ns or (ns == self.now_ns and ns in self.store[topic]):
            k = ns / self.h_ns
            return (f"a second answer on '{topic}' for step {k:g}" if ns == self.now_ns else
                    f"an answer on '{topic}' for step {k:g}, which has not started")
        if ns == self.now_ns:
            self.store[topic][ns] = value
        elif topic == n.CONTROLLER_STATUS_TOPIC and value.alarms:
            self.carried_alarms.append(value.alarms)
        return None

    def missing(self, ns: int, timed_out: bool = False) -> list[tuple[str, str]]:
        """(topic, owner) still missing for step ``ns``; after a command timeout, the patient's."""
        return [(topic, owner) for topic, owner in self.expected if ns not in self.store[topic]
                and not (timed_out and topic in CONTROL_TOPICS)]

    def done(self, ns: int) -> None:
        """Step ``ns`` is written: late answers of past steps are never used (their alarms are
        carried to the next row)."""
        self.now_ns = max(self.now_ns, ns + self.h_ns)
        for s in self.store.values():
            for old in [k for k in s if k <= ns]:
                del s[old]

    def record(self, ns: int, reference_mmhg: float, timed_out: bool = False) -> StepRecord:
        """The row of step ``ns``, equal to the in-process loop's for the same step."""
        a = self.store
        h = self.scenario.control_period_s
        sample, rho_hat, truth, pump = (a[n.MAP_TOPIC][ns], a[n.SCHEDULING_TOPIC][ns],
                                        a[n.TRUTH_TOPIC][ns], a[n.PUMP_STATUS_TOPIC][ns])
        estimate = a[n.ESTIMATE_TOPIC][ns] if self.estimated else None
        if estimate is not None:
            rho_hat = estimate.scheduling
        meas = Measurement(truth.t_s, sample.map_mmhg, truth.map_true_mmhg,
                           truth.output_disturbance_mmhg, truth.K_mmhg_h_per_ml, truth.T_s,
                           truth.tau_s)
        command, status = a[n.INFUSION_TOPIC].get(ns), a[n.CONTROLLER_STATUS_TOPIC].get(ns)
        answered = not timed_out and command is not None and status is not None
        if self.external:
            answered = math.isfinite(pump.commanded_ml_per_h)
            out = ControlOutput(meas.t_s, pump.commanded_ml_per_h if answered
                                else pump.delivered_ml_per_h, ControllerMode.AUTO,
                                u_a_ml_per_h=math.nan, x_e_mmhg_s=math.nan)
        elif command is not None and status is not None and not timed_out:
            out = ControlOutput(meas.t_s, command.rate_ml_per_h, ControllerMode(status.mode),
                                u_a_ml_per_h=status.u_a_ml_per_h, x_e_mmhg_s=status.x_e_mmhg_s,
                                saturated=status.saturated,
                                scheduling_clamped=status.scheduling_clamped,
                                measurement_valid=status.measurement_valid)
        else:
            out = ControlOutput(meas.t_s, pump.delivered_ml_per_h, ControllerMode.STOPPED,
                                u_a_ml_per_h=math.nan, x_e_mmhg_s=math.nan,
                                measurement_valid=False)
        own = status.alarms if answered and status and not self.external else ""
        alarms = "|".join(x for x in (*self.carried_alarms, own, pump.alarms) if x)
        self.carried_alarms = []
        if not answered and status is not None and status.alarms and not self.external:
            self.carried_alarms.append(status.alarms)  # its command did not count: next row
        rec = make_record(meas, rho_hat, reference_mmhg, out, map_mmhg=sample.map_mmhg,
                          map_stamp_s=stamp_to_s(sample.stamp_ns, h, self.h_ns),
                          delivered_ml_per_h=pump.delivered_ml_per_h,
                          faults=pump.faults, alarms=alarms, estimate=estimate)
        if not answered:
            return dataclasses.replace(rec, mode=NO_COMMAND)
        return dataclasses.replace(rec, mode=EXTERNAL) if self.external else rec


def effective_scenario(runner: Scenario, infos: Mapping[str, Any], expected_kind: str = "",
                       external: bool = False) -> tuple[Scenario, str]:
    """The run's scenario: the runner's timeline + the patient's and controller's own sections.

    ``infos`` are the nodes' latched infos by node name. With an outside controller
    (``external``) the controller section is the runner's and the kind is ``expected_kind``
    (the outside node's name). An estimator must have been started with the controller's
    ``scheduling`` section.
    """
    patient: PatientInfo = infos[n.PATIENT_NODE]
    controller: ControllerInfo | None = None if external else infos.get(n.CONTROLLER_NODE)
    estimator: EstimatorInfo | None = infos.get(n.ESTIMATOR_NODE)
    data = runner.model_dump(mode="json")
    pdoc = json.loads(patient.scenario_json)
    cdoc = json.loads(controller.scenario_json) if controller is not None else data
    for name, other in ((n.PATIENT_NODE, pdoc), (n.CONTROLLER_NODE, cdoc)):
        if other["control_period_s"] != data["control_period_s"]:
            raise RunFailed(f"{name} uses control_period_s = {other['control_period_s']} s, "
                            f"the runner {data['control_period_s']} s: start all nodes with "
                            "the same scenario and period")
    for key in PATIENT_SECTIONS:
        data[key] = pdoc[key]
    for key in CONTROLLER_SECTIONS:
        data[key] = cdoc[key]
    if data["scheduling"]["source"] != runner.scheduling.source:
        raise RunFailed(f"{n.CONTROLLER_NODE} schedules on the {data['scheduling']['source']}, "
                        f"the runner's scenario on the {runner.scheduling.source}: start all "
                        "nodes with the same scenario")
    if estimator is not None:
        edoc = json.loads(estimator.scenario_json)
        if edoc["scheduling"] != data["scheduling"] or \
                edoc["control_period_s"] != data["control_period_s"]:
            raise RunFailed(f"{n.ESTIMATOR_NODE} uses other scheduling settings or another "
                            "control period than the controller: start all nodes with the "
                            "same scenario")
    kind = (controller.controller or "?") if controller is not None else expected_kind
    if expected_kind and kind != expected_kind:
        raise RunFailed(f"{n.CONTROLLER_NODE} runs {kind!r}, the runner expects {expected_kind!r}")
    if pdoc.get("faults") != data.get("faults"):
        raise RunFailed(f"{n.PATIENT_NODE} injects other faults than the runner's scenario: "
                        "start all nodes with the same scenario")
    try:
        return parse_scenario(data, source="effective scenario"), kind
    except ScenarioError as exc:
        raise RunFailed(str(exc)) from None


def open_result_writer(settings: RunnerSettings, scenario: Scenario, kind: str,
                       namespace: str, *, before_start: bool = False) -> ResultWriter:
    """The run's result folder (``results/<scenario>_<kind>_ros`` unless ``out_dir`` is set).

    ``before_start``: the folder of a run that failed before its first step; if the folder is
    another run's still marked running (a second bed with the same ``out_dir``), it is left
    alone and ``<folder>_failed_<pid>`` beside it is written instead.
    """
    out = Path(settings.out_dir or f"results/{scenario.name}_{kind}_ros")
    if before_start and (out / "manifest.json").exists() and \
            read_manifest(out).get("reason") == "running":
        out = out.with_name(f"{out.name}_failed_{os.getpid()}")
    return ResultWriter(out, scenario, kind, path_kind="ros2-three-process", extra={
        "ros": {"namespace": namespace,
                "recording": "recording.mcap" if settings.record else None,
                "real_time_factor": settings.real_time_factor,
                "pace_until_s": settings.pace_until_s or None,
                "live": settings.live}})


def pace(executor: Any, wall0: float, t_s: float, settings: RunnerSettings) -> None:
    """Real-time pacing: spin until step ``t_s`` is due, ``t_s / X`` wall seconds after step 0
    (``wall0``, monotonic); X = ``real_time_factor``, 0 = no pacing. Steps from
    ``pace_until_s`` on (0 = none) run unpaced: a run spends wall time only while it needs it (a
    process-level fault must be seen on the DDS graph)."""
    until_s = settings.pace_until_s
    if settings.real_time_factor > 0.0 and (until_s <= 0.0 or t_s < until_s):
        target = wall0 + t_s / settings.real_time_factor
        while (left := target - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=min(left, 0.1))


def spin_while(executor: Any, busy: Callable[[], bool], timeout_s: float) -> None:
    """Spin in 50 ms slices while ``busy()`` holds, at most ``timeout_s`` wall seconds."""
    deadline = time.monotonic() + timeout_s
    while busy() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def await_answers(executor: Any, answers: Answers, k: int, period_s: float,
                  settings: RunnerSettings, *, check: Callable[[], None],
                  on_timeout: Callable[[], None], publishers: Callable[[str], int]) -> bool:
    """Spin until ``answers`` holds every answer of step ``k``; True if its command timed out.

    ``check()`` runs after each spin (a node that failed says so at once, on its latched info).
    With ``command_grace_s`` > 0, a controller still silent after that wall time while the
    patient answered gets ``on_timeout()`` (the runner publishes the command timeout) and the
    step goes on without it. An answer missing for ``watchdog_timeout_s`` raises
    :class:`RunFailed` with :func:`diagnose`'s message (``publishers(topic)``: writers left).
    """
    ns = k * answers.h_ns
    started = time.monotonic()
    deadline, timed_out = started + settings.watchdog_timeout_s, False
    while missing := answers.missing(ns, timed_out):
        executor.spin_once(timeout_sec=0.01 if settings.command_grace_s else 0.05)
        check()
        now = time.monotonic()
        if (settings.command_grace_s > 0 and not timed_out
                and now - started > settings.command_grace_s and controller_silent(missing)):
            timed_out = True
            on_timeout()
            deadline = now + settings.watchdog_timeout_s
            continue
        if now > deadline:
            raise RunFailed(diagnose(k, period_s, settings.watchdog_timeout_s, missing,
                                     publishers))
    return timed_out


def controller_silent(missing: list[tuple[str, str]]) -> bool:
    """Only the controller's answers are missing (the patient answered the step)."""
    return any(t in CONTROL_TOPICS for t, _ in missing) and not any(
        t in MEASURE_TOPICS for t, _ in missing)


#: The reason of a run that failed before its first step (its folder holds the manifest only).
BEFORE_START = "failed before start: "


def final_state(complete: bool, reason: str) -> str:
    """``runner/info`` state at the end: complete, failed (watchdog, error, before the start)
    or incomplete."""
    if complete:
        return "complete"
    failed = "watchdog" in reason or "error" in reason or reason.startswith(BEFORE_START)
    return "failed" if failed else "incomplete"


def diagnose(k: int, period_s: float, watchdog_s: float, missing: list[tuple[str, str]],
             publishers: Callable[[str], int]) -> str:
    """The watchdog's message: which node did not answer step ``k`` and whether it is gone."""
    waits = False
    measured = not any(t in (n.MAP_TOPIC, n.SCHEDULING_TOPIC, n.TRUTH_TOPIC) for t, _ in missing)
    if measured and any(t in CONTROL_TOPICS for t, _ in missing):
        # the pump's report follows the command: the controller (or the estimator it waits
        # for) is the one that is silent
        waits = any(t == n.PUMP_STATUS_TOPIC for t, _ in missing)
        missing = [(t, o) for t, o in missing if t != n.PUMP_STATUS_TOPIC]
    order = (n.PATIENT_NODE, n.ESTIMATOR_NODE)  # the controller waits for both
    owners = sorted({o for _, o in missing},
                    key=lambda o: order.index(o) if o in order else len(order))
    culprit = owners[0]
    topics = [t for t, o in missing if o == culprit]
    gone = [t for t in topics if publishers(t) == 0]
    state = "its process is gone (no publisher left on " + ", ".join(
        f"'{t}'" for t in gone) + ")" if gone else "it is still on the graph but silent"
    msg = (f"watchdog: {culprit} did not answer step {k} (t = {k * period_s:g} s) within "
           f"{watchdog_s:g} s: missing " + ", ".join(f"'{t}'" for t in topics) + f"; {state}")
    if culprit in order and n.CONTROLLER_NODE in owners:
        msg += f" ({n.CONTROLLER_NODE} waits for it)"
    if waits:
        msg += f" ({n.PATIENT_NODE}'s pump waits for its command)"
    return msg
