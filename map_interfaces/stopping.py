"""How a run stops (pure, stdlib only): stop signals, exit codes, and the launcher's lifeline.

- SIGINT, SIGTERM and SIGHUP raise :class:`Stopped` (a ``KeyboardInterrupt``) in the main thread,
  whatever disposition the process inherited (a background job of a non-interactive shell starts
  with SIGINT ignored), so every process can flush and mark its result incomplete with the
  signal's name; the exit code follows the shell convention ``128 + signal number`` (130, 143,
  129).
- The lifeline: a launcher (``map-testbed run``, the harness) creates a pipe, keeps the write end
  and passes the read end to each child (``MAP_TESTBED_LIFELINE_FD``). It never writes: when the
  launcher ends, however it ends (SIGKILL included), the kernel closes the write end and the
  children read end-of-file. A child then stops as on SIGTERM, with the reason
  ``launcher gone``. Processes started by hand (three terminals) have no lifeline.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
LIFELINE_ENV = "MAP_TESTBED_LIFELINE_FD"
LAUNCHER_GONE = "launcher gone"

_lifeline_lost = threading.Event()


class Stopped(KeyboardInterrupt):
    """A stop signal (or the launcher's end) arrived: ``reason`` for the manifest, ``exit_code``."""

    def __init__(self, signum: int, reason: str) -> None:
        super().__init__(reason)
        self.signum = signum
        self.reason = reason
        self.exit_code = 128 + signum


def stop_behind(exc: BaseException) -> Stopped | None:
    """The :class:`Stopped` that caused ``exc``, if any.

    A stop signal can arrive while C++ runs Python code (rclpy builds a message in
    ``deserialize_message`` inside a subscription callback); pybind11 then re-raises the
    :class:`Stopped` as a ``TypeError`` whose cause it is. Found through ``__cause__`` and
    ``__context__``.
    """
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, Stopped):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


def _raise_stopped(signum: int, frame: object) -> None:
    if _lifeline_lost.is_set():
        raise Stopped(signum, f"interrupted ({LAUNCHER_GONE})")
    raise Stopped(signum, f"interrupted ({signal_name(signum)})")


def install_stop_handlers() -> None:
    """SIGINT, SIGTERM, SIGHUP raise :class:`Stopped` from now on (main thread only)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _raise_stopped)


def ignore_stop_signals() -> None:
    """While tearing down: a second signal must not raise inside C++ destructors."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextmanager
def stop_signals_raise() -> Iterator[None]:
    """Within the block the stop signals raise :class:`Stopped`; the old handlers come back."""
    with _handlers(_raise_stopped):
        yield


@contextmanager
def stop_signals_ignored() -> Iterator[None]:
    """Within the block the stop signals are ignored (cleaning up must not be interrupted)."""
    with _handlers(signal.SIG_IGN):
        yield


@contextmanager
def _handlers(handler: Any) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # signals are only ever handled in the main thread
        return
    old = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)


class Lifeline:
    """The launcher's side: a pipe whose read end its children watch (see the module docstring)."""

    def __init__(self) -> None:
        self.read_fd, self.write_fd = os.pipe()  # both non-inheritable by default

    def child_env(self) -> dict[str, str]:
        return {LIFELINE_ENV: str(self.read_fd)}

    @property
    def pass_fds(self) -> tuple[int, ...]:
        return (self.read_fd,)

    def close(self) -> None:
        for fd in (self.read_fd, self.write_fd):
            try:
                os.close(fd)
            except OSError:
                pass


def watch_lifeline(environ: Any = os.environ) -> bool:
    """The child's side: if a lifeline was passed, stop this process when it breaks.

    A daemon thread blocks on the read end; at end-of-file it sends SIGTERM to its own process,
    whose handler raises :class:`Stopped` with the reason ``launcher gone``. Returns True when a
    lifeline is watched.
    """
    text = environ.get(LIFELINE_ENV, "")
    if not text.isdigit():
        return False
    fd = int(text)
    try:
        os.fstat(fd)
    except OSError:
        return False

    def wait() -> None:
        try:
            while os.read(fd, 64):
                pass
        except OSError:
            pass
        _lifeline_lost.set()
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=wait, name="lifeline", daemon=True).start()
    return True
