"""Design model (21) of the MAP response, delay-rate function F (8) and the synthesis scaling.

The design model is the paper's eq. (21) ('matrices1'): state ``x = [x, u, x_e]`` with
``dx/dt = -x/T + (K/T) u(t - tau)``, the actuator filter ``du/dt = -Lambda u + Omega u_a`` and the
tracking integrator ``dx_e/dt = r - y = r - x - d_o``; ``w = [r, d_o]``, ``z = [phi x_e, psi u_a]``.

Physical units: x [mmHg], u [ml/h], x_e [mmHg * xe_time_unit], time [s], K [mmHg h/ml], T [s].
``xe_time_unit_s`` is the length of x_e's time unit in seconds (1 for mmHg s, 60 for mmHg min): the
paper does not state it and the L2 gain depends on it through z_1 = phi x_e.

Scaling (DESIGN.md section 4): the LMI is solved in scaled time ``t' = t / time_scale_s`` and scaled
state ``x = D x_s``. Time scaling multiplies A, A_tau, B1, B2 by ``time_scale_s`` and leaves the L2
gain unchanged; the state scaling is a similarity transform and also leaves the gain unchanged.
Gains found in scaled coordinates are converted back with :func:`gain_to_physical`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

N_STATE = 3
N_W = 2
N_Z = 2


def delay_rate_factor(nu_tau: float | None) -> float:
    """F(nu_tau) of eq. (8); ``None`` means the delay rate is unknown (F = 7/4)."""
    if nu_tau is None:
        return 7.0 / 4.0
    if nu_tau <= 1.0:
        return 1.0
    if nu_tau < 2.0:
        return (2.0 * nu_tau - 1.0) / nu_tau
    return (7.0 * nu_tau - 8.0) / (4.0 * nu_tau - 4.0)


@dataclass(frozen=True)
class DesignMatrices:
    """State-space data of eq. (1) for the design model (21) at one frozen parameter point."""

    A: Array
    A_tau: Array
    B1: Array
    B2: Array
    C1: Array
    C1_tau: Array
    D11: Array
    D12: Array


@dataclass(frozen=True)
class ModelConstants:
    """Constants of the design model (21).

    Attributes
    ----------
    Lambda_per_s, Omega_per_s: actuator filter pole and gain [1/s].
    phi, psi: performance weights on x_e and u_a (z = [phi x_e, psi u_a]).
    xe_time_unit_s: length of the time unit of x_e [s] (1: x_e in mmHg s).
    """

    Lambda_per_s: float = 50.0
    Omega_per_s: float = 50.0
    phi: float = 0.5
    psi: float = 1.0
    xe_time_unit_s: float = 1.0


def design_matrices(K_mmhg_h_per_ml: float, T_s: float, c: ModelConstants) -> DesignMatrices:
    """Matrices of (21) in physical units, time in seconds, x_e in mmHg * xe_time_unit."""
    K, T = float(K_mmhg_h_per_ml), float(T_s)
    ce = 1.0 / c.xe_time_unit_s
    # (21): A, A_tau, B1, B2, C1, C1_tau, D11, D12
    A = np.array([[-1.0 / T, 0.0, 0.0], [0.0, -c.Lambda_per_s, 0.0], [-ce, 0.0, 0.0]])
    A_tau = np.array([[0.0, K / T, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    B1 = np.array([[0.0, 0.0], [0.0, 0.0], [ce, -ce]])
    B2 = np.array([[0.0], [c.Omega_per_s], [0.0]])
    C1 = np.array([[0.0, 0.0, c.phi], [0.0, 0.0, 0.0]])
    D12 = np.array([[0.0], [c.psi]])
    return DesignMatrices(A, A_tau, B1, B2, C1, np.zeros((N_Z, N_STATE)), np.zeros((N_Z, N_W)), D12)


@dataclass(frozen=True)
class Scaling:
    """Time and state scaling used inside the LMI.

    ``t' = t / time_scale_s``; ``x = diag(state_scale) x_s``; ``u_a = input_scale * u_a_s``;
    ``gamma^2 = gamma2_scale * g`` with ``g`` the solver's variable.
    """

    time_scale_s: float = 35.0
    state_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    input_scale: float = 1.0
    gamma2_scale: float = 1.0e3

    @property
    def D(self) -> Array:
        return np.diag(np.asarray(self.state_scale, dtype=float))


def scale_matrices(m: DesignMatrices, s: Scaling) -> DesignMatrices:
    """Apply the time and state scaling; the L2 gain w -> z is unchanged."""
    D = s.D
    Di = np.diag(1.0 / np.asarray(s.state_scale, dtype=float))
    ts = s.time_scale_s
    return DesignMatrices(
        A=ts * Di @ m.A @ D,
        A_tau=ts * Di @ m.A_tau @ D,
        B1=ts * Di @ m.B1,
        B2=ts * s.input_scale * Di @ m.B2,
        C1=m.C1 @ D,
        C1_tau=m.C1_tau @ D,
        D11=m.D11,
        D12=m.D12 * s.input_scale,
    )


def scaled_rates(rates: tuple[float, ...], s: Scaling) -> tuple[float, ...]:
    """Parameter rate bounds per scaled time unit (d rho / dt' = time_scale * d rho / dt)."""
    return tuple(r * s.time_scale_s for r in rates)


def gain_to_physical(K_scaled: Array, s: Scaling, c: ModelConstants) -> Array:
    """Convert a scaled-coordinate gain to ``u_a [ml/h] = K [x_mmhg, u_ml_per_h, x_e_mmhg_s]``.

    u_a = input_scale * K_s D^-1 x, and x_e [mmHg unit] = x_e [mmHg s] / xe_time_unit_s.
    """
    Kp = s.input_scale * np.asarray(K_scaled, dtype=float).reshape(1, N_STATE) / np.asarray(
        s.state_scale, dtype=float
    )
    Kp = Kp.copy()
    Kp[0, 2] /= c.xe_time_unit_s
    return Kp


def gain_from_physical(K_phys: Array, s: Scaling, c: ModelConstants) -> Array:
    """Inverse of :func:`gain_to_physical`."""
    Kp = np.asarray(K_phys, dtype=float).reshape(1, N_STATE).copy()
    Kp[0, 2] *= c.xe_time_unit_s
    return Kp * np.asarray(s.state_scale, dtype=float) / s.input_scale


def physical_gamma_lower_bound(psi: float, K_min: float) -> float:
    """DC lower bound on the L2 gain: w = (r, -d_o)/sqrt 2 forces u_a = sqrt(2) / K at DC."""
    return math.sqrt(2.0) * psi / K_min
