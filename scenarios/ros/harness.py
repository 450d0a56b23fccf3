"""Launch-free harness: run a scenario across three real processes and always clean up.

Used by ``map-testbed run``, ``map-testbed demo``, the integration tests and the benchmark::

    from scenarios.ros.harness import run_scenario
    result = run_scenario("paper_tracking", "results/tracking_lpv", controller="lpv")
    assert result.ok, result.message

Each run gets its own ROS domain (``ROS_DOMAIN_ID`` reserved with a lock file, so concurrent runs
never share one) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. The nodes are started as
``python -m <module>`` with a params file each (``--params-file``) derived from the scenario, and
their output goes to ``OUT/logs/<node>.log``. :meth:`Harness.close` (also on exceptions and on
test failure, via ``with``) stops every child - SIGINT, then SIGTERM, then SIGKILL - and removes
the Fast DDS shared-memory segments the dead processes left behind. Every child also holds the
read end of the harness's lifeline (:class:`map_interfaces.stopping.Lifeline`): if this process
dies without closing (SIGKILL), the children see it end and stop, marking the folder incomplete.

A scenario scheduled on the estimator (``scheduling.source: estimator``) adds the fourth node,
:mod:`scheduling_estimator.node`, started, watched and stopped like the other three.

Process-level faults (``controller_restart``, ``intruder_publisher``): the harness starts a
further process, :mod:`scenarios.ros.fault_agent`, which follows ``/clock``, kills the controller or
publishes as an intruder at the scenario's times, and asks the harness (``OUT/logs/fault_events``)
to start the controller again; the runner then gets ``command_grace_s`` (default 0.3 s) so that
steps go on while the controller is gone and the pump's watchdog decides.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from map_interfaces import params as ros_params
from map_interfaces.names import (
    CONTROLLER_NODE,
    ESTIMATOR_NODE,
    FAULT_AGENT_NODE,
    NODES,
    PATIENT_NODE,
    RUNNER_NODE,
)
from map_interfaces.scenario import Scenario, load_scenario, resolve_scenario_path
from map_interfaces.stopping import Lifeline, Stopped, stop_signals_ignored, stop_signals_raise
from scenarios.ros.processes import DomainLock, clean_fastdds_shm

MODULES = {PATIENT_NODE: "map_patient_node.node", CONTROLLER_NODE: "lpv_controller_node.node",
           RUNNER_NODE: "scenarios.ros.runner_node", FAULT_AGENT_NODE: "scenarios.ros.fault_agent",
           ESTIMATOR_NODE: "scheduling_estimator.node"}
_SCENARIO_PARAMS = {PATIENT_NODE: ros_params.PATIENT_PARAMS,
                    CONTROLLER_NODE: ros_params.CONTROLLER_PARAMS,
                    RUNNER_NODE: ros_params.RUNNER_PARAMS,
                    ESTIMATOR_NODE: ros_params.ESTIMATOR_PARAMS}


@dataclass
class RunResult:
    """Outcome of a three-process run."""

    returncode: int
    out_dir: Path
    message: str
    node_returncodes: dict[str, int | None] = field(default_factory=dict)
    logs: dict[str, Path] = field(default_factory=dict)
    wall_s: float = 0.0
    domain_id: int = -1

    @property
    def ok(self) -> bool:
        return self.returncode == 0


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _tail_error(path: Path) -> str:
    """The last 'error:' line of a node log (or its last line)."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    for ln in reversed(lines):
        if "error:" in ln or "Error" in ln:
            return ln
    return lines[-1] if lines else ""


class Harness:
    """Start the three nodes for one scenario; :meth:`wait` for the result; :meth:`close`.

    Parameters
    ----------
    scenario:
        Scenario file or shipped name.
    out_dir:
        Result folder (manifest, CSV, metrics, plots, summary, recording.mcap, logs/).
    controller:
        Control law for the controller node (default: the scenario's first).
    scenario_overrides:
        Top-level scenario fields to replace (e.g. ``{"duration_s": 120}``); the effective
        scenario is written to ``OUT/logs/scenario.yaml`` and given to every node.
    node_params:
        Extra parameters per node name (``{"map_patient_node": {"patient.T0_s": 0.0}}``).
    namespace:
        ROS namespace of the bed (``-r __ns:=...``), '' for none.
    domain_id:
        Use this ROS domain id (not reserved: the caller owns it); default: reserve a free one.
    real_time_factor, pace_until_s:
        Pacing (sim seconds per wall second, 0 = none) of the steps before ``pace_until_s`` of
        sim time (0 = all): the runner's parameters of these names.
    """

    def __init__(self, scenario: str | Path, out_dir: str | Path, *, controller: str | None = None,
                 scenario_overrides: dict[str, Any] | None = None,
                 node_params: dict[str, dict[str, Any]] | None = None, namespace: str = "",
                 domain_id: int | None = None, real_time_factor: float = 0.0,
                 pace_until_s: float = 0.0,
                 watchdog_timeout_s: float = 10.0, ready_timeout_s: float = 60.0,
                 record: bool = True, plots: bool = True,
                 extra_env: dict[str, str] | None = None,
                 command_grace_s: float | None = None, external_controller: str = "",
                 external_command: list[str] | None = None) -> None:
        self.out_dir = Path(out_dir).resolve()
        self.log_dir = self.out_dir / "logs"
        base = load_scenario(scenario)
        self.scenario: Scenario = base.with_overrides(**scenario_overrides) \
            if scenario_overrides else base
        self.scenario_path = resolve_scenario_path(scenario).resolve()
        self.controller = controller or self.scenario.controllers[0]
        self.node_params = node_params or {}
        self.namespace = namespace
        self.process_faults = [f for f in self.scenario.faults if f.process_level]
        #: The run's nodes besides the fault agent: three, four with the estimator.
        self.nodes: tuple[str, ...] = (
            (*NODES, ESTIMATOR_NODE) if self.scenario.scheduling.source == "estimator" else NODES)
        if command_grace_s is None:
            command_grace_s = 0.3 if self.process_faults else 0.0
        self.external = external_controller
        self.external_command = list(external_command or [])
        self.runner_params: dict[str, Any] = {
            "out_dir": str(self.out_dir), "external_controller": external_controller,
            "control_law": "" if external_controller else self.controller,
            "real_time_factor": float(real_time_factor),
            "pace_until_s": float(pace_until_s),
            "watchdog_timeout_s": float(watchdog_timeout_s),
            "ready_timeout_s": float(ready_timeout_s), "record": record, "plots": plots,
            "command_grace_s": float(command_grace_s)}
        # An explicit domain id is the caller's (e.g. two beds sharing one domain); otherwise
        # reserve a free one for the life of this harness.
        self._lock = DomainLock() if domain_id is None else None
        self.domain_id: int = self._lock.domain_id if self._lock is not None else int(
            domain_id if domain_id is not None else -1)
        self.env = dict(os.environ)
        self.env.update({"ROS_DOMAIN_ID": str(self.domain_id),
                         "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                         "PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0"})
        self.env.pop("ROS_LOCALHOST_ONLY", None)
        self.env.update(extra_env or {})
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._lifeline = Lifeline()  # children stop when this process ends, however it ends
        self.logs: dict[str, Path] = {}
        self._log_files: list[IO[bytes]] = []
        self._t0 = 0.0
        self._scenario_file = self.log_dir / "scenario.yaml"
        self.events_file = self.log_dir / "fault_events"
        self.events: list[str] = []
        self.restarts = 0
        self._files: dict[str, Path] = {}

    # --- parameters -------------------------------------------------------------------
    def params_for(self, node: str) -> dict[str, Any]:
        """The parameters ``node`` gets: scenario file + scenario-derived values + extras."""
        data = self.scenario.model_dump(mode="json")
        values: dict[str, Any] = {"scenario_file": str(self._scenario_file)}
        for sp in _SCENARIO_PARAMS[node]:
            cur: Any = data
            for part in sp.path.split("."):
                cur = cur[part]
            values[sp.path] = sp.none_as if cur is None else cur
        if node == CONTROLLER_NODE:
            values["control_law"] = self.controller
        if node == PATIENT_NODE:
            values["commander_node"] = self.external
        if node == RUNNER_NODE:
            values.update(self.runner_params)
        values.update(self.node_params.get(node, {}))
        return values

    def write_params(self) -> dict[str, Path]:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._scenario_file = self.log_dir / "scenario.yaml"
        self._scenario_file.write_text(
            yaml.safe_dump(self.scenario.model_dump(mode="json"), sort_keys=False),
            encoding="utf-8")
        files = {}
        for node in self.nodes:
            path = self.log_dir / f"{node}.params.yaml"
            path.write_text(yaml.safe_dump(ros_params.params_yaml(node, self.params_for(node)),
                                           sort_keys=False), encoding="utf-8")
            files[node] = path
        return files

    def command(self, node: str, params_file: Path) -> list[str]:
        if node == CONTROLLER_NODE and self.external:
            return self.external_command  # an outside controller: the user's command line
        cmd = [sys.executable, "-m", MODULES[node], "--ros-args", "--params-file",
               str(params_file)]
        if self.namespace:
            cmd += ["-r", f"__ns:={self.namespace}"]
        return cmd

    # --- processes --------------------------------------------------------------------
    def _spawn(self, node: str, params_file: Path, log_name: str) -> None:
        log_path = self.log_dir / f"{log_name}.log"
        f = log_path.open("wb")
        self._log_files.append(f)
        self.logs[node] = log_path
        self.procs[node] = subprocess.Popen(
            self.command(node, params_file), stdout=f, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env={**self.env, **self._lifeline.child_env()},
            pass_fds=self._lifeline.pass_fds, start_new_session=True)

    def start(self) -> Harness:
        files = self._files = self.write_params()
        self._t0 = time.monotonic()
        self._spawn(PATIENT_NODE, files[PATIENT_NODE], PATIENT_NODE)
        if ESTIMATOR_NODE in files:
            self._spawn(ESTIMATOR_NODE, files[ESTIMATOR_NODE], ESTIMATOR_NODE)
        if not self.external:
            self._spawn(CONTROLLER_NODE, files[CONTROLLER_NODE], CONTROLLER_NODE)
        elif self.external_command:
            self._spawn(CONTROLLER_NODE, files[CONTROLLER_NODE], self.external)
        if self.process_faults:
            self.events_file.write_text("", encoding="utf-8")
            agent_params = self.log_dir / f"{FAULT_AGENT_NODE}.params.yaml"
            agent_params.write_text(yaml.safe_dump(ros_params.params_yaml(FAULT_AGENT_NODE, {
                "scenario_file": str(self._scenario_file),
                "controller_pid": self.procs[CONTROLLER_NODE].pid,
                "events_file": str(self.events_file)})), encoding="utf-8")
            self._spawn(FAULT_AGENT_NODE, agent_params, FAULT_AGENT_NODE)
        self._spawn(RUNNER_NODE, files[RUNNER_NODE], RUNNER_NODE)
        return self

    def _poll_events(self) -> None:
        """Act on the fault agent's events (restart the controller it killed)."""
        if not self.process_faults:
            return
        try:
            lines = self.events_file.read_text(encoding="utf-8").splitlines()
        except OSError:
            return
        for line in lines[len(self.events):]:
            self.events.append(line)
            if line.startswith("restart"):
                old = self.procs[CONTROLLER_NODE]
                with contextlib.suppress(subprocess.TimeoutExpired):
                    old.wait(2.0)
                self.restarts += 1
                self._spawn(CONTROLLER_NODE, self._files[CONTROLLER_NODE],
                            f"{CONTROLLER_NODE}.restart{self.restarts}")

    def _expected_exit(self, node: str) -> bool:
        """The controller was killed on purpose (controller_restart) and not restarted yet."""
        if node != CONTROLLER_NODE or node not in self.procs:
            return False
        n_restart = sum(f.kind == "controller_restart" for f in self.process_faults)
        return self.restarts < n_restart and self.procs[CONTROLLER_NODE].poll() == -signal.SIGKILL

    def kill(self, node: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to one node (fault injection in tests)."""
        self.procs[node].send_signal(sig)

    def interrupt_runner(self, signum: int = signal.SIGINT) -> None:
        """Pass a stop signal to the runner: it flushes and marks the folder incomplete with the
        signal's name."""
        p = self.procs.get(RUNNER_NODE)
        if p is not None and p.poll() is None:
            p.send_signal(signum)

    def wait(self, timeout_s: float | None = None) -> RunResult:
        """Wait for the runner (and the nodes) to finish; never hangs past ``timeout_s``."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        runner = self.procs[RUNNER_NODE]
        dead_node: tuple[str, int] | None = None
        dead_since = 0.0
        grace = float(self.runner_params["watchdog_timeout_s"]) + 5.0
        watched = [node for node in self.nodes if node != RUNNER_NODE]
        while runner.poll() is None:
            self._poll_events()
            for node in watched:
                if node not in self.procs:
                    continue  # an outside controller the user started
                code = self.procs[node].poll()
                if code not in (None, 0) and dead_node is None and not self._expected_exit(node):
                    dead_node, dead_since = (node, code), time.monotonic()
            # a configuration error (exit 2) cannot recover: stop at once; otherwise let the
            # runner's watchdog name the silent node first
            if dead_node is not None and (dead_node[1] == 2
                                          or time.monotonic() - dead_since > grace):
                self.interrupt_runner()
                dead_since = time.monotonic()  # once more after another grace period
            if deadline is not None and time.monotonic() > deadline:
                self.interrupt_runner()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    runner.wait(10.0)
                return self._result(124, f"timed out after {timeout_s:g} s", dead_node)
            time.sleep(0.02)
        end = time.monotonic() + 5.0
        for node in (n for n in watched if n in self.procs):
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.procs[node].wait(max(end - time.monotonic(), 0.01))
            code = self.procs[node].poll()
            if code not in (None, 0) and dead_node is None:
                dead_node = (node, code)
        code = runner.returncode
        if dead_node is not None and dead_node[1] == 2:
            code = 2  # a node refused its configuration
        if code == 0 and dead_node is None:
            return self._result(0, f"complete -> {self.out_dir}", None)
        return self._result(code or 1, "", dead_node)

    def _result(self, code: int, message: str, dead: tuple[str, int] | None) -> RunResult:
        codes = {name: p.poll() for name, p in self.procs.items() if name != FAULT_AGENT_NODE}
        parts = [message] if message else []
        if dead is not None:
            why = _tail_error(self.logs[dead[0]]) if dead[1] > 0 else ""
            parts.append(f"{dead[0]} died during the run ({_describe_exit(dead[1])}"
                         + (f": {why}" if why else "") + f"); see {self.logs[dead[0]]}")
        runner_err = _tail_error(self.logs[RUNNER_NODE]) if code != 0 else ""
        if runner_err:
            parts.append(runner_err)
        for node in (n for n in self.nodes if n != RUNNER_NODE):
            c = codes.get(node)
            if node == CONTROLLER_NODE and self._expected_exit(node):
                continue
            if c not in (None, 0) and (dead is None or dead[0] != node):
                parts.append(f"{node}: {_describe_exit(c)}: {_tail_error(self.logs[node])}")
        return RunResult(code, self.out_dir, "; ".join(parts), codes, dict(self.logs),
                         time.monotonic() - self._t0, self.domain_id)

    def close(self) -> None:
        """Stop every child still alive (SIGINT, SIGTERM, SIGKILL) and clean shared memory.

        A second stop signal while closing is ignored: the children must not be left behind.
        """
        with stop_signals_ignored():
            self._close()

    def _close(self) -> None:
        for sig, wait_s in ((signal.SIGINT, 3.0), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [p for p in self.procs.values() if p.poll() is None]
            if not alive:
                break
            for p in alive:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, sig)
            end = time.monotonic() + wait_s
            for p in alive:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(max(end - time.monotonic(), 0.01))
        for f in self._log_files:
            f.close()
        self._log_files.clear()
        self._lifeline.close()
        clean_fastdds_shm()
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> Harness:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_scenario(scenario: str | Path, out_dir: str | Path, *, timeout_s: float | None = None,
                 **kwargs: Any) -> RunResult:
    """Run ``scenario`` in three processes (see :class:`Harness`) and return the result.

    SIGINT, SIGTERM or SIGHUP to this process stop the run: the signal is passed to the runner,
    which marks the folder incomplete with its name, and the result's code is ``128 + signal``.
    """
    with stop_signals_raise(), Harness(scenario, out_dir, **kwargs) as h:
        try:
            return h.wait(timeout_s)
        except Stopped as stop:
            h.interrupt_runner(stop.signum)
            with contextlib.suppress(subprocess.TimeoutExpired, Stopped):
                h.procs[RUNNER_NODE].wait(15.0)
            return h._result(stop.exit_code, f"{stop.reason}; result folder marked incomplete",
                             None)
