"""The control-law API: what a law receives each period, what it returns, and how it is run.

A control law is any object with a ``name``, ``reset()`` and ``step(LawInput) -> LawOutput``
(:class:`ControlLaw`); optionally ``resync(rate_ml_per_h, LawInput)`` for a bumpless transfer
(the safety supervisor calls it when it hands control back to the law, a restarted controller
node when it joins a running bed). The built-in laws (``lpv``, ``pi``, ``manual``,
``smith-pi``, ...) implement exactly this; a user law is selected with
``--controller package.module:ClassName`` or ``--controller path/to/file.py:ClassName``, or by a
name an installed package registers in the entry-point group ``map_testbed.controllers``
(:mod:`lpv_controller_node.registry`). docs/controllers.md is the user's page.

Each period the testbed hands the law one :class:`LawInput` and takes its :class:`LawOutput`;
:class:`LawRunner` then applies the pump limits (``0 <= rate <= max``, the slew limit) and tells
the law next period what was delivered (``previous_rate_ml_per_h``), which is all a law needs for
anti-windup. The safety supervisor (:mod:`lpv_controller_node.safety`) wraps the runner exactly
as it wraps the built-in laws: a law only ever sees measurements the supervisor accepted. A law
that raises stops the run with :class:`map_interfaces.errors.ControlLawError` (one line naming
the law, the time and the error); the rows computed so far are kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

from map_interfaces.bounds import BASELINE_MAP_MMHG, MAX_RATE_ML_PER_H
from map_interfaces.errors import ControlLawError, ControllerConfigError, check_number
from map_interfaces.values import ControllerMode


def _check(name: str, value: float, lo: float | None = None, hi: float | None = None,
           strict_lo: bool = False) -> None:
    check_number(name, value, lo=lo, hi=hi, lo_open=strict_lo, error=ControllerConfigError)


@dataclass(frozen=True)
class PumpLimits:
    """Infusion pump limits.

    Parameters
    ----------
    max_rate_ml_per_h:
        Upper rate limit u_max [ml/h] (**default** :data:`map_interfaces.bounds.MAX_RATE_ML_PER_H`,
        DESIGN.md section 5). The lower limit is 0.
    max_slew_ml_per_h_per_s:
        Optional bound on the rate change between consecutive commands [ml/h per s].
    """

    max_rate_ml_per_h: float = MAX_RATE_ML_PER_H
    max_slew_ml_per_h_per_s: float | None = None

    def __post_init__(self) -> None:
        _check("limits.max_rate_ml_per_h", self.max_rate_ml_per_h, 0.0, strict_lo=True)
        if self.max_slew_ml_per_h_per_s is not None:
            _check("limits.max_slew_ml_per_h_per_s", self.max_slew_ml_per_h_per_s, 0.0,
                   strict_lo=True)

    def apply(self, rate_ml_per_h: float, previous_ml_per_h: float, period_s: float) -> float:
        """Clip a requested rate to the slew limit (from ``previous``) and to ``[0, max]``."""
        rate = rate_ml_per_h
        if not math.isfinite(rate):
            rate = previous_ml_per_h
        if self.max_slew_ml_per_h_per_s is not None:
            step = self.max_slew_ml_per_h_per_s * period_s
            rate = min(max(rate, previous_ml_per_h - step), previous_ml_per_h + step)
        return min(max(rate, 0.0), self.max_rate_ml_per_h)


@dataclass(frozen=True)
class ControllerConfig:
    """What every law is built with (its context): period, baseline, limits, anti-windup.

    Parameters
    ----------
    sample_period_s:
        Control period ``h`` [s] (**default** 1 s; bedside monitors report every 1-3 s).
    baseline_map_mmhg:
        ``MAP_b`` [mmHg] subtracted from measured MAP to form the deviation state ``x``.
    limits:
        Pump limits.
    anti_windup:
        Conditional integration of the tracking integrator while the pump is saturated.
    """

    sample_period_s: float = 1.0
    baseline_map_mmhg: float = BASELINE_MAP_MMHG
    limits: PumpLimits = field(default_factory=PumpLimits)
    anti_windup: bool = True

    def __post_init__(self) -> None:
        _check("sample_period_s", self.sample_period_s, 0.0, 60.0, strict_lo=True)
        _check("baseline_map_mmhg", self.baseline_map_mmhg, 0.0, 300.0)


@dataclass(frozen=True)
class LawInput:
    """What a law receives each period (all absolute values, units in the names).

    ``t_s`` is the sample's time, ``map_mmhg`` the measured MAP (accepted by the supervisor),
    ``reference_mmhg`` the target; ``K_mmhg_h_per_ml``, ``T_s``, ``tau_s`` the scheduling
    estimates (NaN when none is available); ``previous_rate_ml_per_h`` the rate delivered over
    the last period (after the limits and the supervisor); ``limits``, ``sample_period_s`` and
    ``baseline_map_mmhg`` as in :class:`ControllerConfig`; ``K_sd_mmhg_h_per_ml``, ``T_sd_s``,
    ``tau_sd_s`` the estimates' standard deviations (0 when the scheduling is taken as exact:
    the oracle).
    """

    t_s: float
    map_mmhg: float
    reference_mmhg: float
    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float
    previous_rate_ml_per_h: float
    limits: PumpLimits
    sample_period_s: float
    baseline_map_mmhg: float
    K_sd_mmhg_h_per_ml: float = 0.0
    T_sd_s: float = 0.0
    tau_sd_s: float = 0.0


@dataclass(frozen=True)
class LawOutput:
    """What a law returns: the rate it asks for over ``[t, t + h)`` and optional diagnostics.

    ``rate_ml_per_h`` is the request; the runner clips it to the limits (a non-finite request
    holds the previous rate). ``u_a_ml_per_h`` (an internal command) and ``x_e_mmhg_s`` (an
    integrator) are recorded in the result rows when given; ``scheduling_clamped`` says the law
    had to move the scheduling point into its validity box.
    """

    rate_ml_per_h: float
    u_a_ml_per_h: float = math.nan
    x_e_mmhg_s: float = math.nan
    scheduling_clamped: bool = False


class ControlLaw(Protocol):
    """The interface a control law implements (see the module docstring)."""

    name: str

    def reset(self) -> None: ...

    def step(self, inp: LawInput) -> LawOutput: ...


@dataclass(frozen=True)
class ControlInput:
    """One stamped sample as the supervisor and the runner receive it (``t_s`` = its stamp)."""

    t_s: float
    map_mmhg: float
    reference_mmhg: float
    K_mmhg_h_per_ml: float = math.nan
    T_s: float = math.nan
    tau_s: float = math.nan
    K_sd_mmhg_h_per_ml: float = 0.0
    T_sd_s: float = 0.0
    tau_sd_s: float = 0.0


@dataclass(frozen=True)
class ControlOutput:
    """What a controller decided at ``t_s``: hold ``rate_ml_per_h`` over ``[t_s, t_s + h)``."""

    t_s: float
    rate_ml_per_h: float
    mode: ControllerMode
    u_a_ml_per_h: float = math.nan
    x_e_mmhg_s: float = 0.0
    saturated: bool = False
    scheduling_clamped: bool = False
    measurement_valid: bool = True


class Controller(Protocol):
    """What the closed loop steps: a runner, or a supervisor around one."""

    kind: str
    config: ControllerConfig

    def step(self, inp: ControlInput) -> ControlOutput: ...

    def reset(self) -> None: ...


def saturation(requested: float, delivered: float) -> int:
    """+1 if the limits cut the request down, -1 if they raised it, 0 if it passed."""
    if requested > delivered + 1e-12:
        return 1
    if requested < delivered - 1e-12:
        return -1
    return 0


def conditional_integration(x_e: float, error: float, h: float, saturation: int,
                            direction: float, anti_windup: bool) -> float:
    """Integrator update ``x_e += h e`` unless it would push a saturated output further.

    ``saturation`` is +1 at the upper limit, -1 at the lower, 0 inside (:func:`saturation`);
    ``direction`` is the sign of d(request)/d(x_e).
    """
    if anti_windup and saturation != 0 and saturation * direction * error > 0:
        return x_e
    return x_e + h * error


class LawRunner:
    """Runs a :class:`ControlLaw`: builds its input, applies the pump limits, reports the output.

    ``mode`` is the mode its outputs carry (AUTO; MANUAL for the manual program). With
    ``guard_non_finite`` a non-finite MAP or reference is never given to the law: the previous
    rate is held and the output says FALLBACK (only relevant when the supervisor is off).
    """

    def __init__(self, law: Any, config: ControllerConfig, *,
                 mode: ControllerMode = ControllerMode.AUTO, guard_non_finite: bool = True) -> None:
        self.law = law
        self.kind = str(getattr(law, "name", type(law).__name__))
        self.config = config
        self.mode = mode
        self.guard_non_finite = guard_non_finite
        self.reset()

    def reset(self) -> None:
        self.rate_ml_per_h = 0.0
        self.law.reset()

    @property
    def x_e_mmhg_s(self) -> float:
        """The law's integrator, if it exposes one (recorded while the supervisor holds)."""
        return float(getattr(self.law, "x_e_mmhg_s", 0.0))

    def law_input(self, inp: ControlInput) -> LawInput:
        c = self.config
        return LawInput(inp.t_s, inp.map_mmhg, inp.reference_mmhg, inp.K_mmhg_h_per_ml, inp.T_s,
                        inp.tau_s, self.rate_ml_per_h, c.limits, c.sample_period_s,
                        c.baseline_map_mmhg, inp.K_sd_mmhg_h_per_ml, inp.T_sd_s, inp.tau_sd_s)

    def step(self, inp: ControlInput) -> ControlOutput:
        if self.guard_non_finite and not (math.isfinite(inp.map_mmhg)
                                          and math.isfinite(inp.reference_mmhg)):
            # Never give a law a non-finite sample: hold the last rate.
            return ControlOutput(inp.t_s, self.rate_ml_per_h, ControllerMode.FALLBACK,
                                 x_e_mmhg_s=self.x_e_mmhg_s, measurement_valid=False)
        try:
            out = self.law.step(self.law_input(inp))
            if isinstance(out, int | float):  # a law may return just the rate
                out = LawOutput(float(out))
            requested = float(out.rate_ml_per_h)
        except Exception as exc:  # a user's law: one clear line, the run stops, rows are kept
            raise ControlLawError(f"controller {self.kind!r} failed at t = {inp.t_s:g} s: "
                                  f"{type(exc).__name__}: {exc}") from exc
        c = self.config
        delivered = c.limits.apply(requested, self.rate_ml_per_h, c.sample_period_s)
        self.rate_ml_per_h = delivered
        return ControlOutput(inp.t_s, delivered, self.mode, u_a_ml_per_h=out.u_a_ml_per_h,
                             x_e_mmhg_s=out.x_e_mmhg_s,
                             saturated=saturation(requested, delivered) != 0,
                             scheduling_clamped=bool(out.scheduling_clamped),
                             measurement_valid=math.isfinite(inp.map_mmhg))

    def resync(self, rate_ml_per_h: float, inp: ControlInput) -> None:
        """Bumpless transfer: the law (if it can) continues from the rate being delivered."""
        self.rate_ml_per_h = rate_ml_per_h
        resync = getattr(self.law, "resync", None)
        if callable(resync):
            resync(rate_ml_per_h, self.law_input(inp))
