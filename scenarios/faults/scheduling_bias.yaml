# Fault: the scheduling estimator is wrong: K x 0.3 and tau 30 s short, from 900 s on.
name: fault_scheduling_bias
description: Scheduling estimate biased (K x 0.3, tau - 30 s) from 900 s.
seed: 17
schema_version: 1
duration_s: 1800
control_period_s: 1.0
patient:
  kind: fixed
reference:
  - {t_s: 0, map_mmhg: 70}
  - {t_s: 120, map_mmhg: 85}
noise:
  intensity_mmhg2_s: 0.05
controllers: [lpv]
faults:
  - {kind: scheduling_bias, start_s: 900, K_scale: 0.3, tau_bias_s: -30}
expect:
  behaviour: >
    A K estimate below the design box is clamped to the box and flagged with an alarm; the loop
    stays stable and keeps tracking.
  alarms: [scheduling_out_of_box]
  no_fallback: true
  map_true_min_mmhg: 75
  map_true_max_mmhg: 95
