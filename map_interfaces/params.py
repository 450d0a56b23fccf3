"""ROS parameters of the nodes, declared from the scenario schema (imports rclpy).

Each node takes ``scenario_file`` (a YAML path or a shipped scenario name) and exposes the
scenario fields it owns as parameters named by their path in the scenario (``seed``,
``noise.intensity_mmhg2_s``, ``controller.limits.max_rate_ml_per_h`` ...), so that a params file
mirrors the scenario's own nesting. A parameter's default is the value in the scenario file;
``--ros-args -p name:=value`` or ``--params-file`` override it, and the effective scenario is
re-validated by :func:`map_interfaces.scenario.parse_scenario` (errors name the field). Type and range
come from the pydantic schema, the description (with its unit) from :data:`DESCRIPTIONS`.

All of them are read-only once the node runs: changing the physics mid-run would break the
lockstep's determinism.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import annotated_types
from pydantic import BaseModel
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from map_interfaces.errors import NodeConfigError, ScenarioError
from map_interfaces.scenario import CoefficientsSpec, Scenario, load_scenario, parse_scenario


@dataclass(frozen=True)
class ScenarioParam:
    """A scenario field exposed as a parameter; ``none_as`` stands for ``None`` on the wire."""

    path: str
    none_as: Any = None


DESCRIPTIONS: dict[str, str] = {
    "scenario_file": "Scenario YAML file, or the name of a shipped scenario (e.g. paper_tracking).",
    "seed": "Scenario seed (cohort draw and measurement-noise stream) [-].",
    "duration_s": "Scenario duration [s]; a whole number of control periods.",
    "control_period_s": "Control / sample period h [s]; every node must use the same value.",
    "patient.kind": "Patient: 'fixed' (coefficients below) or 'cohort' (drawn from the seed).",
    "patient.cohort_index": "Index of the cohort patient drawn from the seed [-].",
    "patient.baseline_map_mmhg": "Baseline MAP_b [mmHg].",
    "patient.T0_s": "Offset T0 of the lag law T = sat(T0 + b_T int u dt) [s]; 0 = paper's law.",
    "patient.delay_scale": "Scale on the true transport delay tau [-].",
    "patient.coefficients.a_k_s": "Table I: a_k, time constant of the K law (24a) [s].",
    "patient.coefficients.k0_mmhg_h_per_ml": "Table I: k0, initial sensitivity [mmHg h/ml].",
    "patient.coefficients.k1_h_per_ml": "Table I: k1, rate dependence of K [h/ml].",
    "patient.coefficients.b_T_h_per_ml": "Table I: b_T, lag-law gain (24b) [h/ml].",
    "patient.coefficients.a_tau1_s": "Table I: a_tau1 of the delay law (24c) [s].",
    "patient.coefficients.a_tau2_s2": "Table I: a_tau2 of the delay law (24c) [s^2].",
    "patient.coefficients.b_tau1_s": "Table I: b_tau1 of the delay law (24c) [s].",
    "noise.intensity_mmhg2_s": "Measurement-noise intensity; sigma = sqrt(intensity / h) "
                               "[mmHg^2 s].",
    "oracle_error.K_scale": "Scheduling estimate K_hat = K_scale * K [-].",
    "oracle_error.T_scale": "Scheduling estimate T_hat = T_scale * T [-].",
    "oracle_error.tau_scale": "Scheduling estimate tau_hat = tau_scale * tau + bias [-].",
    "oracle_error.tau_bias_s": "Scheduling estimate bias on tau [s].",
    "controller.gain_grid": "Gain-grid JSON file for the LPV law; '' = the shipped default grid.",
    "controller.anti_windup": "Conditional integration of x_e while the pump saturates [bool].",
    "controller.limits.max_rate_ml_per_h": "Pump upper rate limit [ml/h].",
    "controller.limits.max_slew_ml_per_h_per_s": "Pump slew limit [ml/h per s]; 0 = none.",
}

PATIENT_PARAMS: tuple[ScenarioParam, ...] = tuple(ScenarioParam(p) for p in (
    "seed", "control_period_s", "patient.kind", "patient.cohort_index",
    "patient.baseline_map_mmhg", "patient.T0_s", "patient.delay_scale",
    # every Table I coefficient of the schema, by its schema name
    *(f"patient.coefficients.{name}" for name in CoefficientsSpec.model_fields),
    "noise.intensity_mmhg2_s", "oracle_error.K_scale",
    "oracle_error.T_scale", "oracle_error.tau_scale", "oracle_error.tau_bias_s"))

CONTROLLER_PARAMS: tuple[ScenarioParam, ...] = (
    ScenarioParam("control_period_s"),
    ScenarioParam("patient.baseline_map_mmhg"),
    ScenarioParam("controller.gain_grid", none_as=""),
    ScenarioParam("controller.anti_windup"),
    ScenarioParam("controller.limits.max_rate_ml_per_h"),
    ScenarioParam("controller.limits.max_slew_ml_per_h_per_s", none_as=0.0),
)

#: The estimator's own settings come from the scenario's ``scheduling.estimator`` section.
ESTIMATOR_PARAMS: tuple[ScenarioParam, ...] = (
    ScenarioParam("control_period_s"), ScenarioParam("patient.baseline_map_mmhg"))

RUNNER_PARAMS: tuple[ScenarioParam, ...] = (
    ScenarioParam("seed"), ScenarioParam("duration_s"), ScenarioParam("control_period_s"))


def _get(data: dict[str, Any], path: str) -> Any:
    cur: Any = data
    for part in path.split("."):
        cur = cur[part]
    return cur


def _set(data: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split(".")
    cur = data
    for part in parts[:-1]:
        cur = cur[part]
    cur[parts[-1]] = value


def _bounds(path: str) -> tuple[float | None, float | None]:
    """(lower, upper) bounds of a scenario field from its pydantic metadata."""
    model: type[BaseModel] = Scenario
    parts = path.split(".")
    for part in parts[:-1]:
        ann = model.model_fields[part].annotation
        assert isinstance(ann, type) and issubclass(ann, BaseModel), path
        model = ann
    field = model.model_fields[parts[-1]]
    lo: float | None = None
    hi: float | None = None
    for m in field.metadata:
        if isinstance(m, annotated_types.Ge | annotated_types.Gt):
            lo = float(m.ge if isinstance(m, annotated_types.Ge) else m.gt)  # type: ignore[arg-type]
        if isinstance(m, annotated_types.Le | annotated_types.Lt):
            hi = float(m.le if isinstance(m, annotated_types.Le) else m.lt)  # type: ignore[arg-type]
    return lo, hi


def descriptor(name: str, value: Any, description: str, *, lo: float | None = None,
               hi: float | None = None, read_only: bool = True) -> ParameterDescriptor:
    """A typed descriptor with a range (for numbers) and a description carrying the unit."""
    d = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if isinstance(value, bool):
        d.type = ParameterType.PARAMETER_BOOL
    elif isinstance(value, int):
        d.type = ParameterType.PARAMETER_INTEGER
        if lo is not None or hi is not None:
            d.integer_range = [IntegerRange(
                from_value=int(lo) if lo is not None else -(2**62),
                to_value=int(hi) if hi is not None else 2**62, step=0)]
    elif isinstance(value, float):
        d.type = ParameterType.PARAMETER_DOUBLE
        if lo is not None or hi is not None:
            d.floating_point_range = [FloatingPointRange(
                from_value=lo if lo is not None else -sys.float_info.max,
                to_value=hi if hi is not None else sys.float_info.max, step=0.0)]
    else:
        d.type = ParameterType.PARAMETER_STRING
    return d


def declare(node: Node, name: str, default: Any, description: str, *, lo: float | None = None,
            hi: float | None = None) -> Any:
    """Declare one read-only parameter and return its (possibly overridden) value."""
    try:
        p = node.declare_parameter(name, default,
                                   descriptor(name, default, description, lo=lo, hi=hi))
    except Exception as exc:  # rclpy raises several types for bad overrides
        raise NodeConfigError(f"parameter '{name}': {exc}") from None
    return p.value


def declare_scenario(node: Node, params: Sequence[ScenarioParam]) -> Scenario:
    """Declare ``scenario_file`` and ``params``; return the effective, validated scenario."""
    path = declare(node, "scenario_file", "", DESCRIPTIONS["scenario_file"])
    if not path:
        raise NodeConfigError("parameter 'scenario_file': required (--ros-args -p "
                              "scenario_file:=FILE.yaml)")
    try:
        base = load_scenario(path)
    except ScenarioError as exc:
        raise NodeConfigError(f"parameter 'scenario_file': {exc}") from None
    data = base.model_dump(mode="json")
    for sp in params:
        current = _get(data, sp.path)
        default = sp.none_as if current is None else current
        if isinstance(default, int) and not isinstance(default, bool) and isinstance(
                sp.none_as, float):
            default = float(default)
        if _is_float_field(sp.path) and isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        lo, hi = _bounds(sp.path)
        text = DESCRIPTIONS.get(sp.path, f"Scenario field {sp.path} (unit in the name suffix).")
        value = declare(node, sp.path, default, text, lo=lo, hi=hi)
        _set(data, sp.path, None if (sp.none_as is not None and value == sp.none_as) else value)
    try:
        return parse_scenario(data, source=f"{path} + parameters of {node.get_name()}")
    except ScenarioError as exc:
        raise NodeConfigError(str(exc)) from None


def _is_float_field(path: str) -> bool:
    model: type[BaseModel] = Scenario
    parts = path.split(".")
    for part in parts[:-1]:
        ann = model.model_fields[part].annotation
        assert isinstance(ann, type) and issubclass(ann, BaseModel)
        model = ann
    ann = model.model_fields[parts[-1]].annotation
    return ann is float or "float" in str(ann)


def reject_changes(params: list[Parameter]) -> SetParametersResult:
    """Set-parameters callback: configuration is fixed for the life of a run."""
    names = ", ".join(p.name for p in params if p.name != "use_sim_time")
    if not names:
        return SetParametersResult(successful=True)
    return SetParametersResult(successful=False,
                               reason=f"{names}: read-only while the node runs (restart it)")


def params_yaml(node_name: str, values: dict[str, Any]) -> dict[str, Any]:
    """A ``--params-file`` document for ``node_name`` (wildcard namespace) with nested keys."""
    nested: dict[str, Any] = {}
    for name, value in values.items():
        parts = name.split(".")
        cur = nested
        for part in parts[:-1]:
            cur = cur.setdefault(part, {})
        cur[parts[-1]] = value
    return {f"/**/{node_name}": {"ros__parameters": nested}}
