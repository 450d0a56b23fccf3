"""The design envelope a cohort is checked against: the design box and the rate bounds.

The box comes from the gain grid's axes, the rate bounds from its ``design`` dict (the paper's
synthesis config, ``gain_synthesis/configs/default.yaml``, where a grid does not state them);
:func:`exposure_flags` says which assumptions one run's scheduling trajectory violates.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lpv_controller_node.gain_grid import GainGrid


@functools.cache
def paper_design() -> tuple[tuple[tuple[float, float], ...], dict[str, float]]:
    """The box and the rate bounds of the paper's synthesis config (DESIGN.md section 4), used
    where a gain grid does not state them: one source, ``gain_synthesis/configs/default.yaml``."""
    from gain_synthesis.config import load_config

    config = load_config()
    r = config.model.rate_bounds
    return config.box, {"dK_dt": r.K_mmhg_h_per_ml_per_s, "dT_dt": r.T_s_per_s,
                        "dtau_dt": r.tau_s_per_s}
#: Keys searched (dotted paths into ``design``, case-insensitive) for each design quantity.
DESIGN_KEYS: dict[str, tuple[str, ...]] = {
    "dK_dt": ("rate_bounds.K_mmhg_h_per_ml_per_s", "rate_bounds.dK_dt_mmhg_h_per_ml_per_s",
              "rate_bounds.K", "rate_bounds.dK_dt", "rate_bound_K_per_s", "dK_dt_max_per_s",
              "nu_K_per_s", "nu_K", "K_rate_bound_per_s"),
    "dT_dt": ("rate_bounds.T_s_per_s", "rate_bounds.dT_dt_s_per_s", "rate_bounds.T",
              "rate_bounds.dT_dt", "rate_bound_T_s_per_s", "dT_dt_max_s_per_s", "nu_T_s_per_s",
              "nu_T", "T_rate_bound_s_per_s"),
    "dtau_dt": ("rate_bounds.tau_s_per_s", "rate_bounds.dtau_dt_s_per_s", "rate_bounds.tau",
                "nu_tau", "nu_tau_s_per_s", "delay_rate_bound"),
    "gamma": ("gamma", "gamma_certified", "certified_gamma", "result.gamma"),
    "gamma_units": ("gamma_units", "gamma_unit", "units.gamma", "gamma_refers_to"),
    "xe_time_unit_s": ("xe_time_unit_s", "constants.xe_time_unit_s", "model.xe_time_unit_s"),
    "lambda2": ("lambda2", "lambda2_s", "lam2", "lam2_s", "lambdas.lambda2"),
    "lambda3": ("lambda3", "lam3", "lambdas.lambda3"),
}


@dataclass(frozen=True)
class DesignEnvelope:
    """The design box (gain-grid axes) and rate bounds a cohort is checked against.

    ``sources`` says where each value came from (a ``design`` key, the axes, or the default).
    """

    K_range_mmhg_h_per_ml: tuple[float, float]
    T_range_s: tuple[float, float]
    tau_range_s: tuple[float, float]
    max_dK_dt_mmhg_h_per_ml_per_s: float
    max_dT_dt_s_per_s: float
    max_dtau_dt_s_per_s: float
    sources: Mapping[str, str] = field(default_factory=dict)


def design_value(design: Mapping[str, Any], quantity: str) -> tuple[Any, str] | None:
    """``(value, key)`` of ``quantity`` (a :data:`DESIGN_KEYS` entry) in a grid's ``design`` dict."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, obj: Any) -> None:
        for k, v in obj.items():
            key = f"{prefix}{k}"
            if isinstance(v, Mapping):
                walk(f"{key}.", v)
            flat[key.lower()] = (v, key)

    walk("", design)
    for candidate in DESIGN_KEYS[quantity]:
        hit = flat.get(candidate.lower())
        if hit is not None and not isinstance(hit[0], Mapping):
            return hit[0], hit[1]
    return None


def design_envelope(grid: GainGrid | None) -> DesignEnvelope:
    """Design box from the grid axes, rate bounds from ``grid.design`` (else :func:`paper_design`)."""
    sources: dict[str, str] = {}
    if grid is None:
        box = paper_design()[0]
        sources["box"] = "the paper's synthesis config (no gain grid)"
    else:
        box = tuple(grid.box)  # type: ignore[assignment]
        sources["box"] = "gain-grid axes"
    rates: dict[str, float] = {}
    for q, default in paper_design()[1].items():
        hit = design_value(grid.design, q) if grid is not None else None
        if hit is not None and isinstance(hit[0], int | float) and math.isfinite(hit[0]):
            rates[q], sources[q] = abs(float(hit[0])), f"gain-grid design.{hit[1]}"
        else:
            rates[q], sources[q] = default, "the paper's synthesis config (absent from the gain grid)"
    return DesignEnvelope(box[0], box[1], box[2], rates["dK_dt"], rates["dT_dt"], rates["dtau_dt"],
                          sources)


def exposure_flags(values: Mapping[str, float], env: DesignEnvelope) -> dict[str, bool]:
    """Which design assumptions a run's scheduling trajectory violates."""
    eps = 1e-9

    def out(lo_key: str, hi_key: str, box: tuple[float, float]) -> bool:
        lo, hi = values.get(lo_key, math.nan), values.get(hi_key, math.nan)
        return bool(lo < box[0] - eps or hi > box[1] + eps)

    f = {
        "outside_box_K": out("K_min_mmhg_h_per_ml", "K_max_mmhg_h_per_ml", env.K_range_mmhg_h_per_ml),
        "outside_box_T": out("T_min_s", "T_max_s", env.T_range_s),
        "outside_box_tau": out("tau_min_s", "tau_max_s", env.tau_range_s),
        "exceeds_dK_dt": values.get("max_abs_dK_dt_mmhg_h_per_ml_per_s", 0.0)
        > env.max_dK_dt_mmhg_h_per_ml_per_s,
        "exceeds_dT_dt": values.get("max_abs_dT_dt_s_per_s", 0.0) > env.max_dT_dt_s_per_s,
        "exceeds_dtau_dt": values.get("max_abs_dtau_dt_s_per_s", 0.0) > env.max_dtau_dt_s_per_s,
    }
    f["outside_design_box"] = f["outside_box_K"] or f["outside_box_T"] or f["outside_box_tau"]
    f["exceeds_rate_bounds"] = f["exceeds_dK_dt"] or f["exceeds_dT_dt"] or f["exceeds_dtau_dt"]
    return {k: bool(v) for k, v in f.items()}
