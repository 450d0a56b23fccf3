"""Gain-grid file: the one contract between ``gain_synthesis`` and the LPV controller.

A gain grid holds state-feedback gains ``K(rho)`` (paper eq. (19): ``K = Y U^-1``) at the nodes of
a rectangular grid over the scheduling box ``rho = [K, T, tau]`` and everything needed to know
where the gains came from and what they were checked against.

File format (JSON, ``schema_version`` 1)::

    {
      "schema_version": 1,
      "kind": "map-testbed/gain-grid",
      "state_order": ["x_mmhg", "u_ml_per_h", "x_e_mmhg_s"],
      "input": "u_a_ml_per_h",
      "axes": {"K_mmhg_h_per_ml": [...], "T_s": [...], "tau_s": [...]},
      "gains": [[[[k_x, k_u, k_xe], ...]]],       # shape (nK, nT, ntau, 3)
      "actuator_filter": {"Lambda_per_s": 50.0, "Omega_per_s": 50.0},
      "design": {...},          # gamma, lambdas, bounds, tau_n, mu, variant, solver, status ...
      "verification": {...},    # numpy re-checks, closed-loop checks
      "certificate": "...",     # "design-points" | "fine-grid" | "whole-box" | "none"
      "provenance": {...}       # software versions, command, timestamps
    }

Gains act on the state in physical units with time in seconds: ``u_a [ml/h] = K . [x [mmHg],
u [ml/h], x_e [mmHg s]]`` where ``x = MAP - MAP_b``, ``u`` is the actuator-filter output (the
infusion rate) and ``x_e = integral (r - y) dt``. A synthesis that works in other units converts
before writing.

Interpolation is multilinear on the grid; axes of length one are allowed (the design model does
not depend on ``tau``, so a grid may have a single ``tau`` node). Outside the box the query is
clamped to the box and flagged (DESIGN.md section 5).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from map_interfaces.errors import GainGridError

SCHEMA_VERSION = 1
FILE_KIND = "map-testbed/gain-grid"
STATE_ORDER = ("x_mmhg", "u_ml_per_h", "x_e_mmhg_s")
AXIS_NAMES = ("K_mmhg_h_per_ml", "T_s", "tau_s")
CERTIFICATES = ("none", "design-points", "fine-grid", "whole-box")

DEFAULT_GAIN_GRID_PATH = Path(__file__).resolve().parent / "data" / "default_gain_grid.json"


@dataclass(frozen=True)
class GainLookup:
    """Result of a gain query.

    Attributes
    ----------
    gain:
        Row vector of 3 gains on ``[x_mmhg, u_ml_per_h, x_e_mmhg_s]``.
    rho_used:
        The scheduling point actually used (after clamping) ``[K, T, tau]``.
    clamped:
        True if any coordinate of the query was outside the box (or non-finite) and was clamped.
    """

    gain: NDArray[np.float64]
    rho_used: tuple[float, float, float]
    clamped: bool


@dataclass(frozen=True)
class GainGrid:
    """Gains on a rectangular (K, T, tau) grid plus their provenance.

    Parameters
    ----------
    K_axis_mmhg_h_per_ml, T_axis_s, tau_axis_s:
        Strictly increasing grid axes [mmHg h/ml], [s], [s].
    gains:
        Array of shape ``(nK, nT, ntau, 3)``.
    Lambda_per_s, Omega_per_s:
        Actuator filter ``u = Omega / (s + Lambda) u_a`` (paper, Section III-A) [1/s].
    design, verification, provenance:
        Free-form JSON-compatible metadata (see module docstring).
    certificate:
        Which certificate the grid carries, one of :data:`CERTIFICATES`.
    """

    K_axis_mmhg_h_per_ml: NDArray[np.float64]
    T_axis_s: NDArray[np.float64]
    tau_axis_s: NDArray[np.float64]
    gains: NDArray[np.float64]
    Lambda_per_s: float = 50.0
    Omega_per_s: float = 50.0
    certificate: str = "none"
    design: dict[str, Any] = field(default_factory=dict)
    verification: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        axes = (self.K_axis_mmhg_h_per_ml, self.T_axis_s, self.tau_axis_s)
        for name, axis in zip(AXIS_NAMES, axes, strict=True):
            _check_axis(f"axes.{name}", axis)
        shape = tuple(len(a) for a in axes) + (len(STATE_ORDER),)
        gains = np.asarray(self.gains, dtype=float)
        if gains.shape != shape:
            raise GainGridError(f"gains: shape {gains.shape} does not match axes, expected {shape}")
        if not np.all(np.isfinite(gains)):
            raise GainGridError("gains: contains non-finite values")
        for name, value in (("Lambda_per_s", self.Lambda_per_s), ("Omega_per_s", self.Omega_per_s)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise GainGridError(f"actuator_filter.{name}: must be a positive number, got {value!r}")
        if self.certificate not in CERTIFICATES:
            raise GainGridError(
                f"certificate: {self.certificate!r} is not one of {', '.join(CERTIFICATES)}"
            )

    @property
    def axes(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        return (self.K_axis_mmhg_h_per_ml, self.T_axis_s, self.tau_axis_s)

    @property
    def box(self) -> tuple[tuple[float, float], ...]:
        """The scheduling box ``((K_min, K_max), (T_min, T_max), (tau_min, tau_max))``."""
        return tuple((float(a[0]), float(a[-1])) for a in self.axes)

    def lookup(self, K_mmhg_h_per_ml: float, T_s: float, tau_s: float) -> GainLookup:
        """Multilinear interpolation of the gain at ``rho``, clamped to the box and flagged.

        A non-finite coordinate is replaced by the box value that is conservative for it: the
        largest sensitivity K, the smallest lag T and the largest delay tau (each makes the
        plant harder to control), and flagged as clamped.
        """
        query = (K_mmhg_h_per_ml, T_s, tau_s)
        conservative = (
            float(self.K_axis_mmhg_h_per_ml[-1]),
            float(self.T_axis_s[0]),
            float(self.tau_axis_s[-1]),
        )
        clamped = False
        used: list[float] = []
        corner_idx: list[tuple[int, int, float]] = []
        for axis, value, fallback in zip(self.axes, query, conservative, strict=True):
            v = float(value)
            if not math.isfinite(v):
                v, clamped = fallback, True
            lo, hi = float(axis[0]), float(axis[-1])
            if v < lo or v > hi:
                v, clamped = min(max(v, lo), hi), True
            used.append(v)
            n = len(axis)
            if n == 1:
                corner_idx.append((0, 0, 0.0))
                continue
            i = int(np.searchsorted(axis, v, side="right") - 1)
            i = min(max(i, 0), n - 2)
            w = (v - float(axis[i])) / (float(axis[i + 1]) - float(axis[i]))
            corner_idx.append((i, i + 1, w))
        (i0, i1, wi), (j0, j1, wj), (k0, k1, wk) = corner_idx
        g = self.gains
        # Trilinear blend of the 8 surrounding nodes.
        c00 = g[i0, j0, k0] * (1 - wk) + g[i0, j0, k1] * wk
        c01 = g[i0, j1, k0] * (1 - wk) + g[i0, j1, k1] * wk
        c10 = g[i1, j0, k0] * (1 - wk) + g[i1, j0, k1] * wk
        c11 = g[i1, j1, k0] * (1 - wk) + g[i1, j1, k1] * wk
        c0 = c00 * (1 - wj) + c01 * wj
        c1 = c10 * (1 - wj) + c11 * wj
        gain = c0 * (1 - wi) + c1 * wi
        return GainLookup(gain=np.asarray(gain, dtype=float), rho_used=(used[0], used[1], used[2]),
                          clamped=clamped)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "kind": FILE_KIND,
            "state_order": list(STATE_ORDER),
            "input": "u_a_ml_per_h",
            "axes": {
                name: [float(v) for v in axis] for name, axis in zip(AXIS_NAMES, self.axes, strict=True)
            },
            "gains": np.asarray(self.gains, dtype=float).tolist(),
            "actuator_filter": {"Lambda_per_s": self.Lambda_per_s, "Omega_per_s": self.Omega_per_s},
            "certificate": self.certificate,
            "design": self.design,
            "verification": self.verification,
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, data: Any) -> GainGrid:
        """Validate a decoded gain-grid document; raise :class:`GainGridError` naming the field."""
        if not isinstance(data, dict):
            raise GainGridError(f"<root>: expected a JSON object, got {type(data).__name__}")
        version = _require(data, "schema_version")
        if version != SCHEMA_VERSION:
            raise GainGridError(
                f"schema_version: {version!r} is not supported (this software reads {SCHEMA_VERSION})"
            )
        kind = _require(data, "kind")
        if kind != FILE_KIND:
            raise GainGridError(f"kind: expected {FILE_KIND!r}, got {kind!r}")
        order = _require(data, "state_order")
        if not isinstance(order, list) or order != list(STATE_ORDER):
            raise GainGridError(f"state_order: expected {list(STATE_ORDER)}, got {order!r}")
        axes_doc = _require(data, "axes")
        if not isinstance(axes_doc, dict):
            raise GainGridError(f"axes: expected an object, got {type(axes_doc).__name__}")
        axes = [_as_float_array(f"axes.{name}", _require(axes_doc, name, f"axes.{name}"))
                for name in AXIS_NAMES]
        for name, axis in zip(AXIS_NAMES, axes, strict=True):
            if axis.ndim != 1:
                raise GainGridError(f"axes.{name}: expected a list of numbers")
        gains = _as_float_array("gains", _require(data, "gains"))
        filt = _require(data, "actuator_filter")
        if not isinstance(filt, dict):
            raise GainGridError(f"actuator_filter: expected an object, got {type(filt).__name__}")
        lam = _require(filt, "Lambda_per_s", "actuator_filter.Lambda_per_s")
        om = _require(filt, "Omega_per_s", "actuator_filter.Omega_per_s")
        for key in ("design", "verification", "provenance"):
            if key in data and not isinstance(data[key], dict):
                raise GainGridError(f"{key}: expected an object, got {type(data[key]).__name__}")
        cert = data.get("certificate", "none")
        if not isinstance(cert, str):
            raise GainGridError(f"certificate: expected a string, got {cert!r}")
        return cls(
            K_axis_mmhg_h_per_ml=axes[0],
            T_axis_s=axes[1],
            tau_axis_s=axes[2],
            gains=gains,
            Lambda_per_s=lam if isinstance(lam, int | float) and not isinstance(lam, bool) else math.nan,
            Omega_per_s=om if isinstance(om, int | float) and not isinstance(om, bool) else math.nan,
            certificate=cert,
            design=dict(data.get("design", {})),
            verification=dict(data.get("verification", {})),
            provenance=dict(data.get("provenance", {})),
        )


def _require(doc: dict[str, Any], key: str, path: str | None = None) -> Any:
    if key not in doc:
        raise GainGridError(f"{path or key}: missing")
    return doc[key]


def _as_float_array(path: str, value: Any) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GainGridError(f"{path}: expected numbers, got {str(value)[:60]!r}") from exc
    if arr.dtype == object:
        raise GainGridError(f"{path}: ragged or non-numeric array")
    if not np.all(np.isfinite(arr)):
        raise GainGridError(f"{path}: contains non-finite values")
    return arr


def _check_axis(path: str, axis: NDArray[np.float64]) -> None:
    a = np.asarray(axis, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise GainGridError(f"{path}: expected a non-empty list of numbers")
    if not np.all(np.isfinite(a)):
        raise GainGridError(f"{path}: contains non-finite values")
    if a.size > 1 and not np.all(np.diff(a) > 0):
        raise GainGridError(f"{path}: values must be strictly increasing, got {a.tolist()}")


def load_gain_grid(path: str | Path | None = None) -> GainGrid:
    """Load and validate a gain-grid file (default: the shipped grid).

    Raises
    ------
    GainGridError
        With a message that names the offending field, for any malformed file.
    """
    p = Path(path) if path is not None else DEFAULT_GAIN_GRID_PATH
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise GainGridError(f"gain grid file {str(p)!r}: cannot be read ({exc.strerror})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GainGridError(f"gain grid file {str(p)!r}: not valid JSON ({exc.msg}, line {exc.lineno})"
                            ) from exc
    return GainGrid.from_dict(data)


def save_gain_grid(grid: GainGrid, path: str | Path) -> str:
    """Write ``grid`` as JSON; return the SHA-256 of the written bytes."""
    text = json.dumps(grid.to_dict(), indent=1, sort_keys=False) + "\n"
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(text, encoding="utf-8")
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (recorded in run manifests)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
