"""Operator requests to a supervised controller (pure): MANUAL with a rate, AUTO, STOP.

The controller node queues the ``controller/operator`` messages it receives and applies them at
the next step, before the law runs; a bad request never stops the loop, it is refused with a
reason the node logs.
"""

from __future__ import annotations

from collections.abc import Sequence

from lpv_controller_node.control import Controller
from lpv_controller_node.safety import SupervisedController
from map_interfaces.messages import OperatorRequest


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
