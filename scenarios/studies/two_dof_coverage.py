"""Does the ``lpv-2dof`` certificate cover what a run visits? (issue 10, "Done when").

For every sample t_k of a run the rate that reaches the patient was decided at the pump sample
t_j with j = floor((t_k - tau(t_k)) / h) (tau the *true* transport delay); the loop then runs with

* total delay d = t_k - t_j (transport delay plus the ZOH sawtooth),
* drift ratio rho = theta2(t_k) / theta2(t_j), theta2 = K/T (true values),
* theta1 = 1/T(t_k),

and with the gain of the band in use at t_j. The band sequence is replayed from the recorded
delay estimates with the law's own band logic (hysteresis included). A sample is covered when
(d, rho, theta1) lies in that band's shipped certificate
(:class:`lpv_controller_node.two_dof_design.BandCertificate`). K itself is not a coordinate: the
plant-inverse gain scaling leaves K only in rho.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lpv_controller_node.law import ControllerConfig
from lpv_controller_node.model_inverse import clamp_scheduling
from lpv_controller_node.two_dof import LPV2DOF
from scenarios.engine.closed_loop import StepRecord


@dataclass(frozen=True)
class Coverage:
    """Certificate coverage of one run (counts of samples; delays in s)."""

    samples: int
    outside: int
    outside_delay: int            # d outside the band's certified delay range
    outside_rho: int
    outside_theta1: int
    worst_delay_excess_s: float   # max over samples of the distance of d outside its range
    rho_visited: tuple[float, float]
    max_band: int

    @property
    def covered(self) -> bool:
        return self.outside == 0


def band_sequence(tau_estimates_s: Sequence[float], law: LPV2DOF) -> np.ndarray:
    """The band index the law uses at each sample for these delay estimates."""
    s = law.design.scheduling
    out = []
    law.band_index = 0
    for tau in tau_estimates_s:
        law.band_index = law.band_of(clamp_scheduling(tau, s.tau_range_s, s.tau_range_s[1])[0])
        out.append(law.band_index)
    return np.asarray(out, dtype=int)


def run_coverage(records: Sequence[StepRecord], law: LPV2DOF | None = None,
                 sample_period_s: float = 1.0) -> Coverage:
    """Coverage of one run's records by the design of ``law`` (default: the shipped design)."""
    law = law or LPV2DOF(ControllerConfig(sample_period_s=sample_period_s))
    t = np.array([r.t_s for r in records])
    tau = np.array([r.tau_s for r in records])
    th2 = np.array([r.K_mmhg_h_per_ml / r.T_s for r in records])
    theta1 = 1.0 / np.array([r.T_s for r in records])
    bands = band_sequence([r.tau_est_s for r in records], law)
    j = np.floor((t - tau) / sample_period_s + 1e-9).astype(int)
    valid = j >= 0
    k = np.flatnonzero(valid)
    jj = j[valid]
    d = t[k] - t[jj]
    rho = th2[k] / th2[jj]
    n_delay = n_rho = n_theta = 0
    outside = np.zeros(k.size, dtype=bool)
    worst = 0.0
    for i, b in enumerate(law.design.bands):
        m = bands[jj] == i
        if not m.any():
            continue
        c = b.certificate
        if c is None:
            outside[m] = True
            continue
        bad_d = (d[m] < c.d_range_s[0] - 1e-9) | (d[m] > c.d_range_s[1] + 1e-9)
        bad_r = (rho[m] < c.rho_range[0]) | (rho[m] > c.rho_range[1])
        th = theta1[k][m]
        bad_t = (th < c.theta1_range_per_s[0] - 1e-12) | (th > c.theta1_range_per_s[1] + 1e-12)
        n_delay, n_rho, n_theta = (n_delay + int(bad_d.sum()), n_rho + int(bad_r.sum()),
                                   n_theta + int(bad_t.sum()))
        outside[np.flatnonzero(m)[bad_d | bad_r | bad_t]] = True
        worst = max(worst, float(np.max(np.maximum(d[m] - c.d_range_s[1],
                                                   c.d_range_s[0] - d[m]))))
    return Coverage(int(k.size), int(outside.sum()), n_delay, n_rho, n_theta, max(worst, 0.0),
                    (float(rho.min()), float(rho.max())) if rho.size else (1.0, 1.0),
                    int(bands.max()) if bands.size else 0)
