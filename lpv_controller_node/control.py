"""The built-in control laws: gain-scheduled LPV state feedback, the fixed-gain PI baseline and the
manual program. Each implements the control-law API of :mod:`lpv_controller_node.law`.

All laws run at a fixed sample period ``h`` and ask for the pump rate to hold over
``[t_k, t_k + h)``; the runner applies :class:`~lpv_controller_node.law.PumpLimits`. The LPV and
PI laws integrate the tracking error ``x_e`` with conditional-integration anti-windup: they apply
the same limits to their own request to know whether the pump saturates.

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
from dataclasses import dataclass

import numpy as np

from lpv_controller_node.gain_grid import GainGrid
from lpv_controller_node.law import (
    ControllerConfig,
    LawInput,
    LawOutput,
    conditional_integration,
    saturation,
)
from map_interfaces.errors import ControllerConfigError, check_number


def _check(name: str, value: float, lo: float | None = None, strict_lo: bool = False) -> None:
    check_number(name, value, lo=lo, lo_open=strict_lo, error=ControllerConfigError)


class _IntegratingLaw:
    """Shared part of the LPV and PI laws: state ``(x_e, u)``, limits and anti-windup."""

    name = ""

    def __init__(self, config: ControllerConfig | None) -> None:
        self.config = config or ControllerConfig()
        self.reset()

    def reset(self) -> None:
        self.x_e_mmhg_s = 0.0
        self.u_ml_per_h = 0.0

    def _finish(self, requested: float, error_mmhg: float, direction: float, u_a: float,
                clamped: bool = False) -> LawOutput:
        """Integrate ``error`` unless the limits cut ``requested`` and that would wind up."""
        cfg = self.config
        h = cfg.sample_period_s
        delivered = cfg.limits.apply(requested, self.u_ml_per_h, h)
        sat = saturation(requested, delivered)
        x_e_used = self.x_e_mmhg_s
        self.x_e_mmhg_s = conditional_integration(self.x_e_mmhg_s, error_mmhg, h, sat, direction,
                                     cfg.anti_windup)
        self.u_ml_per_h = delivered
        return LawOutput(requested, u_a_ml_per_h=u_a, x_e_mmhg_s=x_e_used,
                         scheduling_clamped=clamped)


class LPVController(_IntegratingLaw):
    """Gain-scheduled state feedback ``u_a = K(rho) [x, u, x_e]`` (paper eq. (19), ``K = Y U^-1``).

    Parameters
    ----------
    gain_grid:
        Gains on the (K, T, tau) grid; queries outside its box are clamped and flagged.
    config:
        Period, baseline and limits.
    """

    name = "lpv"

    def __init__(self, gain_grid: GainGrid, config: ControllerConfig | None = None) -> None:
        super().__init__(config)
        self.gain_grid = gain_grid
        h = self.config.sample_period_s
        lam, om = gain_grid.Lambda_per_s, gain_grid.Omega_per_s
        self._a = math.exp(-lam * h)  # exact ZOH of u' = -Lambda u + Omega u_a
        self._b = om / lam * (1.0 - self._a)

    def step(self, inp: LawInput) -> LawOutput:
        cfg = self.config
        y = inp.map_mmhg - cfg.baseline_map_mmhg
        r = inp.reference_mmhg - cfg.baseline_map_mmhg
        lookup = self.gain_grid.lookup(inp.K_mmhg_h_per_ml, inp.T_s, inp.tau_s)
        g = lookup.gain
        k_x, k_u, k_xe = float(g[0]), float(g[1]), float(g[2])
        u_a = k_x * y + k_u * self.u_ml_per_h + k_xe * self.x_e_mmhg_s
        requested = self._a * self.u_ml_per_h + self._b * u_a
        return self._finish(requested, r - y, math.copysign(1.0, k_xe), u_a, lookup.clamped)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless: filter state = the rate, ``x_e`` solved from ``u_a = k_x y + k_u u + k_xe x_e``
        with the filter's DC gain ``Omega / Lambda`` divided out."""
        y = inp.map_mmhg - self.config.baseline_map_mmhg
        g = self.gain_grid.lookup(inp.K_mmhg_h_per_ml, inp.T_s, inp.tau_s).gain
        k_x, k_u, k_xe = float(g[0]), float(g[1]), float(g[2])
        self.u_ml_per_h = rate_ml_per_h
        u_a = rate_ml_per_h / (self.gain_grid.Omega_per_s / self.gain_grid.Lambda_per_s)
        if k_xe != 0:
            self.x_e_mmhg_s = (u_a - k_x * y - k_u * rate_ml_per_h) / k_xe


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

    name = "pi"

    def __init__(self, gains: PIGains | None = None, config: ControllerConfig | None = None) -> None:
        self.gains = gains or PIGains.simc()
        super().__init__(config)

    def step(self, inp: LawInput) -> LawOutput:
        e = inp.reference_mmhg - inp.map_mmhg
        kp, ti = self.gains.kp_ml_per_h_per_mmhg, self.gains.ti_s
        requested = kp * (e + self.x_e_mmhg_s / ti)
        return self._finish(requested, e, 1.0, requested)

    def resync(self, rate_ml_per_h: float, inp: LawInput) -> None:
        """Bumpless: ``rate = kp (e + x_e / ti)`` solved for ``x_e``."""
        e = inp.reference_mmhg - inp.map_mmhg
        self.u_ml_per_h = rate_ml_per_h
        self.x_e_mmhg_s = self.gains.ti_s * (rate_ml_per_h / self.gains.kp_ml_per_h_per_mmhg - e)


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

    name = "manual"

    def __init__(self, program: ManualProgram | None = None,
                 config: ControllerConfig | None = None) -> None:
        self.program = program or ManualProgram()
        self.config = config or ControllerConfig()

    def reset(self) -> None:
        pass

    def step(self, inp: LawInput) -> LawOutput:
        requested = self.program.rate_at(inp.t_s)
        return LawOutput(requested, u_a_ml_per_h=requested, x_e_mmhg_s=0.0)
