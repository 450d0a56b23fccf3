"""A stop signal that lands while C++ runs Python code (rclpy building a message) surfaces as a
pybind11 ``TypeError``, not as :class:`Stopped`: the node must still stop as on that signal
(the CI failure of stop 16: a SIGTERM left a result folder 'running')."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from typing import Any

import pytest

from map_interfaces.node_runtime import run_node
from map_interfaces.stopping import Stopped, install_stop_handlers, stop_behind


@pytest.fixture
def own_handlers() -> Iterator[None]:
    """install_stop_handlers / run_node change this process's handlers: put them back."""
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP,
                                            signal.SIGALRM)}
    yield
    signal.setitimer(signal.ITIMER_REAL, 0.0)
    for s, h in old.items():
        signal.signal(s, h)


def test_a_signal_during_deserialization_is_rewrapped_and_found(own_handlers: None) -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    install_stop_handlers()
    signal.signal(signal.SIGALRM, signal.getsignal(signal.SIGTERM))  # the same handler
    n = 400_000  # building this message runs Python setters for a while (validation)
    data = serialize_message(JointState(name=["x"] * n, position=[0.0] * n))
    caught: BaseException | None = None
    for _ in range(5):  # the timer must fire inside the C++ call, not around it
        signal.setitimer(signal.ITIMER_REAL, 0.02)
        try:
            deserialize_message(data, JointState)
            signal.setitimer(signal.ITIMER_REAL, 0.0)
        except BaseException as exc:  # noqa: BLE001 - what the C++ boundary turns it into
            caught = exc
            if not isinstance(exc, Stopped):
                break
    assert caught is not None, "the timer never fired during deserialization"
    if isinstance(caught, Stopped):
        pytest.skip("the signal landed outside the C++ call each time")
    found = stop_behind(caught)
    assert isinstance(found, Stopped) and found.exit_code == 128 + signal.SIGALRM


def test_stop_behind_ignores_other_errors() -> None:
    try:
        try:
            raise KeyError("a")
        except KeyError as inner:
            raise RuntimeError("b") from inner
    except RuntimeError as exc:
        assert stop_behind(exc) is None
    assert stop_behind(Stopped(15, "interrupted (SIGTERM)")).exit_code == 143  # type: ignore[union-attr]


class _Node:
    def destroy_node(self) -> None:
        pass


def test_run_node_treats_a_rewrapped_stop_as_the_stop(own_handlers: None) -> None:
    seen: list[Any] = []

    def body(node: Any, executor: Any) -> int:
        try:
            raise Stopped(signal.SIGTERM, "interrupted (SIGTERM)")
        except Stopped as stop:
            raise TypeError("Unable to convert function return value") from stop

    code = run_node(_Node, [], name="t", body=body,
                    on_interrupt=lambda node, stop: seen.append(stop.reason) or stop.exit_code,
                    on_crash=lambda node, exc: seen.append("crash"))
    assert code == 143 and seen == ["interrupted (SIGTERM)"]


def test_run_node_lets_a_crash_flush_then_propagate(own_handlers: None) -> None:
    seen: list[str] = []

    def body(node: Any, executor: Any) -> int:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        run_node(_Node, [], name="t", body=body,
                 on_crash=lambda node, exc: seen.append(f"crashed: {exc}"))
    assert seen == ["crashed: boom"]
