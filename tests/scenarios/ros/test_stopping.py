"""Stopping a run (issue 14): whatever ends the launcher, no node outlives it, and a run that did
not finish under its owner is never marked complete; the recording stays readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from map_interfaces.names import CONTROLLER_NODE, PATIENT_NODE, RUNNER_NODE
from scenarios.engine.results import read_manifest
from scenarios.ros.harness import MODULES, Harness
from scenarios.ros.processes import DomainLock
from scenarios.ros.recording import read_messages

pytestmark = pytest.mark.ros
CLI = str(Path(sys.executable).parent / "map-testbed")


def processes_of(marker: str) -> list[int]:
    """Pids of the processes whose command line mentions ``marker`` (the run's folder)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            pids.append(int(d.name))
    return pids


def wait_rows(csv: Path, rows: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if csv.exists() and len(csv.read_text().splitlines()) > rows:
            return
        time.sleep(0.1)
    raise AssertionError(f"{csv}: fewer than {rows} rows after {timeout_s} s")


def wait_gone(marker: str, timeout_s: float) -> list[int]:
    end = time.monotonic() + timeout_s
    while (left := processes_of(marker)) and time.monotonic() < end:
        time.sleep(0.1)
    return left


@pytest.mark.parametrize(("sig", "code", "cause"), [
    (signal.SIGINT, 130, "SIGINT"), (signal.SIGTERM, 143, "SIGTERM"),
    (signal.SIGHUP, 129, "SIGHUP"), (signal.SIGKILL, -9, "launcher gone")])
def test_signal_to_the_launcher_stops_every_node(sig: int, code: int, cause: str,
                                                 tmp_path: Path) -> None:
    out = tmp_path / f"run_{signal.Signals(sig).name}"

    def like_a_background_job() -> None:  # a non-interactive shell's `cmd &` ignores SIGINT
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    launcher = subprocess.Popen(
        [CLI, "run", "paper_tracking", "--controller", "pi", "--real-time-factor", "100",
         "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        preexec_fn=like_a_background_job, start_new_session=True)
    try:
        wait_rows(out / "timeseries.csv", 40)
        assert len(processes_of(str(out))) >= 3  # patient, controller, runner
        launcher.send_signal(sig)  # to the launcher's PID alone
        assert launcher.wait(15) == code, launcher.stderr.read().decode() if launcher.stderr else ""
        left = wait_gone(str(out), 10.0)
        assert not left, f"still running after 10 s: {left}"
    finally:
        for pid in processes_of(str(out)):
            os.kill(pid, signal.SIGKILL)
        if launcher.poll() is None:
            launcher.kill()
    manifest = read_manifest(out)
    assert manifest["complete"] is False
    assert cause in manifest["reason"], manifest["reason"]
    assert 40 <= manifest["n_steps_written"] < 3600
    assert any(t == "/map" for t, _, _ in read_messages(out / "recording.mcap"))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_three_terminals_the_nodes_leave_with_the_runner(sig: int, tmp_path: Path) -> None:
    """No launcher: the nodes are started by hand; when the runner stops, they exit."""
    out = tmp_path / f"terminals_{signal.Signals(sig).name}"
    lock = DomainLock()
    env = {k: v for k, v in os.environ.items() if k != "MAP_TESTBED_LIFELINE_FD"}
    env.update(ROS_DOMAIN_ID=str(lock.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    files = Harness("paper_tracking", out, controller="pi", real_time_factor=100.0,
                    domain_id=lock.domain_id).write_params()
    procs = {node: subprocess.Popen([sys.executable, "-m", MODULES[node], "--ros-args",
                                     "--params-file", str(files[node])], env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for node in (PATIENT_NODE, CONTROLLER_NODE, RUNNER_NODE)}
    try:
        wait_rows(out / "timeseries.csv", 40)
        procs[RUNNER_NODE].send_signal(sig)
        for node in (PATIENT_NODE, CONTROLLER_NODE):
            assert procs[node].wait(25 if sig == signal.SIGKILL else 20) == 0  # a bound, not a wait
        procs[RUNNER_NODE].wait(20)  # it finalizes the folder (plots) after telling the nodes
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        lock.release()
    manifest = read_manifest(out)
    assert manifest["complete"] is False
    if sig == signal.SIGTERM:
        assert manifest["reason"] == "interrupted (SIGTERM)"
    else:
        assert manifest["reason"] == "running"  # killed: it could not say more, never complete
    # the recording keeps what was written (a killed runner: every complete chunk)
    messages = read_messages(out / "recording.mcap")
    assert sig == signal.SIGKILL or any(t == "/map" for t, _, _ in messages)
