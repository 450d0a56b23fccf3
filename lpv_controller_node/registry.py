"""Which control laws exist and how one is built from its name (pure core).

A controller spec (the scenario's ``controllers`` entries, ``--controller``) is one of

- a built-in name: ``lpv`` (the paper-structure LPV), ``pi`` (SIMC PI baseline), ``manual``,
  ``smith-pi`` (Smith-predictor PI), ``lpv-2dof`` (two-degree-of-freedom LPV: band-scheduled
  certified feedback plus a scheduled reference path) ...;
- a name registered by an installed package in the entry-point group ``map_testbed.controllers``
  (``my-law = my_package.laws:MyLaw`` in its ``pyproject.toml``);
- ``package.module:ClassName`` (importable) or ``path/to/file.py:ClassName``.

A user law class is called as ``ClassName(config, **params)``: ``config`` is the
:class:`~lpv_controller_node.law.ControllerConfig` of the scenario (period, baseline, limits,
anti-windup), ``params`` come from the scenario's ``controller.law_params[spec]`` (the command
line's ``--law-param`` writes there). Any problem (unknown name, no such module or class, a bad
parameter) is a :class:`map_interfaces.errors.ControllerConfigError` naming the spec.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lpv_controller_node.law import ControllerConfig
from map_interfaces.errors import ControllerConfigError

ENTRY_POINT_GROUP = "map_testbed.controllers"

#: Built-in laws: name -> ``module:Class`` (their parameters come from the scenario's own
#: sections, see :mod:`lpv_controller_node.step`).
BUILTIN = {
    "lpv": "lpv_controller_node.control:LPVController",
    "pi": "lpv_controller_node.control:PIController",
    "manual": "lpv_controller_node.control:ManualController",
    "smith-pi": "lpv_controller_node.smith:SmithPredictorPI",
    "pi-scheduled": "lpv_controller_node.pi_scheduled:ScheduledPI",
    "lpv-2dof": "lpv_controller_node.two_dof:LPV2DOF",
    "lpv-imc": "lpv_controller_node.imc:LPVIMC",
}

#: The laws a comparison (demo, cohort, reproduction, estimation study) shows unless told
#: otherwise: the paper-structure LPV, the three classical laws (the fixed PI and the two
#: scheduled on the same information as the LPV laws), the two-degree-of-freedom LPV and the
#: LPV internal-model control.
DEFAULT_CONTROLLERS = ("lpv", "pi", "pi-scheduled", "smith-pi", "lpv-2dof", "lpv-imc")

#: How figures and tables name the built-in laws (others: the spec in capitals).
_DISPLAY_NAMES = {"lpv": "paper LPV", "lpv-2dof": "LPV-2DOF", "lpv-imc": "LPV-IMC", "pi": "PI",
                  "pi-scheduled": "scheduled PI", "smith-pi": "Smith PI"}


def display_name(spec: str) -> str:
    """A law's name in figures and tables: ``lpv`` is labelled as the paper's LPV."""
    return _DISPLAY_NAMES.get(spec, spec.upper())


@dataclass(frozen=True)
class LawInfo:
    """One available law: its name, where it comes from, its parameters and its summary."""

    name: str
    target: str
    origin: str  # "built-in", "entry point", "module", "file"
    summary: str
    parameters: tuple[tuple[str, str, str], ...]  # (name, annotation, default)


def registered() -> dict[str, str]:
    """Names registered through the entry-point group (name -> ``module:Class``)."""
    return {ep.name: ep.value for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def resolve(spec: str) -> tuple[Callable[..., Any], str]:
    """The class (or factory) a spec names, and its origin."""
    if spec in BUILTIN:
        return _load(BUILTIN[spec], spec), "built-in"
    entry = registered().get(spec)
    if entry is not None:
        return _load(entry, spec), "entry point"
    if ":" not in spec:
        known = ", ".join([*BUILTIN, *registered()])
        raise ControllerConfigError(
            f"controller {spec!r}: not a known law ({known}) nor 'package.module:ClassName' or "
            "'path/to/file.py:ClassName'")
    return _load(spec, spec), "file" if spec.split(":")[0].endswith(".py") else "module"


def _load(target: str, spec: str) -> Callable[..., Any]:
    module_name, _, attr = target.rpartition(":")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name).expanduser().resolve()
            if not path.is_file():
                raise FileNotFoundError(f"no such file {str(path)!r}")
            name = f"map_testbed_user_law_{abs(hash(str(path)))}"
            module = sys.modules.get(name)
            if module is None:
                loader_spec = importlib.util.spec_from_file_location(name, path)
                assert loader_spec is not None and loader_spec.loader is not None
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[name] = module
                loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
        if not hasattr(module, attr):
            raise ControllerConfigError(f"controller {spec!r}: {module_name} has no {attr!r}")
        factory = getattr(module, attr)
    except ControllerConfigError:
        raise
    except Exception as exc:  # ImportError, SyntaxError in the user's file ...
        raise ControllerConfigError(f"controller {spec!r}: cannot load {target!r} "
                                    f"({type(exc).__name__}: {exc})") from None
    if not callable(factory):
        raise ControllerConfigError(f"controller {spec!r}: {target!r} is not a class")
    return factory  # type: ignore[no-any-return]


def build_user_law(spec: str, config: ControllerConfig, params: dict[str, Any]) -> Any:
    """Instantiate a non-built-in law ``ClassName(config, **params)`` and check its interface."""
    factory, _ = resolve(spec)
    try:
        law = factory(config, **params)
    except TypeError as exc:
        raise ControllerConfigError(f"controller {spec!r}: bad parameters {params!r} "
                                    f"({exc})") from None
    except ValueError as exc:
        raise ControllerConfigError(f"controller {spec!r}: {exc}") from None
    missing = [m for m in ("step", "reset") if not callable(getattr(law, m, None))]
    if missing:
        raise ControllerConfigError(f"controller {spec!r}: {type(law).__name__} has no "
                                    f"{', '.join(missing)}() (see docs/controllers.md)")
    return law


def describe(spec: str) -> LawInfo:
    """Name, origin, parameters (from the constructor's signature) and summary of a law."""
    factory, origin = resolve(spec)
    doc = inspect.getdoc(factory) or ""
    params = []
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):
        signature = None
    if signature is not None:
        for i, p in enumerate(signature.parameters.values()):
            if i == 0 or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue  # the config (built-ins: their first argument), *args, **kwargs
            annotation = "" if p.annotation is p.empty else str(p.annotation)
            default = "" if p.default is p.empty else repr(p.default)
            params.append((p.name, annotation, default))
    target = BUILTIN.get(spec) or registered().get(spec) or spec
    return LawInfo(spec, target, origin, doc.splitlines()[0] if doc else "", tuple(params))


def canonical(spec: str) -> str:
    """A spec as other processes must see it: a file path made absolute; validated."""
    resolve(spec)
    module, sep, attr = spec.rpartition(":")
    if sep and module.endswith(".py"):
        return f"{Path(module).expanduser().resolve()}:{attr}"
    return spec


def params_for(spec: str, law_params: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The parameters of ``spec`` in a scenario's ``law_params`` (keys compared canonically)."""
    if spec in law_params:
        return dict(law_params[spec])
    target = canonical(spec)
    for key, values in law_params.items():
        if ":" in key and canonical(key) == target:
            return dict(values)
    return {}


#: The shipped design file a built-in reads by default (the LPV's gain grid is fingerprinted
#: by the cohort itself, scenarios.studies.cohort.grid_fingerprint).
DESIGN_FILES = {"lpv-2dof": "lpv_2dof_design.json", "lpv-imc": "lpv_imc_design.json"}


def fingerprint(spec: str) -> str:
    """SHA-256 of the source file of a law, and for a built-in also of the shipped design file it
    reads (:data:`DESIGN_FILES`): a cohort re-runs a patient when the law's code or its shipped
    design changed ('' when the source cannot be found)."""
    factory, _ = resolve(spec)
    try:
        source = inspect.getsourcefile(factory)
        if not source:
            return ""
        digest = hashlib.sha256(Path(source).read_bytes())
    except (OSError, TypeError):
        return ""
    if spec in DESIGN_FILES:
        digest.update((Path(__file__).parent / "data" / DESIGN_FILES[spec]).read_bytes())
    return digest.hexdigest()


def slug(spec: str) -> str:
    """A file-name-safe label of a spec: the name itself, or the class name of a path spec."""
    label = spec.rpartition(":")[2] if ":" in spec else spec
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label) or "law"


def available() -> list[str]:
    """Every law that can be named without a path: built-ins, then registered names."""
    return [*BUILTIN, *(n for n in registered() if n not in BUILTIN)]
