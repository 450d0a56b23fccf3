"""Band-wise Theorem 2 synthesis of the ``lpv-2dof`` feedback (sampled input-delay form).

For one delay band the closed loop of :mod:`gain_synthesis.sampled_loop_lmi` is affine in
``(theta1, theta1', rho)``; LMI (19) in that form is imposed at the 2 x 2 x 2 vertices of the box
``theta1 in [1/T_max, 1/T_min]``, ``theta1' in [-nu1, nu1]``, ``rho in [rho_lo, rho_hi]`` with
P~(theta1) affine and S~, S~3, Q~, R~, U, Y constant. The LMI matrix is affine in the vertex
coordinates, so by convexity it holds on the whole box: every K (K only enters through rho once
the gain is scaled by T/K), every T and rate, and every delay in the band's range. Every solver
answer is re-checked with numpy (:func:`gain_synthesis.certify.certify`).

Entry points: :class:`BandSpec` (what one band must cover), :class:`BandProblem` (the compiled
min-gamma / max-margin problem, a :class:`gain_synthesis.problem.Theorem2Problem`; DPP in lambda2,
lambda3 and the integrator-channel scaling kappa), :func:`design_band` (compass search over the
search point (lambda2, lambda3, kappa) of certified solves), :func:`certify_gain` (analysis of a
given gain), :func:`recertify` (the numpy re-check of a finished design at its own search point),
:func:`extend_band` (largest certified delay range of a shipped gain) and :func:`rho_margin`
(largest certified gain-drift interval of a shipped gain).

kappa, the integrator channel's small-gain scaling (kappa^2 is its multiplier), is a search
variable like lambda2 and lambda3, not a property of the band: a :class:`BandDesign` records the
searched (lambda2, lambda3, kappa) once, as its :attr:`BandDesign.point`.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import cvxpy as cp
import numpy as np

from gain_synthesis.certified import BAND_FALLBACK, CertifiedSolve, CertifiedSolver, SearchPoint
from gain_synthesis.certify import Certificate, certify
from gain_synthesis.compass import Axis, Task, compass_search
from gain_synthesis.lmi import fill_lower
from gain_synthesis.model import Scaling, delay_rate_factor
from gain_synthesis.problem import Theorem2Problem
from gain_synthesis.sampled_loop_lmi import LoopData, N, assemble_numpy, lmi_t2_blocks
from map_interfaces.bounds import TAU_MAX_S

#: gamma^2 = GAMMA2_SCALE * g, g the solver's variable (the sampled-loop gammas are O(10-1000)).
GAMMA2_SCALE = 1.0e2


@dataclass(frozen=True)
class Weights:
    """Performance output ``z = [phi_e x_e [mmHg s], phi_x (r - xb) [mmHg], psi v_n [mmHg/s]]``."""

    phi_e: float = 0.01
    phi_x: float = 0.0
    psi: float = 1.0


@dataclass(frozen=True)
class BandSpec:
    """What one band's certificate covers (physical units, seconds).

    ``tau_hat_range_s``: delay estimates for which the band is in use; ``tau_range_s``: transport
    delay at plant time; ``nu_tau``: bound on |dtau/dt| [s/s]; ``rho_range``: drift ratio
    theta2(t) / theta2(t_k) of theta2 = K/T over the loop delay; ``theta1_range_per_s``: 1/T
    range; ``theta1_rate_per_s2``: |d(1/T)/dt| bound; ``h_s``: sample period.

    With nu_tau < 1 the delay channel uses F(nu_tau) of (8) (= 1) for tau and a separate sawtooth
    channel of gain h / sqrt(1 - nu_tau); otherwise one channel covers tau + [0, h) with
    ``F_single`` (2: Cauchy-Schwarz, valid for any delay function).
    """

    name: str
    tau_hat_range_s: tuple[float, float]
    tau_range_s: tuple[float, float]
    rho_range: tuple[float, float]
    theta1_range_per_s: tuple[float, float]
    theta1_rate_per_s2: float
    nu_tau: float | None = 0.25
    h_s: float = 1.0
    weights: Weights = field(default_factory=Weights)
    F_single: float = 2.0

    @property
    def split(self) -> bool:
        """True if the ZOH sawtooth has its own channel (needs nu_tau < 1)."""
        return self.nu_tau is not None and self.nu_tau < 1.0

    @property
    def delay_range_s(self) -> tuple[float, float]:
        """Range covered by the delay channel (tau alone, or tau + sawtooth) [s]."""
        lo, hi = self.tau_range_s
        return (lo, hi) if self.split else (lo, hi + self.h_s)

    @property
    def d_range_s(self) -> tuple[float, float]:
        """Total loop delay tau + sawtooth covered [s]."""
        return (self.tau_range_s[0], self.tau_range_s[1] + self.h_s)

    @property
    def F(self) -> float:
        return delay_rate_factor(self.nu_tau) if self.split else self.F_single

    @property
    def h_q_s(self) -> float:
        """Gain of the sawtooth channel h / sqrt(1 - nu_tau) [s] (0 when not split)."""
        if not self.split or self.nu_tau is None:
            return 0.0
        return self.h_s / math.sqrt(1.0 - self.nu_tau)

    @property
    def tau_n_s(self) -> float:
        return 0.5 * sum(self.delay_range_s)

    @property
    def mu_s(self) -> float:
        lo, hi = self.delay_range_s
        return 0.5 * (hi - lo)

    @property
    def time_scale_s(self) -> float:
        """Time unit inside the LMI: tau_n (at least 2 s)."""
        return max(self.tau_n_s, 2.0)


@dataclass(frozen=True)
class BandSetup:
    """The :class:`gain_synthesis.problem.ProblemSetup` of one band."""

    band: BandSpec
    margin: float = 1e-8
    solver: str = "CLARABEL"

    @property
    def scaling(self) -> Scaling:
        return Scaling(time_scale_s=self.band.time_scale_s, gamma2_scale=GAMMA2_SCALE)


Vertex = tuple[LoopData, float, float]


def vertex_data(b: BandSpec, kappa: Any, inv_kappa: Any = None,
                lam_inv_kappa: tuple[Any, Any] = (None, None)) -> list[Vertex]:
    """(scaled loop data, sigma1, d sigma1 / dt') at the 8 vertices (theta1, rho, theta1').

    ``kappa``: the integrator-channel scaling, a float (numpy; Bc then holds 1/kappa) or a cvxpy
    Parameter with ``inv_kappa`` and ``lam_inv_kappa`` (lambda2/kappa, lambda3/kappa).
    """
    ts = b.time_scale_s
    lo, hi = b.theta1_range_per_s
    c, hr = 0.5 * (lo + hi), 0.5 * (hi - lo)
    w = b.weights
    out = []
    for th1, rho, sgn in itertools.product((lo, hi), b.rho_range, (-1.0, 1.0)):
        A = np.array([[-ts * th1, 0.0], [-1.0, 0.0]])
        B1 = np.array([[0.0, ts], [1.0, 0.0]])
        hp = b.h_s / ts
        Bc = np.array([[0.0], [hp if inv_kappa is not None else hp / kappa]])
        C1 = np.array([[0.0, w.phi_e * ts], [-w.phi_x, 0.0], [0.0, 0.0]])
        D11 = np.array([[0.0, 0.0], [w.phi_x, 0.0], [0.0, 0.0]])
        D12 = np.array([[0.0], [0.0], [w.psi / ts]])
        m = LoopData(A=A, rho=float(rho), B1=B1, Bc=Bc, C1=C1, D11=D11, D12=D12,
                     c2=np.array([[1.0, 0.0]]), tau_n=b.tau_n_s / ts, mu=b.mu_s / ts,
                     h_q=b.h_q_s / ts, F=b.F, kappa=kappa,
                     inv_kappa=inv_kappa, lam2_inv_kappa=lam_inv_kappa[0],
                     lam3_inv_kappa=lam_inv_kappa[1])
        sig = (th1 - c) / hr if hr > 0 else 0.0
        sdot = sgn * ts * b.theta1_rate_per_s2 / hr if hr > 0 else 0.0  # d sigma1 / dt'
        out.append((m, sig, sdot))
    return out


def gain_to_normalized(Kn_scaled: np.ndarray, b: BandSpec) -> np.ndarray:
    """Scaled gain (on [xb, x_e / ts], per scaled time) -> [kn_x 1/s, kn_e 1/s^2]."""
    ts = b.time_scale_s
    k = np.asarray(Kn_scaled, dtype=float).reshape(2)
    return np.array([k[0] / ts, k[1] / ts**2])


def gain_from_normalized(Kn: np.ndarray, b: BandSpec) -> np.ndarray:
    """Inverse of :func:`gain_to_normalized` (1 x 2 scaled gain)."""
    ts = b.time_scale_s
    k = np.asarray(Kn, dtype=float).reshape(2)
    return np.array([[k[0] * ts, k[1] * ts**2]])


@dataclass(frozen=True)
class BandValues:
    """Decision variables of one band (scaled): P~ = P0 + sigma1 P1, S~, S~3, Q~, R~, U, Y."""

    P0: np.ndarray
    P1: np.ndarray
    S: np.ndarray
    S3: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    gamma2: float


class BandProblem(Theorem2Problem[BandValues, BandSetup]):
    """The sampled-loop LMI (19) of one band at its 8 vertices (module docstring).

    ``fixed_gain_scaled`` (1 x 2): analysis of a given gain (Y := Kn U). The integrator-channel
    scaling kappa enters through the Parameters kappa, 1/kappa, lambda2/kappa, lambda3/kappa
    (separate Parameters keep the problem DPP: no Parameter times Parameter).
    """

    def __init__(self, setup: BandSetup, fixed_gain_scaled: np.ndarray | None = None,
                 fixed_gamma: bool = False) -> None:
        self.fixed_gain = (None if fixed_gain_scaled is None
                           else np.asarray(fixed_gain_scaled, dtype=float).reshape(1, N))
        self.kappa = cp.Parameter(name="kappa", pos=True, value=1.0)
        self.inv_kappa = cp.Parameter(name="inv_kappa", pos=True, value=1.0)
        self.lam2_inv_kappa = cp.Parameter(name="lambda2_over_kappa", value=1.0)
        self.lam3_inv_kappa = cp.Parameter(name="lambda3_over_kappa", value=0.0)
        super().__init__(setup, fixed_gamma)

    def _declare_variables(self) -> None:
        self.P0 = cp.Variable((N, N), symmetric=True)
        self.P1 = cp.Variable((N, N), symmetric=True)
        self.S = cp.Variable((N, N), symmetric=True)
        self.S3 = cp.Variable((N, N), symmetric=True)
        self.Q = cp.Variable((N, N), symmetric=True)
        self.R = cp.Variable((N, N), symmetric=True)
        self.U = cp.Variable((N, N))
        self.Y = cp.Variable((1, N))

    def _gain_term(self) -> Any:
        return self.Y if self.fixed_gain is None else self.fixed_gain @ self.U

    def _constraints(self, gamma2: Any, margin: Any) -> list[cp.Constraint]:
        verts = vertex_data(self.setup.band, self.kappa, self.inv_kappa,
                            (self.lam2_inv_kappa, self.lam3_inv_kappa))
        Y = self._gain_term()
        eye = np.eye(N)
        cons = []
        for m, sig, sdot in verts:
            blocks = lmi_t2_blocks(m, self.P0 + sig * self.P1, sdot * self.P1, self.S, self.S3,
                                   self.Q, self.R, self.U, Y, gamma2, self.lam2, self.lam3)
            M = cp.bmat(fill_lower(blocks))
            cons.append(0.5 * (M + M.T) << -margin * np.eye(M.shape[0]))
        cons += [self.P0 + sig * self.P1 >> margin * eye for sig in (-1.0, 1.0)]
        cons += [X >> margin * eye for X in (self.S, self.S3, self.Q, self.R)]
        return cons

    def _values(self, gamma2: float) -> BandValues | None:
        vals = [v.value for v in (self.P0, self.P1, self.S, self.S3, self.Q, self.R, self.U)]
        if any(v is None for v in vals):
            return None
        U = np.array(self.U.value)
        Y = np.array(self.Y.value) if self.fixed_gain is None else self.fixed_gain @ U
        if not np.all(np.isfinite(Y)):
            return None
        P0, P1, S, S3, Q, R, _ = (np.array(v) for v in vals)
        return BandValues(P0, P1, S, S3, Q, R, U, Y, gamma2)

    @property
    def n_lmis(self) -> int:
        return 8

    def _set_search_variables(self, lambda2_scaled: float, lambda3: float,
                              extra: tuple[float, ...]) -> None:
        """The integrator-channel scaling kappa (``extra = (kappa,)``) and the lambda / kappa
        Parameters for the next solve."""
        if len(extra) != 1 or not extra[0] > 0:
            raise ValueError(f"extra: the band form searches one more variable, kappa > 0, "
                             f"got {extra!r}")
        kappa = extra[0]
        self.kappa.value, self.inv_kappa.value = kappa, 1.0 / kappa
        self.lam2_inv_kappa.value = lambda2_scaled / kappa
        self.lam3_inv_kappa.value = lambda3 / kappa


def band_lmis(band: BandSpec, v: BandValues, point: SearchPoint, gamma2: float
              ) -> list[np.ndarray]:
    """Numpy LMI matrices at the 8 vertices for the solver's variables at the search point
    (lambda2 [s], lambda3, kappa)."""
    lam2, lam3, kappa = point[0] / band.time_scale_s, point[1], point[2]
    out = []
    for m, sig, sdot in vertex_data(band, kappa):
        out.append(assemble_numpy(lmi_t2_blocks(m, v.P0 + sig * v.P1, sdot * v.P1, v.S, v.S3,
                                                v.Q, v.R, v.U, v.Y, gamma2, lam2, lam3)))
    return out


def certify_band(band: BandSpec, v: BandValues, point: SearchPoint) -> Certificate:
    """Numpy re-check of a band solution at its search point (lambda2 [s], lambda3, kappa): the
    smallest gamma that passes at every vertex."""
    positive = [v.P0 - v.P1, v.P0 + v.P1, v.S, v.S3, v.Q, v.R]
    return certify(lambda g2: band_lmis(band, v, point, g2), positive, v.gamma2,
                   where="vertices", bisect_iters=60)


def band_solver(band: BandSpec, fixed_gain_scaled: np.ndarray | None = None
                ) -> CertifiedSolver[BandValues]:
    """The certified solver of one band (:data:`gain_synthesis.certified.BAND_FALLBACK`);
    ``fixed_gain_scaled`` (1 x 2): analysis of a given gain."""
    setup = BandSetup(band)
    return CertifiedSolver(lambda fixed_gamma: BandProblem(setup, fixed_gain_scaled, fixed_gamma),
                           lambda v, point: certify_band(band, v, point), BAND_FALLBACK)


@dataclass(frozen=True)
class BandDesign:
    """A certified band: the search point (lambda2, lambda3, kappa), gamma, the normalized gain
    and the certificate. ``kappa`` is recorded here only (not in the band)."""

    band: BandSpec
    lambda2_s: float
    lambda3: float
    kappa: float
    gamma: float
    gain_normalized: np.ndarray      # [kn_x 1/s, kn_e 1/s^2]
    values: BandValues | None
    certificate: Certificate | None
    n_solves: int
    elapsed_s: float
    path: str = "failed"             # the certified solve's path (CertifiedSolve.path)

    @property
    def point(self) -> SearchPoint:
        """The searched (lambda2 [s], lambda3, kappa) of the certificate."""
        return (self.lambda2_s, self.lambda3, self.kappa)


def recertify(d: BandDesign) -> Certificate:
    """The numpy re-check of a finished design's variables at its own search point."""
    if d.values is None:
        raise ValueError(f"{d.band.name}: no certified variables to re-check")
    return certify_band(d.band, d.values, d.point)


#: The band's search axes: lambda2 [s] and kappa in log, lambda3 linear.
BAND_AXES = (Axis("lambda2_s", log=True), Axis("lambda3"), Axis("kappa", log=True))


def start_points(band: BandSpec) -> tuple[list[SearchPoint], SearchPoint]:
    """Coarse start grid: lambda2 [s] log-spaced around the band's delay scale, lambda3 in
    {-0.25, 0, 0.25}, kappa in {0.1, 1, 10}; and the first compass steps."""
    ts = band.time_scale_s
    l2 = [float(v) for v in np.geomspace(0.5 * ts, 20.0 * ts, 4)]
    pts: list[SearchPoint] = [(a, b, k) for a in l2 for b in (-0.25, 0.0, 0.25)
                              for k in (0.1, 1.0, 10.0)]
    return pts, (math.log(40.0) / 6, 0.125, math.log(10.0) / 2)


def _design(band: BandSpec, solver: CertifiedSolver[BandValues], start: list[SearchPoint],
            steps: SearchPoint, iterations: int, t0: float, gain: np.ndarray | None
            ) -> BandDesign:
    def evaluate(tasks: list[Task]) -> list[CertifiedSolve[BandValues]]:
        return [solver.solve(point) for _track, point in tasks]

    found = compass_search(evaluate, BAND_AXES, start, steps, iterations)[None]
    p, best = found.best_at, found.best
    v = best.values
    if v is None:
        kn = np.full(2, math.nan) if gain is None else gain
        return BandDesign(band, p[0], p[1], p[2], math.inf, kn, None, None, solver.n_solves,
                          time.perf_counter() - t0)
    kn = (gain_to_normalized(v.Y @ np.linalg.inv(v.U), band) if gain is None
          else np.asarray(gain, float))
    return BandDesign(band, p[0], p[1], p[2], best.gamma, kn, v, best.certificate,
                      solver.n_solves, time.perf_counter() - t0, best.path)


def design_band(band: BandSpec, iterations: int = 8) -> BandDesign:
    """Min-gamma Theorem 2 design of one band (lambda2, lambda3, kappa searched), certified."""
    t0 = time.perf_counter()
    start, steps = start_points(band)
    return _design(band, band_solver(band), start, steps, iterations, t0, None)


def certify_gain(band: BandSpec, gain_normalized: np.ndarray,
                 start: list[SearchPoint] | None = None, iterations: int = 8) -> BandDesign:
    """Certificate of a given normalized gain on ``band`` (analysis: Y := Kn U; the search point
    searched from ``start``, then from the default grid if that fails)."""
    t0 = time.perf_counter()
    solver = band_solver(band, fixed_gain_scaled=gain_from_normalized(gain_normalized, band))
    pts, steps = start_points(band)
    gain = np.asarray(gain_normalized, float)
    d = _design(band, solver, start or pts, steps, iterations, t0, gain)
    if start and not math.isfinite(d.gamma):
        d = _design(band, solver, pts, steps, iterations, t0, gain)
    return d


def extend_band(d: BandDesign, dln_theta2_range_per_s: tuple[float, float],
                tau_max_s: float = TAU_MAX_S, bisections: int = 6) -> BandDesign:
    """The certificate of the band's gain on the largest delay range [tau_lo, tau_hi*] (tau_hi*
    up to ``tau_max_s``, bisection), the rho range widened to the window tau_hi* + h."""
    b = d.band

    def spec(tau_hi_s: float) -> BandSpec:
        w = tau_hi_s + b.h_s
        lo, hi = dln_theta2_range_per_s
        return replace(b, tau_range_s=(b.tau_range_s[0], tau_hi_s),
                       rho_range=(math.exp(min(lo, 0.0) * w), math.exp(max(hi, 0.0) * w)))

    lo, hi = b.tau_range_s[1], tau_max_s
    best = certify_gain(spec(lo), d.gain_normalized, [d.point])
    if not math.isfinite(best.gamma):
        return d
    top = certify_gain(spec(hi), d.gain_normalized, [best.point])
    if math.isfinite(top.gamma):
        return top
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        m = certify_gain(spec(mid), d.gain_normalized, [best.point])
        if math.isfinite(m.gamma):
            lo, best = mid, m
        else:
            hi = mid
    return best


def rho_margin(d: BandDesign, bisections: int = 6) -> tuple[float, float]:
    """Largest certified [rho_lo / c, rho_hi * c] (c >= 1, bisection on log c) of the band's
    gain: an error of K by a factor inside it keeps the certificate (out-of-box K policy)."""
    b = d.band
    lo_c, hi_c = 1.0, 4.0
    for _ in range(bisections):
        mid = math.sqrt(lo_c * hi_c)
        wide = replace(b, rho_range=(b.rho_range[0] / mid, b.rho_range[1] * mid))
        if math.isfinite(certify_gain(wide, d.gain_normalized, [d.point], iterations=4).gamma):
            lo_c = mid
        else:
            hi_c = mid
    return b.rho_range[0] / lo_c, b.rho_range[1] * lo_c
