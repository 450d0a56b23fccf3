"""Closed-loop checks of a gain: frozen-parameter delay roots, H-infinity norm, sampled loop.

* Rightmost characteristic root of ``dx/dt = A_cl x + A_tau x(t - tau)`` (closed loop of (21) with
  ``u_a = K x``) by the Chebyshev (pseudospectral) discretization of the infinitesimal generator
  (Breda, Maset, Vermiglio 2005), refined by Newton's method on ``det(sI - A_cl - A_tau e^{-s tau})``
  (the second, independent computation).
* Frozen H-infinity norm ``sup_w sigma_max(G(jw))`` by a frequency sweep (:func:`hinf_sweep`, the
  one sweep, also of the ``lpv-2dof`` band checks), to compare with gamma.
* Sampled implementation of :mod:`lpv_controller_node.control` at period h: ``u_a,k = K s_k``,
  exact ZOH filter ``u_{k+1} = a u_k + b u_a,k``, pump rate ``v_k = u_{k+1}`` held on
  ``[t_k, t_k + h)``, ``x_e,k+1 = x_e,k + h (r - y_k)``, plant (22) discretized exactly with the
  fractional input delay; stable iff the spectral radius is < 1.

Gains are physical: ``u_a [ml/h] = K [x_mmhg, u_ml_per_h, x_e_mmhg_s]``, time in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gain_synthesis.model import ModelConstants, Scaling, design_matrices, gain_from_physical

Array = np.ndarray


def closed_loop(K_phys: Array, K: float, T: float, c: ModelConstants) -> tuple[Array, Array, Array,
                                                                                  Array]:
    """(A_cl, A_tau, B1, C_cl) of the closed loop (18) in design units (time in seconds)."""
    m = design_matrices(K, T, c)
    Kd = gain_from_physical(K_phys, Scaling(time_scale_s=1.0), c)
    return m.A + m.B2 @ Kd, m.A_tau, m.B1, m.C1 + m.D12 @ Kd


def _cheb(N: int) -> tuple[Array, Array]:
    """Chebyshev differentiation matrix and points on [-1, 1] (Trefethen, Spectral Methods)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    cvec = np.hstack([2.0, np.ones(N - 1), 2.0]) * (-1.0) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(cvec, 1.0 / cvec) / (dX + np.eye(N + 1))
    D = D - np.diag(D.sum(axis=1))
    return D, x


def roots_chebyshev(A0: Array, A1: Array, tau_s: float, N: int = 40) -> Array:
    """Approximate characteristic roots of dx/dt = A0 x + A1 x(t - tau) (rightmost accurate)."""
    n = A0.shape[0]
    if tau_s <= 0.0:
        return np.linalg.eigvals(A0 + A1)
    D, _ = _cheb(N)
    D = D * (2.0 / tau_s)  # theta = tau (x - 1) / 2 in [-tau, 0]
    M = np.kron(D, np.eye(n))
    M[:n, :] = 0.0
    M[:n, :n] = A0  # theta = 0 row: x'(0) = A0 x(0) + A1 x(-tau)
    M[:n, N * n:] = A1
    return np.linalg.eigvals(M)


def _char_det(s: complex, A0: Array, A1: Array, tau: float) -> complex:
    n = A0.shape[0]
    return complex(np.linalg.det(s * np.eye(n) - A0 - A1 * np.exp(-s * tau)))


def newton_root(s0: complex, A0: Array, A1: Array, tau: float, iters: int = 50) -> complex:
    """Newton (finite-difference derivative) on det(sI - A0 - A1 e^{-s tau}) = 0."""
    s = complex(s0)
    for _ in range(iters):
        f = _char_det(s, A0, A1, tau)
        h = 1e-7 * max(1.0, abs(s))
        df = (_char_det(s + h, A0, A1, tau) - _char_det(s - h, A0, A1, tau)) / (2 * h)
        if df == 0:
            break
        step = f / df
        s -= step
        if abs(step) < 1e-13 * max(1.0, abs(s)):
            break
    return s


@dataclass(frozen=True)
class RootCheck:
    rightmost_chebyshev_per_s: float
    rightmost_newton_per_s: float
    stable: bool


def rightmost_root(A0: Array, A1: Array, tau_s: float, N: int = 40) -> RootCheck:
    """Rightmost root computed two ways (Chebyshev generator, Newton refinement)."""
    ev = roots_chebyshev(A0, A1, tau_s, N)
    ev = ev[np.isfinite(ev)]
    # keep roots within the resolved region (spurious generator modes are far left / very fast)
    lead = ev[np.argsort(-ev.real)][:6]
    refined = [newton_root(complex(z), A0, A1, tau_s) if tau_s > 0 else complex(z) for z in lead]
    cheb = float(max(z.real for z in lead))
    newton = float(max(z.real for z in refined))
    return RootCheck(cheb, newton, cheb < 0 and newton < 0)


def sweep_frequencies(n_freq: int, decades: tuple[float, float] = (-6.0, 3.0)) -> Array:
    """0 and ``n_freq`` log-spaced frequencies from 10^decades[0] to 10^decades[1] [rad/s]."""
    return np.concatenate([[0.0], np.logspace(decades[0], decades[1], n_freq)])


def hinf_sweep(A0: Array, A1: Array, B1: Array, C: Array, D: Array | None, tau_s: float,
               w_rad_per_s: Array) -> tuple[float, float]:
    """H-infinity norm of ``C (sI - A0 - A1 e^{-s tau})^-1 B1 + D`` by a frequency sweep over
    ``w_rad_per_s``; returns (norm, peak frequency [rad/s]).

    The one sweep of the synthesis: all frequencies in one batched solve of
    ``(jw I - A0 - A1 e^{-jw tau}) X = B1``. ``D`` None: no feedthrough.
    """
    s = 1j * w_rad_per_s
    M = (s[:, None, None] * np.eye(A0.shape[0]) - A0[None]
         - A1[None] * np.exp(-s * tau_s)[:, None, None])
    X = np.linalg.solve(M, np.broadcast_to(B1.astype(complex), (len(w_rad_per_s), *B1.shape)))
    G = C[None] @ X if D is None else C[None] @ X + D[None]
    sv = np.linalg.svd(G, compute_uv=False)[:, 0]
    i = int(np.argmax(sv))
    return float(sv[i]), float(w_rad_per_s[i])


def hinf_frozen(K_phys: Array, K: float, T: float, tau_s: float, c: ModelConstants,
                n_freq: int = 3000) -> tuple[float, float]:
    """Frozen H-infinity norm w -> z of the closed loop (18) (:func:`hinf_sweep` from 0 and
    1e-6 to 1e3 rad/s); returns (norm, peak frequency)."""
    A0, A1, B1, Cz = closed_loop(K_phys, K, T, c)
    return hinf_sweep(A0, A1, B1, Cz, None, tau_s, sweep_frequencies(n_freq, (-6.0, 3.0)))


def sampled_matrix(K_phys: Array, K: float, T: float, tau_s: float, h: float,
                   Lambda: float, Omega: float) -> Array:
    """Transition matrix of the sampled closed loop (see module docstring)."""
    d = int(math.floor(tau_s / h + 1e-12))
    f = tau_s - d * h
    m = d + 1  # history v_{k-1} .. v_{k-d-1}
    N = 3 + m
    a = math.exp(-Lambda * h)
    b = (Omega / Lambda) * (1.0 - a)
    ad = math.exp(-h / T)
    g1 = K * (math.exp(-(h - f) / T) - math.exp(-h / T))  # weight of v_{k-d-1}
    g0 = K * (1.0 - math.exp(-(h - f) / T))  # weight of v_{k-d}
    k = np.asarray(K_phys, dtype=float).reshape(-1)
    Lv = np.zeros(N)
    Lv[:3] = b * k
    Lv[1] += a  # v_k = a u_k + b K s_k
    Phi = np.zeros((N, N))
    Phi[0, 0] = ad
    Phi[0, :] += g1 * _e(N, 3 + d)  # h_{d+1} = v_{k-d-1}
    Phi[0, :] += g0 * (Lv if d == 0 else _e(N, 3 + d - 1))
    Phi[1, :] = Lv
    Phi[2, 2] = 1.0
    Phi[2, 0] = -h
    Phi[3, :] = Lv
    for j in range(1, m):
        Phi[3 + j, 3 + j - 1] = 1.0
    return Phi


def _e(N: int, i: int) -> Array:
    v = np.zeros(N)
    v[i] = 1.0
    return v


def sampled_spectral_radius(K_phys: Array, K: float, T: float, tau_s: float, h: float,
                            Lambda: float, Omega: float) -> float:
    Phi = sampled_matrix(K_phys, K, T, tau_s, h, Lambda, Omega)
    return float(np.max(np.abs(np.linalg.eigvals(Phi))))


def simulate_sampled_step(K_phys: Array, K: float, T: float, tau_s: float, h: float,
                          Lambda: float, Omega: float, r_mmhg: float, t_end_s: float) -> Array:
    """Linear (unsaturated) sampled response to a reference step; returns x at each sample."""
    Phi = sampled_matrix(K_phys, K, T, tau_s, h, Lambda, Omega)
    N = Phi.shape[0]
    s = np.zeros(N)
    br = np.zeros(N)
    br[2] = h * r_mmhg
    out = []
    for _ in range(int(t_end_s / h)):
        out.append(s[0])
        s = Phi @ s + br
    return np.asarray(out)
