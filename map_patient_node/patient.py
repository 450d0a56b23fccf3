"""Virtual MAP patient: plant (22) with the parameter laws (24a-c) and Table I coefficients.

Pure core (never imports ``rclpy``). Equation numbers refer to the paper (Section III-A):

- (22)   dx/dt = -x/T + (K/T) u(t - tau(t)),  y = x + d_o;  x = MAP - MAP_b [mmHg], u [ml/h].
- (24a)  a_k dK/dt + K = k0 exp(-k1 u(t)),  K(0) = k0.
- (24b)  T = sat[T_min, T_max](T0 + b_T int_0^t u dt)  (u in ml/h, t in s; T0 = 0 is the printed
  law, the default T0 = 150 s keeps T off its lower bound, see DESIGN.md section 3).
- (24c)  a_t2 tau''' + a_t1 tau'' + tau' = b_t1 u' + u  for t >= t_i0, tau = 0 before; i.e. tau is
  the output of (b_t1 s + 1) / (s (a_t2 s^2 + a_t1 s + 1)) driven by u (ml/s by default), then
  tau_true = sat[0, tau_max](delay_scale * tau).

Numerics. Within one :meth:`Patient.advance` the pump rate is constant, so the K law is updated
exactly (exponential), the infused integral exactly (linear) and the tau law exactly (zero-order
hold of its controllable realization, matrix exponential cached per substep length). The plant is
integrated over substeps of at most ``max_substep_s`` (:func:`map_patient_node.plant.plant_substep`):
K and T are interpolated linearly between the exact substep end values; tau is the cubic Hermite
interpolant of its exact end values and slopes (smooth inside a substep, since pump steps only
occur at substep ends), the substep is split where ``t - tau(t)`` turns back (tau' = 1), and the
times where ``t - tau(t)`` crosses pump breakpoints are solved for; between crossings the delayed
input is constant and x is propagated with the exact exponential. With constant parameters this is
exact (~1e-13 mmHg); with the laws on the error against an independent ODE solution is ~1e-6 mmHg
for the default 0.25 s substep, O(max_substep_s^2) (see tests/map_patient_node).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.linalg import expm

from map_interfaces.errors import PatientConfigError, check_number
from map_interfaces.scenario import PatientSpec
from map_interfaces.values import SchedulingParameters
from map_patient_node.coefficients import PatientCoefficients
from map_patient_node.plant import PumpHistory, plant_substep

SECONDS_PER_HOUR = 3600.0

#: Defaults of the patient configuration: the scenario file format is their one source.
_DEFAULT = PatientSpec()


def _set_checked(obj: object, name: str, *, lo: float | None = None, lo_open: bool = False) -> None:
    """Validate field ``name`` of a frozen dataclass and store it as a float."""
    object.__setattr__(obj, name, check_number(name, getattr(obj, name), lo=lo, lo_open=lo_open,
                                               error=PatientConfigError))


@dataclass(frozen=True)
class ConstantParameters:
    """Frozen K, T, tau (parameter laws off), for validation against closed-form responses.

    Parameters
    ----------
    K_mmhg_h_per_ml : sensitivity K [mmHg h/ml], finite.
    T_s : lag T [s], > 0.
    tau_s : transport delay tau [s], >= 0.
    """

    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float

    def __post_init__(self) -> None:
        _set_checked(self, "K_mmhg_h_per_ml")
        _set_checked(self, "T_s", lo=0.0, lo_open=True)
        _set_checked(self, "tau_s", lo=0.0)


@dataclass(frozen=True)
class PatientConfig:
    """Configuration of one virtual patient (DESIGN.md section 3).

    Parameters
    ----------
    coefficients : Table I coefficients of (24a-c); default the Table I midpoints.
    baseline_map_mmhg : MAP_b [mmHg], finite.
    T0_s : offset T0 of the T law [s], >= 0; 0 reproduces the printed law (24b).
    T_min_s, T_max_s : saturation bounds of T [s], 0 < T_min < T_max.
    tau_law_rate_unit : unit of u inside the tau law (24c), "ml_per_s" (default) or "ml_per_h".
    tau_max_s : upper saturation of tau [s] (> 0), or None for no upper bound.
    delay_scale : true delay = delay_scale * tau-law output before saturation, >= 0.
    delay_scale_changes : ``(t_s, delay_scale)`` pairs, times increasing: from the first period
        that starts at or after ``t_s`` the scale is ``delay_scale`` (a delay jump).
    constant_parameters : freeze K, T, tau (laws off) when given.
    noise_intensity_mmhg2_s : intensity of the band-limited white measurement noise
        [mmHg^2 s], >= 0; per sample sigma = sqrt(intensity / sample_period).
    max_substep_s : largest internal integration substep [s], > 0. 0.25 s keeps the error of
        the laws-on integration ~1e-6 mmHg at ~15 us per 1 s step; the tau-law linearisation
        error scales with the square of this value.
    """

    coefficients: PatientCoefficients = field(default_factory=PatientCoefficients.nominal)
    baseline_map_mmhg: float = _DEFAULT.baseline_map_mmhg
    T0_s: float = _DEFAULT.T0_s
    T_min_s: float = _DEFAULT.T_min_s
    T_max_s: float = _DEFAULT.T_max_s
    tau_law_rate_unit: Literal["ml_per_s", "ml_per_h"] = _DEFAULT.tau_law_rate_unit
    tau_max_s: float | None = _DEFAULT.tau_max_s
    delay_scale: float = _DEFAULT.delay_scale
    delay_scale_changes: tuple[tuple[float, float], ...] = ()
    constant_parameters: ConstantParameters | None = None
    noise_intensity_mmhg2_s: float = 0.0
    max_substep_s: float = 0.25

    def __post_init__(self) -> None:
        if not isinstance(self.coefficients, PatientCoefficients):
            raise PatientConfigError(
                f"coefficients={self.coefficients!r}: expected PatientCoefficients")
        _set_checked(self, "baseline_map_mmhg")
        _set_checked(self, "T0_s", lo=0.0)
        _set_checked(self, "T_min_s", lo=0.0, lo_open=True)
        _set_checked(self, "T_max_s", lo=0.0, lo_open=True)
        if not self.T_min_s < self.T_max_s:
            raise PatientConfigError(
                f"T_max_s={self.T_max_s!r}: must be > T_min_s={self.T_min_s!r}")
        if self.tau_law_rate_unit not in ("ml_per_s", "ml_per_h"):
            raise PatientConfigError(
                f"tau_law_rate_unit={self.tau_law_rate_unit!r}: expected 'ml_per_s' or 'ml_per_h'")
        if self.tau_max_s is not None:
            _set_checked(self, "tau_max_s", lo=0.0, lo_open=True)
        _set_checked(self, "delay_scale", lo=0.0)
        last = -math.inf
        for i, (t_s, scale) in enumerate(self.delay_scale_changes):
            check_number(f"delay_scale_changes[{i}].t_s", t_s, lo=0.0, error=PatientConfigError)
            check_number(f"delay_scale_changes[{i}].delay_scale", scale, lo=0.0,
                         error=PatientConfigError)
            if not t_s > last:
                raise PatientConfigError(f"delay_scale_changes[{i}].t_s: must be after "
                                         f"{last!r}, got {t_s!r}")
            last = t_s
        if self.constant_parameters is not None and not isinstance(
                self.constant_parameters, ConstantParameters):
            raise PatientConfigError(f"constant_parameters={self.constant_parameters!r}: "
                                     "expected ConstantParameters or None")
        _set_checked(self, "noise_intensity_mmhg2_s", lo=0.0)
        _set_checked(self, "max_substep_s", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class Measurement:
    """One MAP sample and the true scheduling parameters at ``t_s``.

    ``map_true_mmhg = MAP_b + x + d_o`` is the patient's actual MAP ((22) output ``y`` plus the
    baseline: a hemorrhage really lowers it), ``map_mmhg = map_true_mmhg + noise`` what the monitor
    reads; all pressures in mmHg.
    """

    t_s: float
    map_mmhg: float
    map_true_mmhg: float
    output_disturbance_mmhg: float
    K_mmhg_h_per_ml: float
    T_s: float
    tau_s: float


def _tau_law_zoh(c: PatientCoefficients, h_s: float) -> tuple[float, ...]:
    """Exact zero-order-hold discretisation of the tau law (24c) over ``h_s`` [s].

    Controllable realisation of (b s + 1) / (a2 s^3 + a1 s^2 + s):
    z1' = z2, z2' = z3, z3' = -(z2 + a1 z3) / a2 + u, tau = (z1 + b z2) / a2.

    Returns
    -------
    The 9 entries of Ad (row-major) followed by the 3 entries of Bd.
    """
    a1, a2 = c.a_tau1_s, c.a_tau2_s2
    m = np.zeros((4, 4))
    m[0, 1] = 1.0
    m[1, 2] = 1.0
    m[2, 1] = -1.0 / a2
    m[2, 2] = -a1 / a2
    m[2, 3] = 1.0
    e = expm(m * h_s)
    return tuple(float(v) for v in e[:3, :3].ravel()) + tuple(float(v) for v in e[:3, 3])


class Patient:
    """Virtual patient integrating (22) with the parameter laws (24a-c).

    Parameters
    ----------
    config : patient configuration.
    noise_rng : generator for the measurement noise; required iff the noise intensity is > 0.
    """

    _CACHE_MAX = 64

    def __init__(self, config: PatientConfig, noise_rng: np.random.Generator | None = None):
        if not isinstance(config, PatientConfig):
            raise TypeError(f"config={config!r}: expected PatientConfig")
        if config.noise_intensity_mmhg2_s > 0.0 and noise_rng is None:
            raise ValueError("noise_rng is required when noise_intensity_mmhg2_s > 0")
        self._config = config
        self._rng = noise_rng
        c = config.coefficients
        self._c = c
        self._history = PumpHistory()
        self._t = 0.0
        self._x = 0.0
        self._integral = 0.0  # int_0^t u dt [ml s / h]
        self._z1 = self._z2 = self._z3 = 0.0  # tau-law state (24c), zero before t_i0
        cp = config.constant_parameters
        self._constant = cp is not None
        self._K = c.k0_mmhg_h_per_ml if cp is None else cp.K_mmhg_h_per_ml
        self._tau_input_per_ml_per_h = (
            1.0 / SECONDS_PER_HOUR if config.tau_law_rate_unit == "ml_per_s" else 1.0)
        self._tau_max = math.inf if config.tau_max_s is None else config.tau_max_s
        if cp is not None:
            self._delay_bound = cp.tau_s
        else:
            self._delay_bound = self._tau_max
        self._prune_margin = 1.0 + config.max_substep_s
        self._cache: dict[float, tuple[float, ...]] = {}
        self._scale = self._delay_scale_at(0.0)  # the delay scale in force at self._t

    def _delay_scale_at(self, t_s: float) -> float:
        """Delay scale of the period starting at ``t_s`` (``delay_scale_changes``)."""
        scale = self._config.delay_scale
        for t_change, value in self._config.delay_scale_changes:
            if t_change > t_s + 1e-9:
                break
            scale = value
        return scale

    # --- state ----------------------------------------------------------------------------
    @property
    def config(self) -> PatientConfig:
        """The patient's configuration."""
        return self._config

    @property
    def t_s(self) -> float:
        """Current time [s]."""
        return self._t

    @property
    def x_mmhg(self) -> float:
        """MAP deviation from baseline x = MAP - MAP_b [mmHg], state of (22)."""
        return self._x

    @property
    def infused_volume_ml(self) -> float:
        """Volume infused since t = 0 [ml]."""
        return self._integral / SECONDS_PER_HOUR

    @property
    def rate_ml_per_h(self) -> float:
        """Pump rate held over the last advance [ml/h]."""
        return self._history.last_rate_ml_per_h

    def _T(self, integral: float) -> float:
        """T law (24b) with offset: sat[T_min, T_max](T0 + b_T int u dt) [s]."""
        cfg = self._config
        T = cfg.T0_s + self._c.b_T_h_per_ml * integral
        return cfg.T_min_s if T < cfg.T_min_s else (cfg.T_max_s if T > cfg.T_max_s else T)

    def _tau_law_s(self) -> float:
        """Unsaturated tau-law output of (24c) [s]."""
        return (self._z1 + self._c.b_tau1_s * self._z2) / self._c.a_tau2_s2

    def _tau_and_slope(self, z1: float, z2: float, z3: float) -> tuple[float, float]:
        """True delay [s] and its slope [s/s] from the tau-law state (24c), saturated."""
        c = self._c
        tau = self._scale * (z1 + c.b_tau1_s * z2) / c.a_tau2_s2
        if tau <= 0.0:
            return 0.0, 0.0
        if tau >= self._tau_max:
            return self._tau_max, 0.0
        return tau, self._scale * (z2 + c.b_tau1_s * z3) / c.a_tau2_s2

    def _tau_true(self, tau_law: float) -> float:
        tau = self._scale * tau_law
        return 0.0 if tau < 0.0 else (self._tau_max if tau > self._tau_max else tau)

    def scheduling(self) -> SchedulingParameters:
        """True scheduling parameters rho = [K, T, tau] at the current time."""
        cp = self._config.constant_parameters
        if cp is not None:
            return SchedulingParameters(cp.K_mmhg_h_per_ml, cp.T_s, cp.tau_s)
        return SchedulingParameters(self._K, self._T(self._integral),
                                    self._tau_true(self._tau_law_s()))

    def measure(self, output_disturbance_mmhg: float = 0.0,
                sample_period_s: float = 1.0) -> Measurement:
        """Sample the MAP at the current time (does not advance time).

        Draws exactly one standard normal from ``noise_rng`` iff the noise intensity is > 0.

        Parameters
        ----------
        output_disturbance_mmhg : output disturbance d_o of (22) [mmHg], finite.
        sample_period_s : sample period [s] (> 0), sets sigma = sqrt(intensity / period) [mmHg].
        """
        d_o = float(output_disturbance_mmhg)
        if not math.isfinite(d_o):
            raise ValueError(f"output_disturbance_mmhg={output_disturbance_mmhg!r}: must be finite")
        h = float(sample_period_s)
        if not (math.isfinite(h) and h > 0.0):
            raise ValueError(f"sample_period_s={sample_period_s!r}: must be finite and > 0")
        true_map = self._config.baseline_map_mmhg + self._x + d_o  # (22): y = x + d_o
        noise = 0.0
        intensity = self._config.noise_intensity_mmhg2_s
        if intensity > 0.0:
            assert self._rng is not None
            noise = math.sqrt(intensity / h) * float(self._rng.standard_normal())
        rho = self.scheduling()
        return Measurement(self._t, true_map + noise, true_map, d_o,
                           rho.K_mmhg_h_per_ml, rho.T_s, rho.tau_s)

    def _discretisation(self, h: float) -> tuple[float, ...]:
        d = self._cache.get(h)
        if d is None:
            if len(self._cache) >= self._CACHE_MAX:
                self._cache.clear()
            d = _tau_law_zoh(self._c, h) + (math.exp(-h / self._c.a_k_s),)
            self._cache[h] = d
        return d

    def advance(self, rate_ml_per_h: float, duration_s: float) -> None:
        """Hold the pump at ``rate_ml_per_h`` over [t, t + duration) and integrate to its end.

        Integrates (22) with the laws (24a-c) (or the constant parameters).

        Parameters
        ----------
        rate_ml_per_h : pump rate u [ml/h], finite and >= 0.
        duration_s : interval length [s], finite and >= 0 (0 only records the rate).

        Raises
        ------
        ValueError
            Naming ``rate_ml_per_h`` or ``duration_s`` when invalid.
        """
        u = float(rate_ml_per_h)
        if not (math.isfinite(u) and u >= 0.0):
            raise ValueError(f"rate_ml_per_h={rate_ml_per_h!r}: must be finite and >= 0")
        duration = float(duration_s)
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"duration_s={duration_s!r}: must be finite and >= 0")
        t0 = self._t
        hist = self._history
        hist.append(t0, u)
        if duration == 0.0:
            return
        if self._constant:
            cp = self._config.constant_parameters
            assert cp is not None
            K, T, tau = cp.K_mmhg_h_per_ml, cp.T_s, cp.tau_s
            self._x = plant_substep(hist, t0, duration, tau, tau, K, K, T, T, self._x)
            self._integral += u * duration
        else:
            self._advance_laws(u, t0, duration)
        self._t = t0 + duration
        if self._config.delay_scale_changes:
            self._scale = self._delay_scale_at(self._t)
        if self._delay_bound < math.inf:
            hist.prune(self._t - self._delay_bound - self._prune_margin)

    def _advance_laws(self, u: float, t0: float, duration: float) -> None:
        """Integrate (22) and (24a-c) over ``duration`` [s] at constant rate ``u`` [ml/h]."""
        n = max(1, math.ceil(duration / self._config.max_substep_s - 1e-9))
        h = duration / n
        (a00, a01, a02, a10, a11, a12, a20, a21, a22,
         b0, b1, b2, e_k) = self._discretisation(h)
        c = self._c
        u_tau = u * self._tau_input_per_ml_per_h
        K_inf = c.k0_mmhg_h_per_ml * math.exp(-c.k1_h_per_ml * u)  # (24a) equilibrium
        z1, z2, z3 = self._z1, self._z2, self._z3
        inv_a2, b_tau = 1.0 / c.a_tau2_s2, c.b_tau1_s
        K_a = self._K
        I_a = self._integral
        T_a = self._T(I_a)
        scale, tau_max = self._scale, self._tau_max
        tau_a, dtau_a = self._tau_and_slope(z1, z2, z3)
        x = self._x
        for k in range(n):
            z1, z2, z3 = (a00 * z1 + a01 * z2 + a02 * z3 + b0 * u_tau,
                          a10 * z1 + a11 * z2 + a12 * z3 + b1 * u_tau,
                          a20 * z1 + a21 * z2 + a22 * z3 + b2 * u_tau)
            K_b = K_inf + (K_a - K_inf) * e_k
            I_b = I_a + u * h
            T_b = self._T(I_b)
            # tau-law output and slope (24c): tau = (z1 + b z2)/a2, tau' = (z2 + b z3)/a2
            tau_b = scale * (z1 + b_tau * z2) * inv_a2
            if tau_b <= 0.0:
                tau_b, dtau_b = 0.0, 0.0
            elif tau_b >= tau_max:
                tau_b, dtau_b = tau_max, 0.0
            else:
                dtau_b = scale * (z2 + b_tau * z3) * inv_a2
            x = plant_substep(self._history, t0 + k * h, h, tau_a, tau_b, K_a, K_b, T_a, T_b, x,
                                    dtau_a, dtau_b)
            K_a, I_a, T_a, tau_a, dtau_a = K_b, I_b, T_b, tau_b, dtau_b
        self._x = x
        self._K = K_a
        self._integral = I_a
        self._z1, self._z2, self._z3 = z1, z2, z3

    def snapshot(self) -> dict[str, float]:
        """State for logging and tests (times [s], pressures [mmHg], volumes [ml])."""
        rho = self.scheduling()
        return {
            "t_s": self._t,
            "x_mmhg": self._x,
            "map_without_disturbance_mmhg": self._config.baseline_map_mmhg + self._x,
            "K_mmhg_h_per_ml": rho.K_mmhg_h_per_ml,
            "T_s": rho.T_s,
            "tau_s": rho.tau_s,
            "tau_law_s": self._tau_law_s(),
            "tau_law_z1": self._z1,
            "tau_law_z2": self._z2,
            "tau_law_z3": self._z3,
            "infused_volume_ml": self.infused_volume_ml,
            "rate_ml_per_h": self.rate_ml_per_h,
            "history_breakpoints": float(len(self._history)),
        }
