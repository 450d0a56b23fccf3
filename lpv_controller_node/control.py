"""Control laws: gain-scheduled LPV state feedback, a fixed-gain PI baseline and manual infusion.

All laws run at a fixed sample period ``h`` and return the pump rate to hold over
``[t_k, t_k + h)``. They share :class:`PumpLimits` (``0 <= rate <= max``, optional slew limit) and
conditional-integration anti-windup on the tracking integrator ``x_e``.

LPV law (paper Theorem 2, eq. (19) and Section III-A):
    state ``s = [x, u, x_e]`` with ``x = y = MAP_meas - MAP_b`` [mmHg], ``u`` the actuator-filter
    output [ml/h] and ``x_e = integral (r - y) dt`` [mmHg s];
    ``u_a = K(rho) s`` with ``K(rho)`` interpolated on the gain grid;
    actuator filter ``u = Omega / (s + Lambda) u_a`` propagated *exactly* over the period with
    ``u_a`` held (zero-order hold): ``u_{k+1} = a u_k + b u_a``, ``a = exp(-Lambda h)``,
    ``b = (Omega / Lambda) (1 - a)``. Forward Euler (``1 - Lambda h = -49`` at 1 s) would diverge.
    The pump is commanded ``u_{k+1}`` (the filter settles within ``5 / Lambda = 0.1 s``), clipped to
    the limits; the filter state is re-synchronised to the delivered rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lpv_controller_node.gain_grid import GainGrid
from map_interfaces.errors import ControllerConfigError, check_number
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
        Upper rate limit [ml/h] (**default** 120 ml/h, DESIGN.md section 5). The lower limit is 0.
    max_slew_ml_per_h_per_s:
        Optional bound on the rate change between consecutive commands [ml/h per s].
    """

    max_rate_ml_per_h: float = 120.0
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
    """Settings shared by every control law.

    Parameters
    ----------
    sample_period_s:
        Control period ``h`` [s] (**default** 1 s; bedside monitors report every 1-3 s).
    baseline_map_mmhg:
        ``MAP_b`` [mmHg] subtracted from measured MAP to form the deviation state ``x``.
    limits:
        Pump limits.
    anti_windup:
        Conditional integration of ``x_e`` while the pump is saturated.
    """

    sample_period_s: float = 1.0
    baseline_map_mmhg: float = 70.0
    limits: PumpLimits = field(default_factory=PumpLimits)
    anti_windup: bool = True

    def __post_init__(self) -> None:
        _check("sample_period_s", self.sample_period_s, 0.0, 60.0, strict_lo=True)
        _check("baseline_map_mmhg", self.baseline_map_mmhg, 0.0, 300.0)


@dataclass(frozen=True)
class ControlInput:
    """One sample presented to a controller at time ``t_s``.

    ``map_mmhg`` is the measured MAP, ``reference_mmhg`` the target MAP (both absolute, mmHg);
    ``K_mmhg_h_per_ml``, ``T_s``, ``tau_s`` the scheduling estimate ``rho``.
    """

    t_s: float
    map_mmhg: float
    reference_mmhg: float
    K_mmhg_h_per_ml: float = math.nan
    T_s: float = math.nan
    tau_s: float = math.nan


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
    """A sampled control law."""

    kind: str
    config: ControllerConfig

    def step(self, inp: ControlInput) -> ControlOutput: ...

    def reset(self) -> None: ...


def _integrate(x_e: float, error: float, h: float, saturation: int, direction: float,
               anti_windup: bool) -> float:
    """Integrator update ``x_e += h e`` unless it would push a saturated output further.

    ``saturation`` is +1 at the upper limit, -1 at the lower, 0 inside; ``direction`` is the sign
    of d(request)/d(x_e).
    """
    if anti_windup and saturation != 0 and saturation * direction * error > 0:
        return x_e
    return x_e + h * error


def _saturation(requested: float, delivered: float) -> int:
    if requested > delivered + 1e-12:
        return 1
    if requested < delivered - 1e-12:
        return -1
    return 0


class _IntegratingLaw:
    """Shared part of the LPV and PI laws: state ``(x_e, u)``, the non-finite guard, limits and
    anti-windup."""

    kind = ""

    def __init__(self, config: ControllerConfig | None) -> None:
        self.config = config or ControllerConfig()
        self.reset()

    def reset(self) -> None:
        self.x_e_mmhg_s = 0.0
        self.u_ml_per_h = 0.0

    def step(self, inp: ControlInput) -> ControlOutput:
        if not math.isfinite(inp.map_mmhg) or not math.isfinite(inp.reference_mmhg):
            # Never integrate a non-finite sample: hold the last rate.
            return ControlOutput(inp.t_s, self.u_ml_per_h, ControllerMode.FALLBACK,
                                 x_e_mmhg_s=self.x_e_mmhg_s, measurement_valid=False)
        return self._step(inp)

    def _step(self, inp: ControlInput) -> ControlOutput:
        raise NotImplementedError

    def _finish(self, inp: ControlInput, requested: float, error_mmhg: float, direction: float,
                u_a: float, clamped: bool = False) -> ControlOutput:
        """Apply the limits to ``requested``, integrate ``error`` unless that winds up, commit."""
        cfg = self.config
        h = cfg.sample_period_s
        delivered = cfg.limits.apply(requested, self.u_ml_per_h, h)
        sat = _saturation(requested, delivered)
        x_e_used = self.x_e_mmhg_s
        self.x_e_mmhg_s = _integrate(self.x_e_mmhg_s, error_mmhg, h, sat, direction,
                                     cfg.anti_windup)
        self.u_ml_per_h = delivered
        return ControlOutput(inp.t_s, delivered, ControllerMode.AUTO, u_a_ml_per_h=u_a,
                             x_e_mmhg_s=x_e_used, saturated=sat != 0, scheduling_clamped=clamped)


class LPVController(_IntegratingLaw):
    """Gain-scheduled state feedback ``u_a = K(rho) [x, u, x_e]`` (paper eq. (19), ``K = Y U^-1``).

    Parameters
    ----------
    gain_grid:
        Gains on the (K, T, tau) grid; queries outside its box are clamped and flagged.
    config:
        Period, baseline and limits.
    """

    kind = "lpv"

    def __init__(self, gain_grid: GainGrid, config: ControllerConfig | None = None) -> None:
        super().__init__(config)
        self.gain_grid = gain_grid
        h = self.config.sample_period_s
        lam, om = gain_grid.Lambda_per_s, gain_grid.Omega_per_s
        self._a = math.exp(-lam * h)  # exact ZOH of u' = -Lambda u + Omega u_a
        self._b = om / lam * (1.0 - self._a)

    def _step(self, inp: ControlInput) -> ControlOutput:
        cfg = self.config
        y = inp.map_mmhg - cfg.baseline_map_mmhg
        r = inp.reference_mmhg - cfg.baseline_map_mmhg
        lookup = self.gain_grid.lookup(inp.K_mmhg_h_per_ml, inp.T_s, inp.tau_s)
        g = lookup.gain
        k_x, k_u, k_xe = float(g[0]), float(g[1]), float(g[2])
        u_a = k_x * y + k_u * self.u_ml_per_h + k_xe * self.x_e_mmhg_s
        requested = self._a * self.u_ml_per_h + self._b * u_a
        return self._finish(inp, requested, r - y, math.copysign(1.0, k_xe), u_a, lookup.clamped)


@dataclass(frozen=True)
class PIGains:
    """PI gains ``rate = kp (e + x_e / ti)``, ``e = r - y`` [mmHg], ``x_e = integral e dt``.

    Parameters
    ----------
    kp_ml_per_h_per_mmhg:
        Proportional gain [ml/h per mmHg].
    ti_s:
        Integral time [s].
    """

    kp_ml_per_h_per_mmhg: float
    ti_s: float

    def __post_init__(self) -> None:
        _check("pi.kp_ml_per_h_per_mmhg", self.kp_ml_per_h_per_mmhg, 0.0, strict_lo=True)
        _check("pi.ti_s", self.ti_s, 0.0, strict_lo=True)

    @classmethod
    def simc(cls, K_mmhg_h_per_ml: float = 0.5, T_s: float = 250.0, tau_s: float = 35.0,
             tau_c_s: float | None = None) -> PIGains:
        """SIMC PI tuning (Skogestad, J. Process Control 13 (2003) 291-309) of ``K e^{-tau s}/(T s+1)``.

        ``kp = T / (K (tau_c + tau))``, ``ti = min(T, 4 (tau_c + tau))``, with the "tight" choice
        ``tau_c = tau`` by default. **Default** plant: the nominal patient K = 0.5 mmHg h/ml,
        T = 250 s, tau = 35 s, giving kp = 7.14 ml/h per mmHg and ti = 250 s. (Wassar et al. 2014,
        the paper's PI, publish no gains we can use.)
        """
        tc = tau_s if tau_c_s is None else tau_c_s
        _check("pi.tau_c_s", tc, 0.0, strict_lo=True)
        return cls(kp_ml_per_h_per_mmhg=T_s / (K_mmhg_h_per_ml * (tc + tau_s)),
                   ti_s=min(T_s, 4.0 * (tc + tau_s)))


class PIController(_IntegratingLaw):
    """Fixed-gain PI baseline with the same pump limits and anti-windup as the LPV law."""

    kind = "pi"

    def __init__(self, gains: PIGains | None = None, config: ControllerConfig | None = None) -> None:
        self.gains = gains or PIGains.simc()
        super().__init__(config)

    def _step(self, inp: ControlInput) -> ControlOutput:
        e = inp.reference_mmhg - inp.map_mmhg
        kp, ti = self.gains.kp_ml_per_h_per_mmhg, self.gains.ti_s
        requested = kp * (e + self.x_e_mmhg_s / ti)
        return self._finish(inp, requested, e, 1.0, requested)


@dataclass(frozen=True)
class ManualProgram:
    """Open-loop infusion program: ``rate_ml_per_h[i]`` from ``start_s[i]`` on (0 before the first)."""

    start_s: tuple[float, ...] = (0.0,)
    rate_ml_per_h: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        if len(self.start_s) != len(self.rate_ml_per_h) or not self.start_s:
            raise ControllerConfigError(
                "manual.program: start_s and rate_ml_per_h must be non-empty and of equal length"
            )
        for i, (t, r) in enumerate(zip(self.start_s, self.rate_ml_per_h, strict=True)):
            _check(f"manual.program[{i}].start_s", t, 0.0)
            _check(f"manual.program[{i}].rate_ml_per_h", r, 0.0)
        if any(b <= a for a, b in zip(self.start_s, self.start_s[1:], strict=False)):
            raise ControllerConfigError(
                f"manual.program.start_s: times must be strictly increasing, got {list(self.start_s)}"
            )

    def rate_at(self, t_s: float) -> float:
        i = int(np.searchsorted(self.start_s, t_s + 1e-9, side="right")) - 1
        return self.rate_ml_per_h[i] if i >= 0 else 0.0


class ManualController:
    """MANUAL mode: a fixed (programmed) infusion rate, e.g. the open-loop step of the paper's Fig. 2."""

    kind = "manual"

    def __init__(self, program: ManualProgram | None = None,
                 config: ControllerConfig | None = None) -> None:
        self.program = program or ManualProgram()
        self.config = config or ControllerConfig()
        self.reset()

    def reset(self) -> None:
        self.u_ml_per_h = 0.0

    def step(self, inp: ControlInput) -> ControlOutput:
        requested = self.program.rate_at(inp.t_s)
        delivered = self.config.limits.apply(requested, self.u_ml_per_h,
                                             self.config.sample_period_s)
        self.u_ml_per_h = delivered
        return ControlOutput(inp.t_s, delivered, ControllerMode.MANUAL, u_a_ml_per_h=requested,
                             saturated=_saturation(requested, delivered) != 0,
                             measurement_valid=math.isfinite(inp.map_mmhg))


CONTROLLER_KINDS = ("lpv", "pi", "manual")


def make_controller(kind: str, config: ControllerConfig | None = None, *,
                    gain_grid: GainGrid | None = None, pi_gains: PIGains | None = None,
                    manual_program: ManualProgram | None = None) -> Controller:
    """Build a controller by name (``"lpv"``, ``"pi"`` or ``"manual"``)."""
    if kind == "lpv":
        if gain_grid is None:
            raise ControllerConfigError("controller: 'lpv' needs a gain grid")
        return LPVController(gain_grid, config)
    if kind == "pi":
        return PIController(pi_gains, config)
    if kind == "manual":
        return ManualController(manual_program, config)
    raise ControllerConfigError(f"controller: {kind!r} is not one of {', '.join(CONTROLLER_KINDS)}")
