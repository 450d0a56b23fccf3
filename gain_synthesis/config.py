"""Synthesis configuration: a pydantic model at the file boundary, a frozen dataclass inside.

Errors are :class:`map_interfaces.errors.SynthesisConfigError`, one line naming the offending
field and value (e.g. ``lambda_search.coarse_points: ...``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from gain_synthesis.gridded import Theorem2Setup, Variant
from gain_synthesis.model import ModelConstants, Scaling
from gain_synthesis.paramdep import make_grid
from map_interfaces.errors import SynthesisConfigError, check_number

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent / "configs" / "default.yaml"


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _interval(v: list[float]) -> list[float]:
    if len(v) != 2 or not v[0] < v[1]:
        raise ValueError(f"expected [low, high] with low < high, got {v}")
    return v


class BoxM(_M):
    K_mmhg_h_per_ml: list[float]
    T_s: list[float]
    tau_s: list[float]
    _chk = field_validator("K_mmhg_h_per_ml", "T_s", "tau_s")(_interval)


class GridM(_M):
    K: int = Field(ge=1, le=15)
    T: int = Field(ge=1, le=15)
    tau: int = Field(ge=1, le=15)


class RatesM(_M):
    K_mmhg_h_per_ml_per_s: float = Field(ge=0)
    T_s_per_s: float = Field(ge=0)
    tau_s_per_s: float = Field(ge=0)


class WeightsM(_M):
    phi: float = Field(gt=0)
    psi: float = Field(gt=0)


class FilterM(_M):
    Lambda_per_s: float = Field(gt=0)
    Omega_per_s: float = Field(gt=0)


class SearchM(_M):
    lambda2_s: list[float]
    lambda3: list[float]
    coarse_points: list[int]
    refine_iterations: int = Field(ge=0, le=30)
    search_grid_points: int = Field(ge=1, le=9)
    include_paper_point: bool = True
    workers: int = Field(ge=1, le=64)
    _chk = field_validator("lambda2_s", "lambda3")(_interval)

    @field_validator("lambda2_s")
    @classmethod
    def _pos(cls, v: list[float]) -> list[float]:
        if v[0] <= 0:
            raise ValueError("lambda2 must be positive (feasibility needs lambda2 > 0)")
        return v

    @field_validator("coarse_points")
    @classmethod
    def _two(cls, v: list[int]) -> list[int]:
        if len(v) != 2 or min(v) < 1:
            raise ValueError(f"expected [n_lambda2, n_lambda3] >= 1, got {v}")
        return v


class SolverM(_M):
    name: Literal["CLARABEL", "SCS", "MOSEK"] = "CLARABEL"
    margin: float = Field(gt=0, default=1e-7)


class ScalingM(_M):
    time_scale_s: float = Field(gt=0)
    state_scale: list[float]
    gamma2_scale: float = Field(gt=0)

    @field_validator("state_scale")
    @classmethod
    def _three(cls, v: list[float]) -> list[float]:
        if len(v) != 3 or min(v) <= 0:
            raise ValueError(f"expected 3 positive numbers, got {v}")
        return v


class ImplM(_M):
    reduce_filter_gain: bool = True
    sample_period_s: float = Field(gt=0)


class VerifyM(_M):
    delays_s: list[float]
    fine_grid_points: int = Field(ge=2, le=65)
    chebyshev_nodes: int = Field(ge=8, le=200)
    n_freq: int = Field(ge=50, le=100000)


class WholeBoxM(_M):
    theta_region: Literal["trapezoid", "rectangle"] = "trapezoid"
    interior_points: int = Field(ge=0, le=100000, default=2000)


class ConfigM(_M):
    box: BoxM
    grid_points: GridM
    tau_dependence: bool = False
    rate_bounds: RatesM
    tau_n_s: float = Field(gt=0)
    mu_s: float = Field(ge=0)
    nu_tau: float | None
    weights: WeightsM
    actuator_filter: FilterM
    xe_time_unit_s: float = Field(gt=0)
    variant: Literal["paper", "rigorous"]
    report_variants: list[Literal["paper", "rigorous"]]
    lambda_search: SearchM
    solver: SolverM
    scaling: ScalingM
    implementation: ImplM
    verification: VerifyM
    whole_box: WholeBoxM = WholeBoxM()


@dataclass(frozen=True)
class SynthesisConfig:
    """Validated configuration (see configs/default.yaml for the meaning of each field)."""

    raw: dict[str, Any]
    model: ConfigM

    def constants(self) -> ModelConstants:
        m = self.model
        return ModelConstants(m.actuator_filter.Lambda_per_s, m.actuator_filter.Omega_per_s,
                              m.weights.phi, m.weights.psi, m.xe_time_unit_s)

    def scaling(self) -> Scaling:
        s = self.model.scaling
        return Scaling(time_scale_s=s.time_scale_s,
                       state_scale=(s.state_scale[0], s.state_scale[1], s.state_scale[2]),
                       gamma2_scale=s.gamma2_scale)

    @property
    def box(self) -> tuple[tuple[float, float], ...]:
        b = self.model.box
        return tuple((float(a[0]), float(a[1])) for a in (b.K_mmhg_h_per_ml, b.T_s, b.tau_s))

    def setup(self, variant: Variant, points: tuple[int, int, int] | None = None) -> Theorem2Setup:
        m = self.model
        g = m.grid_points
        pts = points or (g.K, g.T, g.tau if m.tau_dependence else 1)
        r = m.rate_bounds
        return Theorem2Setup(
            grid=make_grid(self.box, pts), constants=self.constants(), scaling=self.scaling(),
            variant=variant, tau_n_s=m.tau_n_s, mu_s=m.mu_s, nu_tau=m.nu_tau,
            rate_bounds=(r.K_mmhg_h_per_ml_per_s, r.T_s_per_s, r.tau_s_per_s),
            tau_dependence=m.tau_dependence, margin=m.solver.margin, solver=m.solver.name)

    def with_overrides(self, **changes: Any) -> SynthesisConfig:
        """A copy with top-level or dotted ('lambda_search.workers') fields replaced."""
        raw = _deep_copy(self.raw)
        for key, value in changes.items():
            d = raw
            parts = key.split(".")
            for p in parts[:-1]:
                d = d[p]
            d[parts[-1]] = value
        return parse_config(raw)


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def parse_config(raw: Any) -> SynthesisConfig:
    if not isinstance(raw, dict):
        raise SynthesisConfigError(f"<root>: expected a mapping, got {type(raw).__name__}")
    try:
        model = ConfigM.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = e["msg"]
        if e["type"] != "missing" and "got " not in msg:
            msg += f", got {repr(e.get('input'))[:60]}"
        raise SynthesisConfigError(f"{loc}: {msg}") from exc
    check_number("mu_s", model.mu_s, hi=model.tau_n_s, error=SynthesisConfigError)  # mu <= tau_n
    return SynthesisConfig(raw=_deep_copy(raw), model=model)


def load_config(path: str | Path | None = None) -> SynthesisConfig:
    """Load and validate a YAML synthesis config (default: configs/default.yaml)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        raw = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SynthesisConfigError(f"config file {str(p)!r}: cannot be read ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise SynthesisConfigError(f"config file {str(p)!r}: invalid YAML ({exc})") from exc
    return parse_config(raw)
