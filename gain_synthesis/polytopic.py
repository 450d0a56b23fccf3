"""Grid-free (polytopic) form of Theorem 2: LMI (19) affine in theta, imposed at vertices only.

The design model (21) is affine in ``theta = (theta1, theta2) = (1/T, K/T)``:
``A = [[-theta1, 0, 0], [0, -Lambda, 0], [-1, 0, 0]]`` and ``A_tau = [[0, theta2, 0], 0, 0]``
(B1, B2, C1, D12 constant). With decision variables

* ``P~(theta) = P0 + sigma1 P1 + sigma2 P2`` affine in theta (``sigma = (theta - c) / h``, the
  normalized coordinates of the theta region, same function class),
* ``S~, U, Q~, R~`` and ``Y`` constant (one robust gain ``K = Y U^-1``, exactly the gain the
  controller applies everywhere: multilinear interpolation of a constant table is that constant),

every block of (19) is affine in ``theta`` (terms ``A(theta) U``, ``A_tau(theta) U``) and affine
in ``theta'`` (``dP~/dt = sigma1' P1 + sigma2' P2`` does not depend on theta). The LMI is then
affine jointly in ``(theta, theta')``, so by convexity it holds on the product of the convex hull
of the theta vertices and the theta-rate box whenever it holds at the product vertices. With
constant U the congruence step of the proof of Theorem 2 is exact (``U^T dP/dt U = dP~/dt``), and
S~ is constant as the ``x(t - tau) = x(t - tau_n) + mu X^-1 u1`` step needs: the certificate is
rigorous on the whole box ``K x T x tau`` (tau enters only through tau_n, mu and nu_tau).

Theta region (:func:`theta_region`): the map ``(K, T) -> (1/T, K/T)`` sends the box
``[K_lo, K_hi] x [T_lo, T_hi]`` onto the quadrilateral ``{theta1 in [1/T_hi, 1/T_lo],
K_lo theta1 <= theta2 <= K_hi theta1}`` (a trapezoid whose vertices are the images of the four box
corners; it is convex, so it *is* the image, not only a superset). ``kind="rectangle"`` uses the
bounding rectangle instead (a superset, more conservative).

Theta-rate box (:func:`theta_rate_bounds`): ``theta1' = -T'/T^2`` and
``theta2' = K'/T - K T'/T^2``. Over the box and ``|K'| <= nu_K``, ``|T'| <= nu_T``:
``|theta1'| <= nu_T / T_lo^2`` and, by the triangle inequality,
``|theta2'| <= nu_K / T_lo + K_hi nu_T / T_lo^2`` (both terms are largest at K = K_hi, T = T_lo,
and the signs of K' and T' are independent, so both bounds are attained). The set of attainable
``theta'`` at a fixed (K, T) is a parallelogram inside this rectangle; using the rectangle for all
theta is a (convex) superset of the attainable (theta, theta') pairs, hence sufficient.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Literal

import cvxpy as cp
import numpy as np

from gain_synthesis.certify import Certificate, certify, max_eig, min_eig
from gain_synthesis.gridded import Theorem2Setup
from gain_synthesis.lmi import assemble_numpy, fill_lower, lmi19_blocks
from gain_synthesis.model import N_STATE, DesignMatrices, design_matrices, scale_matrices
from gain_synthesis.problem import Theorem2Problem
from map_interfaces.errors import SynthesisConfigError, check_choice, check_number

n = N_STATE
Theta = tuple[float, float]
RegionKind = Literal["trapezoid", "rectangle"]


def theta_of(K_mmhg_h_per_ml: float, T_s: float) -> Theta:
    """theta = (1/T [1/s], K/T [mmHg h/(ml s)]) of the design model (21)."""
    return (1.0 / T_s, K_mmhg_h_per_ml / T_s)


def rho_of(theta: Theta) -> tuple[float, float]:
    """Inverse of :func:`theta_of`: (K [mmHg h/ml], T [s])."""
    return (theta[1] / theta[0], 1.0 / theta[0])


def theta_dot_of(K: float, T: float, K_dot: float, T_dot: float) -> Theta:
    """Chain rule: theta1' = -T'/T^2, theta2' = K'/T - K T'/T^2 [per s]."""
    return (-T_dot / T**2, K_dot / T - K * T_dot / T**2)


def theta_rate_bounds(box: tuple[tuple[float, float], ...],
                      rates: tuple[float, ...]) -> Theta:
    """Bounds (|theta1'|_max, |theta2'|_max) over the box for |K'| <= rates[0], |T'| <= rates[1].

    ``|theta1'| <= nu_T / T_lo^2``; ``|theta2'| <= nu_K / T_lo + K_hi nu_T / T_lo^2`` (see the
    module docstring; both are attained at K = K_hi, T = T_lo with suitable signs of K', T').
    """
    (_k_lo, k_hi), (t_lo, _t_hi) = box[0], box[1]
    nu_K, nu_T = float(rates[0]), float(rates[1])
    check_number("box.T_s[0]", t_lo, lo=0.0, lo_open=True, error=SynthesisConfigError)
    return (nu_T / t_lo**2, nu_K / t_lo + k_hi * nu_T / t_lo**2)


@dataclass(frozen=True)
class ThetaRegion:
    """Theta polytope (vertices), its normalization and the theta-rate box.

    ``vertices`` in physical theta [1/s, mmHg h/(ml s)]; ``center``/``half_range`` of the bounding
    rectangle define sigma = (theta - center) / half_range; ``rate_bounds`` [per s^2 units].
    """

    kind: str
    vertices: tuple[Theta, ...]
    center: Theta
    half_range: Theta
    rate_bounds: Theta

    def sigma(self, theta: Theta) -> Theta:
        return ((theta[0] - self.center[0]) / self.half_range[0],
                (theta[1] - self.center[1]) / self.half_range[1])

    def rate_vertices(self) -> list[Theta]:
        b1, b2 = self.rate_bounds
        return [(s1 * b1, s2 * b2) for s1, s2 in itertools.product((-1.0, 1.0), repeat=2)]


def theta_region(box: tuple[tuple[float, float], ...], rates: tuple[float, ...],
                 kind: RegionKind = "trapezoid") -> ThetaRegion:
    """Theta region containing the image of the (K, T) box (exact image for ``trapezoid``)."""
    check_choice("whole_box.theta_region", kind, ("trapezoid", "rectangle"),
                 error=SynthesisConfigError)
    (k_lo, k_hi), (t_lo, t_hi) = box[0], box[1]
    corners = [theta_of(K, T) for K in (k_lo, k_hi) for T in (t_lo, t_hi)]
    th1 = (1.0 / t_hi, 1.0 / t_lo)
    th2 = (k_lo / t_hi, k_hi / t_lo)
    if kind == "trapezoid":
        verts = tuple(corners)
    else:
        verts = tuple((a, b) for a in th1 for b in th2)
    center = (0.5 * (th1[0] + th1[1]), 0.5 * (th2[0] + th2[1]))
    half = (0.5 * (th1[1] - th1[0]), 0.5 * (th2[1] - th2[0]))
    return ThetaRegion(kind, verts, center, half, theta_rate_bounds(box, rates))


def matrices_at_theta(setup: Theorem2Setup, theta: Theta) -> DesignMatrices:
    """Scaled matrices of (21) at theta (K = theta2/theta1, T = 1/theta1; affine in theta)."""
    K, T = rho_of(theta)
    return scale_matrices(design_matrices(K, T, setup.constants), setup.scaling)


@dataclass(frozen=True)
class PolyValues:
    """Solver values (scaled coordinates): P~ = P0 + sigma1 P1 + sigma2 P2; the rest constant."""

    P: tuple[np.ndarray, np.ndarray, np.ndarray]
    S: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    gamma2: float

    def P_at(self, sig: Theta) -> np.ndarray:
        return _P_at(self.P, sig)


class PolytopicProblem(Theorem2Problem[PolyValues, Theorem2Setup]):
    """LMI (19) at the (theta vertex, rate vertex) pairs; DPP in (lambda2, lambda3).

    ``fixed_gain`` (scaled, 1 x 3): analysis of a given constant gain, Y := K U (Theorem 1 with
    the closed loop substituted and the slack structure of the proof of Theorem 2).
    ``fixed_gamma``: max-margin feasibility at a given gamma^2 (see :class:`Theorem2Problem`), the
    fallback when the min-gamma answer is inaccurate and fails the numpy re-check.
    """

    def __init__(self, setup: Theorem2Setup, region: ThetaRegion,
                 fixed_gain: np.ndarray | None = None, fixed_gamma: bool = False) -> None:
        self.region = region
        self.fixed_gain = None if fixed_gain is None else np.asarray(fixed_gain).reshape(1, n)
        super().__init__(setup, fixed_gamma)

    def _declare_variables(self) -> None:
        self.P = [cp.Variable((n, n), symmetric=True, name=f"P{i}") for i in range(3)]
        self.S = cp.Variable((n, n), symmetric=True, name="S")
        self.U = cp.Variable((n, n), name="U")
        self.Yv = cp.Variable((1, n), name="Y")
        self.Q = cp.Variable((n, n), symmetric=True, name="Q")
        self.R = cp.Variable((n, n), symmetric=True, name="R")

    def _constraints(self, gamma2: Any, margin: Any) -> list[cp.Constraint]:
        setup, region = self.setup, self.region
        Y: Any = self.Yv if self.fixed_gain is None else self.fixed_gain @ self.U
        cons: list[cp.Constraint] = []
        for theta in region.vertices:
            m = matrices_at_theta(setup, theta)
            Pt = _P_at(self.P, region.sigma(theta))
            for rd in region.rate_vertices():
                blocks = lmi19_blocks(m, Pt, _pdot(self.P, rd, region, setup), self.S, self.Q,
                                      self.R, self.U, Y, gamma2, self.lam2, self.lam3,
                                      setup.tau_n, setup.mu, setup.F)
                M = cp.bmat(fill_lower(blocks))
                cons.append(0.5 * (M + M.T) << -margin * np.eye(M.shape[0]))
            cons.append(Pt >> margin * np.eye(n))
        cons += [self.S >> margin * np.eye(n), self.Q >> margin * np.eye(n),
                 self.R >> margin * np.eye(n)]
        return cons

    @property
    def n_lmis(self) -> int:
        return len(self.region.vertices) * len(self.region.rate_vertices())

    def _values(self, gamma2: float) -> PolyValues | None:
        if any(x.value is None for x in (*self.P, self.S, self.U, self.Q, self.R)):
            return None
        U = np.array(self.U.value)
        if self.fixed_gain is not None:
            Y = self.fixed_gain @ U
        elif self.Yv.value is None:
            return None
        else:
            Y = np.array(self.Yv.value)
        P0, P1, P2 = (np.array(p.value) for p in self.P)
        return PolyValues((P0, P1, P2), np.array(self.S.value), U, Y, np.array(self.Q.value),
                          np.array(self.R.value), gamma2)


def _P_at(P: Any, sig: Theta) -> Any:
    """P~(theta) = P0 + sigma1 P1 + sigma2 P2 (cvxpy or numpy coefficients)."""
    return P[0] + sig[0] * P[1] + sig[1] * P[2]


def _pdot(P: Any, rd: Theta, region: ThetaRegion, setup: Theorem2Setup) -> Any:
    """dP~/dt' (scaled time) = ts (theta1'/h1 P1 + theta2'/h2 P2); theta' in physical 1/s units."""
    ts = setup.scaling.time_scale_s
    return (ts * rd[0] / region.half_range[0]) * P[1] + (ts * rd[1] / region.half_range[1]) * P[2]


# --- numpy re-check ---------------------------------------------------------------------------------

def lmi_at(setup: Theorem2Setup, region: ThetaRegion, v: PolyValues, gamma2: float,
           lam2_s: float, lam3: float, theta: Theta, theta_dot: Theta,
           gain_scaled: np.ndarray | None = None) -> np.ndarray:
    """LMI (19) matrix (numpy) at one (theta, theta') with the solver's functions P~, S~, U, Y."""
    m = matrices_at_theta(setup, theta)
    Y = v.Y if gain_scaled is None else np.asarray(gain_scaled).reshape(1, n) @ v.U
    blocks = lmi19_blocks(m, v.P_at(region.sigma(theta)), _pdot(v.P, theta_dot, region, setup),
                          v.S, v.Q, v.R, v.U, Y, gamma2, lam2_s / setup.scaling.time_scale_s, lam3,
                          setup.tau_n, setup.mu, setup.F)
    return assemble_numpy(blocks)


def vertex_pairs(region: ThetaRegion) -> list[tuple[Theta, Theta]]:
    return [(t, r) for t in region.vertices for r in region.rate_vertices()]


def certify_on_vertices(setup: Theorem2Setup, region: ThetaRegion, v: PolyValues, lam2_s: float,
                        lam3: float, gain_scaled: np.ndarray | None = None, tol: float = 1e-10,
                        bisect_iters: int = 40) -> Certificate:
    """Smallest gamma for which LMI (19) holds at every (theta vertex, rate vertex) pair.

    Positivity: P~ at every theta vertex (which covers the region by convexity), S~, Q~, R~.
    """
    pairs = vertex_pairs(region)
    positive = [v.S, v.Q, v.R] + [v.P_at(region.sigma(t)) for t in region.vertices]
    return certify(lambda g2: [lmi_at(setup, region, v, g2, lam2_s, lam3, t, r, gain_scaled)
                               for t, r in pairs],
                   positive, v.gamma2, where="vertices", tol=tol, bisect_iters=bisect_iters)


def random_interior_pairs(box: tuple[tuple[float, float], ...], rates: tuple[float, ...],
                          n_points: int, seed: int = 0) -> list[tuple[Theta, Theta]]:
    """(theta, theta') of random admissible (K, T, K', T') in the box and rate box."""
    rng = np.random.default_rng(seed)
    (k_lo, k_hi), (t_lo, t_hi) = box[0], box[1]
    out = []
    for _ in range(n_points):
        K, T = rng.uniform(k_lo, k_hi), rng.uniform(t_lo, t_hi)
        Kd, Td = rng.uniform(-rates[0], rates[0]), rng.uniform(-rates[1], rates[1])
        out.append((theta_of(K, T), theta_dot_of(K, T, Kd, Td)))
    return out


def check_points(setup: Theorem2Setup, region: ThetaRegion, v: PolyValues, gamma: float,
                 lam2_s: float, lam3: float, pairs: list[tuple[Theta, Theta]],
                 gain_scaled: np.ndarray | None = None) -> tuple[float, float]:
    """(max LMI eigenvalue, min eigenvalue of P~) at ``pairs`` for a given gamma."""
    g2 = gamma * gamma
    lm = max_eig([lmi_at(setup, region, v, g2, lam2_s, lam3, t, r, gain_scaled) for t, r in pairs])
    pm = min_eig([v.P_at(region.sigma(t)) for t, _ in pairs])
    return lm, pm
