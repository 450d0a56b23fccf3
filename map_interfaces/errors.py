"""Every configuration error of the testbed, and the one value checker (python-control's
``exception.py`` pattern).

Each entry point (``map-testbed``, ``python -m gain_synthesis``, the node executables) catches
:class:`MapTestbedConfigError` once and prints ``str(exc)``: one line that names the field and the
value. The subclasses only say which file or object was wrong.
"""

from __future__ import annotations

import math
from typing import Any


class MapTestbedConfigError(ValueError):
    """Invalid input; ``str(err)`` is one line naming the field and the offending value."""


class ScenarioError(MapTestbedConfigError):
    """A scenario file or document is invalid."""


class GainGridError(MapTestbedConfigError):
    """A gain-grid file or object is invalid."""


class ControllerConfigError(MapTestbedConfigError):
    """Invalid controller configuration (limits, PI gains, manual program, safety thresholds)."""


class PatientConfigError(MapTestbedConfigError):
    """Invalid virtual-patient configuration."""


class PumpConfigError(MapTestbedConfigError):
    """Invalid pump policy."""


class NodeConfigError(MapTestbedConfigError):
    """A node's ROS parameters are invalid."""


class SynthesisConfigError(MapTestbedConfigError):
    """Invalid gain-synthesis configuration."""


class CohortError(MapTestbedConfigError):
    """Invalid cohort-study settings."""


class EstimatorConfigError(MapTestbedConfigError):
    """Invalid configuration of the scheduling estimator (``scheduling.estimator`` overrides)."""


def check_number(field: str, value: Any, *, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, hi_open: bool = False,
                 error: type[MapTestbedConfigError] = MapTestbedConfigError) -> float:
    """``value`` as a finite float within the bounds, else ``error`` naming ``field``.

    The message style is the one used everywhere: ``"<field>: <what is required>, got <value>"``.
    Booleans and non-numbers are refused (``True`` is not a rate).
    """
    if isinstance(value, bool) or not isinstance(value, int | float) and not _is_numpy_real(value):
        raise error(f"{field}: must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise error(f"{field}: must be finite, got {value!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise error(f"{field}: must be {'>' if lo_open else '>='} {lo:g}, got {value!r}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise error(f"{field}: must be {'<' if hi_open else '<='} {hi:g}, got {value!r}")
    return v


def check_choice(field: str, value: Any, choices: tuple[str, ...],
                 error: type[MapTestbedConfigError] = MapTestbedConfigError) -> str:
    """``value`` if it is one of ``choices``, else ``error`` naming ``field`` and the choices."""
    if value not in choices:
        raise error(f"{field}: must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


def _is_numpy_real(value: Any) -> bool:
    try:
        import numpy as np
    except ImportError:  # pragma: no cover - numpy is a dependency
        return False
    return isinstance(value, np.integer | np.floating)


class ControlLawError(RuntimeError):
    """A control law raised while running; the message names the law, the time and the error."""


class MalformedMessageError(ValueError):
    """A received message does not decode (a value of the wrong type, an unknown enum member).

    Raised by the decoders of :mod:`map_interfaces.wire`; ``str(err)`` is one line naming the
    payload field and the text that travelled. A ``ValueError``, as the plain ``float()`` /
    ``int()`` failures the decoders raised before it.
    """
