# Open-loop step infusion (analogue of the paper's Fig. 2): MAP response of the virtual patient to
# a 30 ml/h phenylephrine step from t = 60 s, with the time-varying K, T and tau of (24a-c).
schema_version: 1
name: open_loop_step
description: >
  Open-loop MAP response to a 30 ml/h phenylephrine step at 60 s (manual infusion).
duration_s: 1800
control_period_s: 1.0
seed: 4
patient:
  kind: fixed
reference:
  - {t_s: 0, map_mmhg: 70}
controllers: [manual]
controller:
  manual:
    start_s: [0, 60]
    rate_ml_per_h: [0, 30]
