"""Taking over a running controller (pure): operator requests, a rejoining controller, the
events a supervisor raised.

The controller node queues the ``controller/operator`` messages it receives and applies them at
the next step, before the law runs (MANUAL with a rate, AUTO, STOP); a bad request never stops
the loop, it is refused with a reason the node logs. A controller started in the middle of a run
rejoins from the pump's rate (:func:`rejoin`). :func:`new_events` turns the supervisor's
transitions and alarms since the last step into the messages of ``controller/mode`` and
``alarms``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from lpv_controller_node.law import ControlInput, Controller, LawRunner
from lpv_controller_node.safety import SupervisedController
from map_interfaces.messages import AlarmEvent, ModeEvent, OperatorRequest
from map_interfaces.values import ControllerMode


def apply_operator_requests(controller: Controller, kind: str, t_s: float,
                            requests: Sequence[OperatorRequest]) -> list[str]:
    """Apply ``requests`` in order at ``t_s``; return one warning per refused request."""
    warnings = []
    for r in requests:
        if not isinstance(controller, SupervisedController):
            warnings.append(f"operator request {r.key!r} refused: the {kind} law is not supervised")
            continue
        try:
            if r.key == "manual":
                controller.request_manual(t_s, float(r.value), reason=f"operator: manual {r.value} ml/h")
            elif r.key == "auto":
                controller.request_auto(t_s, reason="operator: auto")
            elif r.key == "stop":
                controller.request_stop(t_s, reason="operator: stop")
            else:
                raise ValueError("key must be manual, auto or stop")
        except ValueError as exc:  # includes ControllerConfigError (a non-finite rate)
            warnings.append(f"operator request {r.key!r} {r.value!r} refused: {exc}")
    return warnings


def rejoin(controller: Controller, rate_ml_per_h: float, inp: ControlInput) -> None:
    """A (re)started controller joins a running bed: its first command continues ``rate``."""
    runner = controller.law if isinstance(controller, SupervisedController) else controller
    if math.isfinite(inp.map_mmhg) and isinstance(runner, LawRunner):
        runner.resync(rate_ml_per_h, inp)
    if isinstance(controller, SupervisedController):
        controller.rate_ml_per_h = rate_ml_per_h


def new_events(controller: Controller, n_seen: int, kind: str,
               source: str) -> tuple[list[ModeEvent], list[AlarmEvent]]:
    """Mode transitions after the first ``n_seen`` and the alarms raised since the last call."""
    if not isinstance(controller, SupervisedController):
        return [], []
    transitions = controller.transitions
    previous = transitions[n_seen - 1][1].value if n_seen else ControllerMode.STOPPED.value
    modes = []
    for t, mode, reason in transitions[n_seen:]:
        modes.append(ModeEvent(mode.value, reason, t, previous, kind))
        previous = mode.value
    alarms = [AlarmEvent(a.kind.value, a.priority.value, a.t_s, source, a.message)
              for a in controller.drain_alarms()]
    return modes, alarms
