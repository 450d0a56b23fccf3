"""The spin loop and readiness checks every node executable shares (imports rclpy).

:func:`run_node` is the one ``main`` of the node executables (patient, controller, runner, fault
agent): rclpy's own signal handlers are off; SIGINT, SIGTERM and SIGHUP, and the end of the
launcher that started the node (its lifeline, :mod:`map_interfaces.stopping`), raise
:class:`~map_interfaces.stopping.Stopped` in the loop so that a node can still publish and flush
(``on_interrupt``) before shutting down; a configuration error
(:class:`map_interfaces.errors.MapTestbedConfigError`) prints one line and exits 2.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from map_interfaces.errors import MapTestbedConfigError
from map_interfaces.stopping import (
    Stopped,
    ignore_stop_signals,
    install_stop_handlers,
    stop_behind,
    watch_lifeline,
)


class LockstepNode(Protocol):
    """What the default loop of :func:`run_node` needs from a node besides ``rclpy.node.Node``."""

    finished: str | None
    error: str | None
    exit_on_complete: bool

    def poll(self) -> None: ...

    def linger(self, failed: bool) -> None:
        """Called before the node leaves (``failed``: on its error)."""


def teardown(executor: Any, node: Any) -> None:
    """Shut down an executor, destroy a node and rclpy, ignoring a second Ctrl-C / SIGTERM
    (which must not raise inside rclpy's C++ destructors)."""
    import rclpy

    ignore_stop_signals()
    if executor is not None:
        with contextlib.suppress(Exception):
            executor.shutdown(timeout_sec=1.0)
    if node is not None:
        with contextlib.suppress(Exception):
            node.destroy_node()
    rclpy.try_shutdown()


def spin_until_done(node: Any, executor: Any) -> int:
    """The default body: ``spin_once`` and ``node.poll()`` until the node is done
    (``node.linger`` before it leaves)."""
    import rclpy

    while rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
        node.poll()
        if node.error is not None:
            node.linger(failed=True)
            return 1
        if node.finished is not None and node.exit_on_complete:
            node.linger(failed=False)
            return 0
    return 0


def run_node(factory: Callable[[], Any], args: list[str] | None = None, *, name: str,
             body: Callable[[Any, Any], int] = spin_until_done,
             on_interrupt: Callable[[Any, Stopped], int] | None = None,
             on_crash: Callable[[Any, BaseException], None] | None = None) -> int:
    """Init rclpy, build the node, run ``body(node, executor)``; return the exit code.

    Exit codes: ``body``'s (0 done, 1 failed), 2 configuration error, ``128 + signal`` when
    stopped (130 SIGINT, 143 SIGTERM or a lost launcher, 129 SIGHUP; ``on_interrupt(node, stop)``
    may flush and choose the code), also when the stop surfaced re-wrapped by C++
    (:func:`~map_interfaces.stopping.stop_behind`). Any other exception calls
    ``on_crash(node, exc)`` (flush, mark the result incomplete) and propagates (traceback, 1).
    """
    from rclpy.executors import ExternalShutdownException

    install_stop_handlers()
    watch_lifeline()
    code = init_rclpy(args, name)
    if code:
        return code
    node: Any = None
    executor: Any = None
    try:
        try:
            node = factory()
        except (MapTestbedConfigError, OSError) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
            return 2
        executor = make_executor()
        executor.add_node(node)
        return body(node, executor)
    except Stopped as stop:
        return _stopped(node, stop, on_interrupt)
    except ExternalShutdownException:
        return 0
    except Exception as exc:
        behind = stop_behind(exc)
        if behind is not None:
            return _stopped(node, behind, on_interrupt)
        if node is not None and on_crash is not None:
            on_crash(node, exc)
        raise
    finally:
        teardown(executor, node)


def _stopped(node: Any, stop: Stopped, on_interrupt: Callable[[Any, Stopped], int] | None) -> int:
    if node is not None and on_interrupt is not None:
        return on_interrupt(node, stop)
    return stop.exit_code


def init_rclpy(args: list[str] | None, name: str) -> int:
    """``rclpy.init`` without signal handlers; a bad ``--ros-args`` / ``--params-file`` prints
    one line naming the problem and returns 2 (0 when initialised)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=args if args is not None else sys.argv,
                   signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # RCLError: unparsable arguments or parameters file
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        text = text.split(", at /")[0]
        print(f"{name}: error: {text}", file=sys.stderr, flush=True)
        return 2
    return 0


def make_executor() -> Any:
    """The executor of the spin loops, always driven by ``spin_once`` (signals stay handled).

    rclpy's ``EventsExecutor`` by default: on 2 cores it runs the one-hour lockstep 2.4x faster
    than ``SingleThreadedExecutor`` (5.5 s vs 13 s), whose per-callback wait-set rebuild in
    Python dominates. ``MAP_TESTBED_EXECUTOR=single`` selects the classic one.
    """
    if os.environ.get("MAP_TESTBED_EXECUTOR", "events") != "single":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def writer_matched(node: Any, publisher: Any, topic: str, required: Sequence[str]) -> bool:
    """True once ``publisher`` is matched with every reader of ``topic`` the graph shows, and
    the graph shows a reader from each node in ``required``.

    Counting matches alone is fooled by an extra reader (``map-testbed echo``) that matched
    before a required peer; the graph alone is fooled by discovery running ahead of matching.
    """
    infos = node.get_subscriptions_info_by_topic(node.resolve_topic_name(topic))
    node_names = {i.node_name for i in infos}
    if not set(required) <= node_names:
        return False
    return bool(publisher.get_subscription_count() >= len(infos))


def runner_left(step_subscription: Any) -> str | None:
    """``"runner gone"`` once no runner publishes ``scenario/step`` any more (after readiness).

    The runner's latched final ``runner/info`` normally ends a node first; this covers a runner
    that was killed or whose last message was lost, so that no node waits forever.
    """
    return "runner gone" if step_subscription.get_publisher_count() == 0 else None


def missing_writers(checks: Sequence[tuple[Any, Any, str, Sequence[str]]]) -> list[str]:
    """``'<topic>' readers (<peers>)`` for each (node, publisher, topic, peers) not yet matched."""
    return [f"'{topic}' readers ({', '.join(peers)})" for node, pub, topic, peers in checks
            if not writer_matched(node, pub, topic, peers)]


def missing_publishers(checks: Sequence[tuple[Any, str, str]]) -> list[str]:
    """``'<topic>' writer (<who>)`` for each (subscription, topic, who) no writer matches yet
    (``who`` '' is left out)."""
    return [f"'{topic}' writer" + (f" ({who})" if who else "") for sub, topic, who in checks
            if sub.get_publisher_count() < 1]
