"""How fast a bed notices a second bed or a foreign publisher, and what the graph guard costs
(docs/safety.md, "One bed per namespace").

    python benchmarks/bed_guard.py [--repeat 5] [--real-time-factor 50]

For each repeat a bed runs (three processes, PI, a one-hour scenario paced at
``--real-time-factor``); once it has written 20 rows, either a second ``map_patient_node``
(``duplicate``) or a fresh node that only creates a publisher on ``map`` (``foreign``) is started
in the same namespace and domain. It prints the wall time from the moment the newcomer exists
(the foreign node prints it; the duplicate's latched ``patient/info`` arrives) to the runner's
final ``runner/info`` (the run stopped), the steps the bed wrote meanwhile, and the manifest's
reason. Then, with the
nodes in one process, the cost of one graph check (``GraphGuard.check``) and of the per-step
publisher look-up of the pump (``GraphGuard.strangers``, the list is cached by count).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from map_interfaces import names as n
from map_interfaces import wire as w
from scenarios.engine.results import read_manifest
from scenarios.ros.harness import MODULES, Harness

SCENARIO = {"schema_version": 1, "name": "bed_guard", "duration_s": 3600.0,
            "control_period_s": 1.0, "seed": 7,
            "reference": [{"t_s": 0, "map_mmhg": 70}, {"t_s": 10, "map_mmhg": 80}],
            "controllers": ["pi"]}
FOREIGN = """
import sys, time, rclpy
from sensor_msgs.msg import FluidPressure
from map_interfaces import wire as w
rclpy.init()
node = rclpy.create_node("foreign")
node.create_publisher(FluidPressure, "map", w.STEP_QOS)
print(time.time(), flush=True)
time.sleep(float(sys.argv[1]))
"""


def _rows(csv: Path) -> int:
    try:
        return max(len(csv.read_text().splitlines()) - 1, 0)
    except OSError:
        return 0


def one(case: str, tmp: Path, rtf: float) -> tuple[float, int, int, str]:
    """(newcomer exists -> run stopped [s], rows before the newcomer, rows written, reason)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    path = tmp / "bed.yaml"
    path.write_text(yaml.safe_dump(SCENARIO), encoding="utf-8")
    out = tmp / case
    with Harness(path, out, controller="pi", real_time_factor=rtf, plots=False,
                 record=False) as h:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=h.domain_id)
        watcher = rclpy.create_node("bed_guard_benchmark", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)  # the global one is bound to no context
        executor.add_node(watcher)
        seen: dict[str, list[float]] = {"patient": [], "final": []}
        watcher.create_subscription(DiagnosticArray, n.PATIENT_INFO_TOPIC, lambda m: seen[
            "patient"].append(time.time()), w.RECORDER_INFO_QOS)
        watcher.create_subscription(DiagnosticArray, n.RUNNER_INFO_TOPIC, lambda m: seen[
            "final"].append(time.time()) if w.run_finished(m) else None, w.RECORDER_INFO_QOS)
        csv = out / "timeseries.csv"
        while _rows(csv) < 20:
            executor.spin_once(timeout_sec=0.02)
        before = _rows(csv)
        cmd = ([sys.executable, "-m", MODULES[n.PATIENT_NODE], "--ros-args", "--params-file",
                str(out / "logs" / f"{n.PATIENT_NODE}.params.yaml")] if case == "duplicate"
               else [sys.executable, "-c", FOREIGN, "30"])
        n_patient = len(seen["patient"])
        spawn = time.time()
        other = subprocess.Popen(cmd, env=h.env, stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True)
        try:
            end = time.monotonic() + 60
            while not seen["final"] and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.02)
            if case == "foreign":
                assert other.stdout is not None
                born = float(other.stdout.readline())
            else:
                # the duplicate's "waiting for peers"; unseen (the bed stopped first): its spawn
                born = seen["patient"][n_patient] if len(seen["patient"]) > n_patient else spawn
        finally:
            other.kill()
            other.wait()
            executor.shutdown()
            watcher.destroy_node()
            rclpy.try_shutdown(context=ctx)
        h.wait(30)
    manifest = read_manifest(out)
    return (seen["final"][0] - born, before, int(manifest["n_steps_written"]),
            str(manifest["reason"]))


def guard_costs(repeat: int = 2000) -> tuple[float, float, float]:
    """[us] of GraphGuard.check, of strangers() (cached) and of one publishers' list read."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from map_patient_node.node import PatientNode
    from scenarios.ros.processes import DomainLock

    lock = DomainLock()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lock.domain_id)
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "s.yaml"
            path.write_text(yaml.safe_dump(SCENARIO), encoding="utf-8")
            node: Any = PatientNode(context=ctx, parameter_overrides=[
                Parameter("scenario_file", value=str(path))])
        node.guard.start()
        resolved = node.resolve_topic_name(n.INFUSION_TOPIC)

        def per_call_us(fn: Any) -> float:
            t = time.perf_counter()
            for _ in range(repeat):
                fn()
            return (time.perf_counter() - t) / repeat * 1e6
        costs = (per_call_us(node.guard.check),
                 per_call_us(lambda: node.guard.strangers(n.INFUSION_TOPIC, n.CONTROLLER_NODE)),
                 per_call_us(lambda: node.get_publishers_info_by_topic(resolved)))
        node.destroy_node()
        return costs
    finally:
        rclpy.try_shutdown(context=ctx)
        lock.release()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--real-time-factor", type=float, default=50.0)
    args = ap.parse_args()
    assert w.TOPICS  # the contract loads
    for case in ("duplicate", "foreign"):
        walls, extra = [], []
        for i in range(args.repeat):
            with tempfile.TemporaryDirectory() as d:
                wall, before, written, reason = one(case, Path(d), args.real_time_factor)
            walls.append(wall)
            extra.append(written - before)
            print(f"{case} {i + 1}: stopped {wall:.2f} s after it appeared, {written - before} "
                  f"steps written after its start: {reason[:100]}", flush=True)
        print(f"{case}: appeared -> run stopped: median {statistics.median(walls):.2f} s, max "
              f"{max(walls):.2f} s; steps after its start: median {statistics.median(extra):g}, "
              f"max {max(extra)} (at {args.real_time_factor:g}x real time)", flush=True)
    check, strangers, info = guard_costs()
    print(f"guard check: {check:.0f} us per call (every 0.1 s); pump's per-step look-up: "
          f"{strangers:.0f} us (cached by count) vs {info:.0f} us reading the list", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
