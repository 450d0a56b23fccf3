"""Command-line options that choose a control law, its parameters and its scheduling source
(shared by the commands).

``--controller SPEC`` names the law (lpv_controller_node.registry); ``--law-param NAME=VALUE``
(repeatable; VALUE is read as YAML: ``2.5``, ``true``, ``[1, 2]``) and ``--law-params FILE.yaml``
(a mapping ``spec -> {name: value}``) set the parameters of the laws built as
``Class(config, **params)``. Both end up in the scenario's ``controller.law_params``, so every
path (in-process, the controller node, Dask workers) builds the law from the same scenario.
``--scheduling oracle|estimator`` sets the scenario's ``scheduling.source``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from lpv_controller_node.registry import canonical
from map_interfaces.errors import ControllerConfigError
from map_interfaces.scenario import Scenario

SCENARIO_SECTION_LAWS = ("lpv", "pi", "manual")  # configured by their own scenario sections


def add_law_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--law-param", action="append", default=[], metavar="NAME=VALUE",
                        help="a parameter of the chosen user law (repeatable; VALUE as YAML)")
    parser.add_argument("--law-params", metavar="FILE",
                        help="YAML mapping controller spec -> {parameter: value}")


def add_scheduling_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scheduling", choices=("oracle", "estimator"),
                        help="schedule the controller on the patient's true parameters (oracle) "
                             "or on the scheduling estimator (default: the scenario's "
                             "scheduling.source)")


def scheduling_override(scenario: Scenario, source: str | None) -> dict[str, Any] | None:
    """The scenario's ``scheduling`` section with ``source`` (None: no override)."""
    if source is None:
        return None
    return {**scenario.scheduling.model_dump(mode="json"), "source": source}


def law_params(args: argparse.Namespace, specs: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``spec -> params`` from ``--law-params FILE`` and ``--law-param NAME=VALUE``."""
    out: dict[str, dict[str, Any]] = {}
    if getattr(args, "law_params", None):
        path = Path(args.law_params)
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ControllerConfigError(f"--law-params {str(path)!r}: {exc}") from None
        if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
            raise ControllerConfigError(f"--law-params {str(path)!r}: expected a mapping "
                                        "controller spec -> {parameter: value}")
        out.update({canonical(str(k)): dict(v) for k, v in doc.items()})
    pairs = getattr(args, "law_param", []) or []
    if pairs:
        users = [s for s in specs if s not in SCENARIO_SECTION_LAWS]
        if len(users) != 1:
            raise ControllerConfigError(
                f"--law-param: applies to exactly one user law, the command runs {users or 'none'}"
                " (use --law-params FILE for several)")
        for item in pairs:
            name, sep, text = item.partition("=")
            if not sep or not name.strip():
                raise ControllerConfigError(f"--law-param: expected NAME=VALUE, got {item!r}")
            out.setdefault(users[0], {})[name.strip()] = yaml.safe_load(text)
    return out


def with_law_params(scenario: Scenario, params: dict[str, dict[str, Any]]) -> Scenario:
    """``scenario`` with ``params`` merged into ``controller.law_params``."""
    if not params:
        return scenario
    controller = scenario.controller.model_dump(mode="json")
    merged = {k: dict(v) for k, v in controller.get("law_params", {}).items()}
    for spec, values in params.items():
        merged.setdefault(spec, {}).update(values)
    controller["law_params"] = merged
    return scenario.with_overrides(controller=controller)
