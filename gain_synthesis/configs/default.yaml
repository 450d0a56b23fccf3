# Default Theorem 2 synthesis (DESIGN.md section 4). Units in the names; time in seconds.
box:
  K_mmhg_h_per_ml: [0.2, 0.8]
  T_s: [100.0, 400.0]
  tau_s: [0.0, 70.0]
grid_points: {K: 5, T: 5, tau: 1}     # design grid; tau: 1 because (21) does not depend on tau
tau_dependence: false                 # decision variables depend on tau (adds nothing, see docs)
rate_bounds:
  K_mmhg_h_per_ml_per_s: 2.0e-4
  T_s_per_s: 0.06
  tau_s_per_s: 0.5                    # nu_tau in (8); F(0.5) = 1
tau_n_s: 35.0
mu_s: 35.0
nu_tau: 0.5                           # null: delay rate unknown (F = 7/4)
weights: {phi: 0.5, psi: 1.0}
actuator_filter: {Lambda_per_s: 50.0, Omega_per_s: 50.0}
xe_time_unit_s: 1.0                   # x_e in mmHg s (the gain-file convention); 60: mmHg min
variant: paper                        # variant written to the output file: paper | rigorous
report_variants: [paper, rigorous]    # variants synthesized and reported
lambda_search:
  lambda2_s: [12.0, 800.0]            # log-spaced coarse axis [s]; below ~15 s nothing is
                                      # feasible (needs |lambda3| < lambda2 / tau_n)
  lambda3: [-0.6, 0.6]
  coarse_points: [5, 5]               # (lambda2, lambda3)
  refine_iterations: 4                # pattern-search steps around the best coarse point
                                      # (already-evaluated points are reused, not re-solved)
  search_grid_points: 3               # design-grid points per parameter used during the search
  include_paper_point: true           # also evaluate (10.45, -0.55)
  workers: 2
solver:
  name: CLARABEL                      # CLARABEL | SCS | MOSEK
  margin: 1.0e-7                      # strictness margin of every LMI (scaled units)
scaling:
  time_scale_s: 350.0
  state_scale: [0.01, 1.0, 1.0]       # x = D x_s
  gamma2_scale: 1.0e4
implementation:
  reduce_filter_gain: true            # ship the quasi-static k_u = 0 equivalent (see docs)
  sample_period_s: 1.0
verification:
  delays_s: [0.0, 17.5, 35.0, 52.5, 70.0]
  fine_grid_points: 9                 # per parameter, for the fine-grid re-check
  chebyshev_nodes: 40
  n_freq: 400
whole_box:                            # polytopic form (synthesize --form polytopic)
  theta_region: trapezoid             # exact image of the (K, T) box in (1/T, K/T) | rectangle
  interior_points: 2000               # random admissible (K, T, K', T') re-checked
