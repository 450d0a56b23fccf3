"""The ``lpv-2dof`` design file: the contract between ``gain_synthesis`` and the 2-DOF law.

It plays the role :mod:`lpv_controller_node.gain_grid` plays for the paper's LPV. File format
(JSON, ``schema_version`` 1, written by ``map-testbed synthesize-2dof``)::

    {
      "schema_version": 1,
      "kind": "map-testbed/lpv-2dof-design",
      "certified_loop": "sampled-1s-zoh",      # what the certificates are about (see below)
      "bands": [{"name", "tau_hat_lo_s", "tau_hat_hi_s", "kn_x_per_s", "kn_e_per_s2",
                 "certificate": {"tau_range_s", "d_range_s", "rho_range",
                                 "theta1_range_per_s", "gamma", "lambda2_s", "lambda3", ...},
                 "design_certificate": {...}, "rho_margin": [lo, hi]}, ...],
      "reference": {"model_time_constant_s", "ff_headroom", "ref_delay_factor",
                    "feedforward", "model_order", "delay_sd_factor"},   # every field
      "scheduling": {"K_range_mmhg_h_per_ml", "T_range_s", "tau_range_s", "hysteresis_s"},
      "pump_slew_ml_per_h_per_s": 2.0,          # the law's own slew limit (part of the proof)
      "bounds": {...}, "plan": {...}, "selection": {...}, "verification": [...],
      "provenance": {...}
    }

``certified_loop`` is ``"sampled-1s-zoh"``: each band's certificate is the small-gain bound of
the loop that runs (1 s zero-order-hold pump, Euler integrator in the controller, transport delay
and ZOH sawtooth as separate uncertain channels, the gain-drift ratio rho), not of a continuous
quasi-static reduction. ``certificate`` is the shipped (widest certified) delay range of the band's
gain; ``design_certificate`` the range it was designed for.

The law needs only ``bands`` (gains and tau_hat edges), ``reference``, ``scheduling`` and
``pump_slew_ml_per_h_per_s``; the rest is provenance, kept as read. ``scheduling`` is the box (the
law clamps to it and every band certificate covers it), written once in the file. A
``reference`` without one of :class:`ReferencePath`'s fields still loads, with that field's
default and a ``FutureWarning`` naming it (files are meant to state every field).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from map_interfaces.errors import ControllerConfigError, GainGridError, check_number

SCHEMA_VERSION = 1
FILE_KIND = "map-testbed/lpv-2dof-design"
CERTIFIED_LOOPS = ("sampled-1s-zoh", "quasi-static", "none")

DEFAULT_TWO_DOF_DESIGN_PATH = Path(__file__).resolve().parent / "data" / "lpv_2dof_design.json"


def _num(name: str, value: Any, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> float:
    return check_number(name, value, lo=lo, hi=hi, lo_open=lo_open, error=ControllerConfigError)


def _interval(name: str, value: Any, lo: float | None = None) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ControllerConfigError(f"{name}: expected [low, high], got {value!r}")
    a, b = (_num(f"{name}[{i}]", v, lo=lo) for i, v in enumerate(value))
    if b < a:
        raise ControllerConfigError(f"{name}: low {a} above high {b}")
    return a, b


@dataclass(frozen=True)
class BandCertificate:
    """Where one band's certificate holds (physical units)."""

    tau_range_s: tuple[float, float]        # transport delay at plant time [s]
    d_range_s: tuple[float, float]          # total loop delay tau + ZOH sawtooth [s]
    rho_range: tuple[float, float]          # theta2(t) / theta2(t_k), theta2 = K/T [-]
    theta1_range_per_s: tuple[float, float]  # 1/T [1/s]
    gamma: float                            # L2 gain bound w -> z [-]

    @classmethod
    def from_dict(cls, name: str, d: dict[str, Any]) -> BandCertificate:
        gamma = d.get("gamma", math.inf)
        return cls(_interval(f"{name}.tau_range_s", d.get("tau_range_s"), 0.0),
                   _interval(f"{name}.d_range_s", d.get("d_range_s"), 0.0),
                   _interval(f"{name}.rho_range", d.get("rho_range"), 0.0),
                   _interval(f"{name}.theta1_range_per_s", d.get("theta1_range_per_s"), 0.0),
                   math.inf if gamma in ("inf", None) else _num(f"{name}.gamma", gamma, 0.0))


@dataclass(frozen=True)
class BandGain:
    """One band: where it is used on the tau_hat axis and its normalized certified gain.

    The pump command of the band is ``(T/K) (kn_x e_y + kn_e x_e)`` (plant-inverse scaling).
    """

    tau_hat_lo_s: float              # band lower edge a_i [s] (the band is entered at a_i)
    tau_hat_hi_s: float              # band upper edge a_{i+1} [s]
    kn_x_per_s: float                # normalized proportional gain [1/s] (negative)
    kn_e_per_s2: float               # normalized integral gain [1/s^2] (positive)
    certificate: BandCertificate | None = None


@dataclass(frozen=True)
class ReferencePath:
    """Reference model, feedforward governor and integrator-reference delay of ``lpv-2dof``.

    ``model_time_constant_s``: T_m of the reference model [s] (order 2: two lags of T_m / 2);
    ``ff_headroom``: the feedforward may use at most ff_headroom * u_max [-];
    ``ref_delay_factor``: c_ref, the integrator compares y with the model output delayed by
    c_ref * tau_c [-]; ``feedforward``: use the plant-inverse feedforward; ``model_order``: 1 or 2;
    ``delay_sd_factor``: c_sd, the delay of that comparison is the cautious tau_c = tau_hat +
    c_sd sd(tau_hat) (at most tau_max) [-]: an uncertain delay estimate (at the start of an
    infusion the estimate lags the drug-driven rise of the delay) makes the integrator expect the
    response later rather than too early; with exact scheduling (sd = 0, the oracle) tau_c = tau_hat.
    """

    model_time_constant_s: float = 10.0
    ff_headroom: float = 1.0
    ref_delay_factor: float = 2.0
    feedforward: bool = True
    model_order: int = 1
    #: chosen on the estimator's tuning seed 3000 (12 patients, candidates 0, 1, 2): 2 brings the
    #: first-step overshoot on estimates to the exact oracle's level (docs/estimation.md)
    delay_sd_factor: float = 2.0

    def __post_init__(self) -> None:
        _num("reference.model_time_constant_s", self.model_time_constant_s, 0.0, lo_open=True)
        _num("reference.ff_headroom", self.ff_headroom, 0.0, 1.0)
        _num("reference.ref_delay_factor", self.ref_delay_factor, 0.0, 10.0)
        _num("reference.delay_sd_factor", self.delay_sd_factor, 0.0, 10.0)
        if self.model_order not in (1, 2):
            raise ControllerConfigError(
                f"reference.model_order: 1 or 2, got {self.model_order!r}")
        if not isinstance(self.feedforward, bool):
            raise ControllerConfigError(
                f"reference.feedforward: true or false, got {self.feedforward!r}")


@dataclass(frozen=True)
class Scheduling:
    """Scheduling clamps (the out-of-box policy) and the band hysteresis.

    Estimates outside the box are clamped into it and flagged (``scheduling_clamped``); a
    non-finite K or T falls back to the low end of its range, a non-finite tau to tau_max (the
    slowest band). The K range is the derived box, so K is never clamped for a Table-I patient.
    """

    K_range_mmhg_h_per_ml: tuple[float, float]  # from the design file (derived box)
    T_range_s: tuple[float, float]
    tau_range_s: tuple[float, float]
    hysteresis_s: float


@dataclass(frozen=True)
class TwoDofDesign:
    """Everything the ``lpv-2dof`` law reads from a design file, plus the rest as read."""

    bands: tuple[BandGain, ...]
    reference: ReferencePath
    scheduling: Scheduling
    pump_slew_ml_per_h_per_s: float | None
    certified_loop: str = "none"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.bands:
            raise ControllerConfigError("bands: at least one band is required")
        if self.certified_loop not in CERTIFIED_LOOPS:
            raise ControllerConfigError(f"certified_loop: one of {CERTIFIED_LOOPS}, got "
                                        f"{self.certified_loop!r}")
        for i, (a, b) in enumerate(zip(self.bands, self.bands[1:], strict=False)):
            if b.tau_hat_lo_s <= a.tau_hat_lo_s:
                raise ControllerConfigError(f"bands[{i + 1}].tau_hat_lo_s: band edges must "
                                            f"increase, got {b.tau_hat_lo_s}")

    def to_dict(self) -> dict[str, Any]:
        bands = []
        for i, b in enumerate(self.bands):
            rec = dict(self.extra.get("band_records", [{}] * len(self.bands))[i])
            rec.update(tau_hat_lo_s=b.tau_hat_lo_s, tau_hat_hi_s=b.tau_hat_hi_s,
                       kn_x_per_s=b.kn_x_per_s, kn_e_per_s2=b.kn_e_per_s2)
            bands.append(rec)
        out: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "kind": FILE_KIND,
                               "certified_loop": self.certified_loop, "bands": bands,
                               "reference": asdict(self.reference),
                               "scheduling": asdict(self.scheduling),
                               "pump_slew_ml_per_h_per_s": self.pump_slew_ml_per_h_per_s}
        out.update({k: v for k, v in self.extra.items() if k != "band_records"})
        return out

    @classmethod
    def from_dict(cls, d: Any) -> TwoDofDesign:
        if not isinstance(d, dict):
            raise GainGridError(f"<root>: expected a JSON object, got {type(d).__name__}")
        if d.get("kind") != FILE_KIND or d.get("schema_version") != SCHEMA_VERSION:
            raise GainGridError(f"kind/schema_version: expected {FILE_KIND!r} version "
                                f"{SCHEMA_VERSION}, got {d.get('kind')!r} {d.get('schema_version')!r}")
        bands = []
        for i, b in enumerate(d.get("bands") or []):
            name = f"bands[{i}]"
            cert = b.get("certificate")
            bands.append(BandGain(
                _num(f"{name}.tau_hat_lo_s", b.get("tau_hat_lo_s"), 0.0),
                _num(f"{name}.tau_hat_hi_s", b.get("tau_hat_hi_s"), 0.0),
                _num(f"{name}.kn_x_per_s", b.get("kn_x_per_s"), hi=0.0),
                _num(f"{name}.kn_e_per_s2", b.get("kn_e_per_s2"), lo=0.0),
                None if cert is None else BandCertificate.from_dict(f"{name}.certificate", cert)))
        s = d.get("scheduling", {})
        sched = Scheduling(
            _interval("scheduling.K_range_mmhg_h_per_ml", s.get("K_range_mmhg_h_per_ml"), 0.0),
            _interval("scheduling.T_range_s", s.get("T_range_s"), 0.0),
            _interval("scheduling.tau_range_s", s.get("tau_range_s"), 0.0),
            _num("scheduling.hysteresis_s", s.get("hysteresis_s"), 0.0))
        if sched.K_range_mmhg_h_per_ml[0] <= 0.0 or sched.T_range_s[0] <= 0.0:
            raise ControllerConfigError("scheduling: K and T ranges must be positive")
        slew = d.get("pump_slew_ml_per_h_per_s")
        if slew is not None:
            slew = _num("pump_slew_ml_per_h_per_s", slew, 0.0, lo_open=True)
        known = {"schema_version", "kind", "certified_loop", "bands", "reference", "scheduling",
                 "pump_slew_ml_per_h_per_s"}
        extra = {k: v for k, v in d.items() if k not in known}
        extra["band_records"] = [dict(b) for b in d.get("bands") or []]
        return cls(tuple(bands), _reference(d.get("reference", {})), sched, slew,
                   str(d.get("certified_loop", "none")), extra)


def _reference(ref: Any) -> ReferencePath:
    """The file's reference path; a missing field gets its default with a FutureWarning."""
    if not isinstance(ref, dict):
        raise ControllerConfigError(f"reference: expected an object, got {ref!r}")
    default = ReferencePath()
    for f in fields(ReferencePath):
        if f.name not in ref:
            warnings.warn(f"reference.{f.name}: missing from the design file, using the default "
                          f"{getattr(default, f.name)!r} (write it explicitly)", FutureWarning,
                          stacklevel=3)
    return ReferencePath(**ref)


def load_two_dof_design(path: str | Path | None = None) -> TwoDofDesign:
    """Read and validate a design file (the shipped one by default)."""
    p = Path(path) if path is not None else DEFAULT_TWO_DOF_DESIGN_PATH
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise GainGridError(f"{p}: cannot read the lpv-2dof design ({exc})") from None
    return TwoDofDesign.from_dict(doc)


def save_two_dof_design(design: TwoDofDesign, path: str | Path) -> None:
    Path(path).write_text(json.dumps(design.to_dict(), indent=1, default=str) + "\n",
                          encoding="utf-8")
