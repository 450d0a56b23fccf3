"""The prose of docs/estimation.md that explains the estimator (no measured numbers: those come
from the study; the settings are read from ``EstimatorConfig`` by the report)."""

from __future__ import annotations

DESIGN = """\
## What the estimator sees and what it returns

A bedside system sees the measured MAP and what the pump delivered; the paper assumes K, T and tau
measured. The estimator (`scheduling_estimator`) takes, once per control period h, the
MAP sample the monitor delivers at t_k (after any sensor fault, with its acquisition stamp) and
the rate the pump delivered over [t_{k-1}, t_k). It returns K, T, tau projected onto the
controller's box (flagged when projected), their standard deviations, the K-T covariance, the
estimated output disturbance, whether the sample was used and why not, the excitation and the
disturbance-mode probability (`map_interfaces.values.SchedulingEstimate`).

## Model (E1)

With the rate r_i held on [t_i, t_i + h) and K, T, tau frozen over a period, plant (22)
discretises exactly, up to O(h/T) in the fractional-delay weights:

    x_k = (1 - alpha) x_{k-1} + beta ubar_k(tau)        alpha = 1 - exp(-h/T),  beta = K alpha
    ubar_k(tau) = f r_{k-2-n} + (1 - f) r_{k-1-n}         tau = (n + f) h
    d_k = d_{k-1} + v_k                                   output disturbance (random walk)
    y_k - MAP_b = x_k + d_k + n_k                         measured MAP, noise n

- **Output error, not equation error.** An ARX regression on the noisy MAP is biased in closed
  loop: the rate depends on past noise, so the regressor correlates with the equation error.
  Here the filtered drug effect x, not the noisy MAP, multiplies alpha.
- **An EKF on (alpha, beta), not a cubature filter on (K, T).** (alpha, beta) enter (E1) almost
  linearly; K = beta / alpha and T = -h / ln(1 - alpha) follow by the delta method.

## Per-hypothesis filter and the delay bank

- Each delay hypothesis tau_j runs an extended Kalman filter on z = (x, d, alpha, beta). The
  Jacobian is F = I + e_x g^T with g = (-alpha, 0, -x, ubar), so the covariance prediction is a
  rank-2 update; the measurement is H = (1, 1, 0, 0).
- The delay is **not a random walk**: the posterior over the grid follows a Markov chain whose
  upward moves are driven by the drug delivered (law (24c): the delay is 0 before the infusion and
  grows with it), with a small symmetric diffusion while infusing and a small jump probability to
  any delay (so a jump of the true delay stays reachable).
- **IMM mixing.** Each hypothesis' filter is mixed along the same flows, in second moments
  (A = P + z z^T mixes linearly): a hypothesis the delay drifts into inherits the state of the one
  it comes from, and unlikely hypotheses stay at sane parameters instead of keeping stale, vague
  states that win the likelihood at the first surprise.
- The bank weights are multiplied by each hypothesis' innovation likelihood; tau is the bank mean
  and its variance the bank variance plus the grid quantisation step^2 / 12.
- Mean drifts of K and T come from laws (24a, b) at Table I midpoints: K relaxes to
  k0 exp(-k1 u) with lag a_k (so the filter estimates k0 in effect) and T rises with the volume
  infused; each drift adds variance in proportion to its size.
- The output is the bank mean of (K, T, d) with the delta-method covariance at the bank mean plus
  the spread between hypotheses.

## The traps and how each is handled

- **No excitation** (before the infusion, at a steady state, with the pump saturated): the
  random walks of K and T scale with an excitation measure (EWMA of the rate changes) on top of
  the law drifts, and every variance is capped at its prior, so the covariance neither collapses
  nor wanders. Before the infusion x = 0 exactly and only d is learnt; at a steady state K stays
  anchored by the static gain.
- **The delay is not a random walk**: the drug-driven Markov chain on the grid with IMM mixing
  (above).
- **Output disturbances** (hemorrhage, fluids, a vasodilator): a random-walk d alone fails, since
  a slow fall of MAP is explained equally well by K falling, by a long delay or by d falling. A
  two-mode posterior (quiet / disturbance) runs on the most probable hypothesis' innovation; in
  the disturbance mode d gets a fast random walk and a d-only (Schmidt) update while the
  drug-effect model and the delay posterior are frozen. The mode cannot switch on within a window
  after the rate moved: a surprise then is a model error to learn from (typically a wrong delay).
- **Measurement noise of unknown level**: estimated model-free from the second differences of
  the MAP (var(y_k - 2 y_{k-1} + y_{k-2}) = 6 sigma^2), clipped and floored. An
  innovation-based estimate collapses: a too-small R makes the filter follow the noise, which
  shrinks the innovations, which shrinks R.
- **Artefacts**: no measurement update (the prediction runs on) for non-finite, implausible,
  stale (stamp not newer: a dropout re-sends the old sample), frozen (bit-identical repeats once
  infusing) and gated samples (innovation above both a number of sd and of mmHg). A level that
  survives the gate is a step of the output (a transducer offset): d's variance is re-opened and
  d absorbs it.
- **The true delay lies between grid points**: the quantisation of a delayed rate change enters
  the process noise of x.
- **The certificate box**: estimates are projected onto the controller's box for scheduling and
  flagged; inside the filter the parameters are projected onto wider physical limits, so the box
  edge biases nothing.

## Assumptions and caveats

- **The drift priors use the simulator's own parameter laws (24a-c) at the Table I midpoints.**
  This is knowledge of the simulator's structure, not of any patient; a real patient's laws are
  not validated. The section "Without the drift priors" gives the accuracy measured on the tuning
  seed with an estimator that does not use them.
- Tuned on cohort seed 3000 only (its first 6-30 patients); seeds 3001 and 3002 were never used
  for tuning, and no setting was changed after seeing them.
- The baseline MAP_b is known (measured before the infusion), and the pump reports the rate it
  delivered: a pump that reported the commanded rate during an occlusion would make K read low by
  the delivered fraction.
- With `scheduling.source: estimator` the scenario's `estimation` error and `scheduling_bias`
  faults still act on the patient's `scheduling` topic, which the controller then does not use.
- The same inputs give the same bits (one compiled kernel, no fastmath), so the four-process run
  equals the in-process run exactly while every MAP sample crosses the wire exactly (64 to
  122.9 mmHg, `map_interfaces.wire.mmhg_to_pa_exact`). Outside that band a sample may arrive one
  ulp off, and at its noise floor the bank's likelihood is steep enough to carry such a
  difference into the last digits of the estimates.

## Where it runs

- Scenario: `scheduling: {source: oracle | estimator, estimator: {<EstimatorConfig field>: value}}`
  (`map_interfaces.scenario.SchedulingSpec`; the oracle is the default and today's behaviour).
  `map-testbed simulate|run ... --scheduling estimator` overrides the source.
- In-process: `scenarios.engine.closed_loop.step` calls the estimator between `observe` and
  `control`, with the delivered sample and the previous row's delivered rate.
- ROS 2: a fourth process, `scheduling_estimator_node`, subscribes to `map` and `pump/status`
  only and publishes `scheduling/estimate` stamped t_k; the controller waits for it before
  computing step k (docs/ros.md).
- Results: `timeseries.csv` appends `K_sd_mmhg_h_per_ml`, `T_sd_s`, `tau_sd_s`,
  `scheduling_source`; `metrics.json` gets an `estimation` block; `estimation.png` shows the
  estimates against the truth with +-2 sd bands; `recording.mcap` records `scheduling/estimate`.
- The per-period kernel is compiled by numba (`cache=True`: a process loads the machine code
  from `__pycache__` or numba's user cache instead of compiling again).
"""
