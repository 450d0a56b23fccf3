"""The ``lpv-imc`` design file: the contract between ``gain_synthesis`` and the IMC law.

It plays the role :mod:`lpv_controller_node.two_dof_design` plays for ``lpv-2dof``. File format
(JSON, ``schema_version`` 1, written by ``map-testbed synthesize-imc``)::

    {
      "schema_version": 1,
      "kind": "map-testbed/lpv-imc-design",
      "certificate": {"kind": "imc-small-gain",
                      "delay_ratio_max": 2.0,          # true delay up to 2 x the estimate
                      "delay_rate_bound": 0.46,        # |dtau/dt| <= nu with the pump slew limit
                      "small_gain_margin": 1.0, ...},  # kappa >= 1
      "reference": {"time_constant_s": 10.0},
      "disturbance": {"filter_min_s": 10.0},
      "delay_sd_factor": 2.0,
      "pump_slew_ml_per_h_per_s": 5.0,                 # the law's own slew limit (part of the proof)
      "verification": [...], "provenance": {...}
    }

The law needs the fields of :class:`ImcDesign`; ``verification`` and ``provenance`` are kept as
read. The certificate rule and its derivation are in :mod:`lpv_controller_node.imc` and
docs/synthesis.md ("lpv-imc").
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from map_interfaces.bounds import TAU_MAX_S
from map_interfaces.errors import ControllerConfigError, check_number

SCHEMA_VERSION = 1
FILE_KIND = "map-testbed/lpv-imc-design"
CERTIFICATE_KIND = "imc-small-gain"

DEFAULT_IMC_DESIGN_PATH = Path(__file__).resolve().parent / "data" / "lpv_imc_design.json"


def _num(name: str, value: Any, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> float:
    return check_number(name, value, lo=lo, hi=hi, lo_open=lo_open, error=ControllerConfigError)


@dataclass(frozen=True)
class ImcDesign:
    """What the ``lpv-imc`` law is built from (units in the names).

    Parameters
    ----------
    delay_ratio_max:
        c: the certificate covers a true delay anywhere in [tau_hat, c tau_hat] (capped at
        tau_max) [-], >= 1.
    delay_rate_bound:
        nu: bound on |dtau/dt| of the true delay under the law's slew limit (derived from law
        (24c) and the pump, gain_synthesis.derived_bounds) [-], in [0, 1).
    small_gain_margin:
        kappa >= 1: the disturbance filter makes the loop gain at most 1 / kappa.
    reference_time_constant_s:
        T_r: the reference model's time constant [s], > 0.
    disturbance_filter_min_s:
        Smallest disturbance-filter time constant T_d [s], > 0.
    delay_sd_factor:
        c_sd: the envelope also covers tau_hat +- c_sd sd(tau_hat) (the estimator's sd) [-].
    pump_slew_ml_per_h_per_s:
        The law's slew limit S [ml/h per s] (the delay-rate bound nu holds under it).
    verification, provenance:
        Records of the synthesis run, kept as read.
    """

    delay_ratio_max: float = 2.0
    delay_rate_bound: float = 0.4615
    small_gain_margin: float = 1.0
    reference_time_constant_s: float = 10.0
    disturbance_filter_min_s: float = 10.0
    delay_sd_factor: float = 2.0
    pump_slew_ml_per_h_per_s: float = 5.0
    verification: list[dict[str, Any]] = field(default_factory=list, compare=False)
    provenance: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        _num("certificate.delay_ratio_max", self.delay_ratio_max, lo=1.0)
        _num("certificate.delay_rate_bound", self.delay_rate_bound, lo=0.0, hi=0.999)
        _num("certificate.small_gain_margin", self.small_gain_margin, lo=1.0)
        _num("reference.time_constant_s", self.reference_time_constant_s, lo=0.0, lo_open=True)
        _num("disturbance.filter_min_s", self.disturbance_filter_min_s, lo=0.0, lo_open=True)
        _num("delay_sd_factor", self.delay_sd_factor, lo=0.0)
        _num("pump_slew_ml_per_h_per_s", self.pump_slew_ml_per_h_per_s, lo=0.0, lo_open=True)

    def delay_range_s(self, tau_hat_s: float, tau_sd_s: float = 0.0) -> tuple[float, float]:
        """[d_lo, d_hi] [s]: the true delays admitted for the estimate ``tau_hat_s`` with sd
        ``tau_sd_s``: [tau_hat, c tau_hat], widened to tau_hat +- c_sd sd, within [0, tau_max]."""
        spread = self.delay_sd_factor * (tau_sd_s if tau_sd_s > 0.0 else 0.0)
        return (max(0.0, min(tau_hat_s, tau_hat_s - spread)),
                min(max(self.delay_ratio_max * tau_hat_s, tau_hat_s + spread), TAU_MAX_S))

    def disturbance_filter_s(self, mu_s: float, tau_m_s: float) -> float:
        """T_d [s]: the smallest disturbance-filter time constant >= T_d,min with which
        kappa mu ||s F||_inf / sqrt(1 - nu) <= 1, F = (beta s + 1)/(T_d s + 1)^2,
        beta = 2 T_d + tau_m, ||s F||_inf = beta / T_d^2 (lpv_controller_node.imc): in closed
        form T_d = g + sqrt(g^2 + g tau_m), g = kappa mu / sqrt(1 - nu). ``mu_s`` is the largest
        mismatch of the true delay around the model delay ``tau_m_s`` [s]."""
        g = self.small_gain_margin * mu_s / math.sqrt(1.0 - self.delay_rate_bound)
        return max(self.disturbance_filter_min_s, g + math.sqrt(g * g + g * tau_m_s))

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION, "kind": FILE_KIND,
            "certificate": {"kind": CERTIFICATE_KIND, "delay_ratio_max": self.delay_ratio_max,
                            "delay_rate_bound": self.delay_rate_bound,
                            "small_gain_margin": self.small_gain_margin},
            "reference": {"time_constant_s": self.reference_time_constant_s},
            "disturbance": {"filter_min_s": self.disturbance_filter_min_s},
            "delay_sd_factor": self.delay_sd_factor,
            "pump_slew_ml_per_h_per_s": self.pump_slew_ml_per_h_per_s,
            "verification": self.verification, "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, doc: Any, source: str = "<design>") -> ImcDesign:
        if not isinstance(doc, dict):
            raise ControllerConfigError(f"{source}: expected a JSON object")
        if doc.get("kind") != FILE_KIND:
            raise ControllerConfigError(f"{source}: kind: expected {FILE_KIND!r}, got "
                                        f"{doc.get('kind')!r}")
        if doc.get("schema_version") != SCHEMA_VERSION:
            raise ControllerConfigError(f"{source}: schema_version: expected {SCHEMA_VERSION}, "
                                        f"got {doc.get('schema_version')!r}")
        cert = doc.get("certificate")
        if not isinstance(cert, dict) or cert.get("kind") != CERTIFICATE_KIND:
            raise ControllerConfigError(f"{source}: certificate.kind: expected "
                                        f"{CERTIFICATE_KIND!r}, got {cert!r}")

        def section(name: str) -> dict[str, Any]:
            value = doc.get(name)
            if not isinstance(value, dict):
                raise ControllerConfigError(f"{source}: {name}: expected an object, got {value!r}")
            return value

        values: dict[str, Any] = {
            "delay_ratio_max": cert.get("delay_ratio_max"),
            "delay_rate_bound": cert.get("delay_rate_bound"),
            "small_gain_margin": cert.get("small_gain_margin"),
            "reference_time_constant_s": section("reference").get("time_constant_s"),
            "disturbance_filter_min_s": section("disturbance").get("filter_min_s"),
            "delay_sd_factor": doc.get("delay_sd_factor"),
            "pump_slew_ml_per_h_per_s": doc.get("pump_slew_ml_per_h_per_s"),
            "verification": list(doc.get("verification") or []),
            "provenance": dict(doc.get("provenance") or {})}
        try:  # __post_init__ checks every number, naming its field
            return cls(**values)
        except ControllerConfigError as exc:
            raise ControllerConfigError(f"{source}: {exc}") from None


def load_imc_design(path: str | Path | None = None) -> ImcDesign:
    """Read and check an ``lpv-imc`` design file (default: the shipped one)."""
    p = Path(path) if path is not None else DEFAULT_IMC_DESIGN_PATH
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ControllerConfigError(f"{p}: cannot be read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ControllerConfigError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return ImcDesign.from_dict(doc, source=str(p))


def save_imc_design(design: ImcDesign, path: str | Path) -> None:
    Path(path).write_text(json.dumps(design.to_dict(), indent=1, allow_nan=False) + "\n",
                          encoding="utf-8")
