# A test of the scheduling estimator, not a paper case: paper_tracking's reference steps with the
# patient's transport delay doubled at 2400 s (delay scale 1 -> 2 from the first control period
# that starts at or after t_s), the controller scheduled on the estimator. The loop is steady
# before the 85 mmHg step at 2700 s, so the jump shows only in small rate corrections until then.
# The estimation study (map-testbed estimation) also runs the reverse jump (2 -> 1).
schema_version: 1
name: delay_jump
description: >
  Reference steps (70 -> 80 -> 90 -> 85 mmHg) without disturbance or noise; the true delay doubles
  at 2400 s; the controller is scheduled on the scheduling estimator (MAP and delivered rate only).
duration_s: 3600
control_period_s: 1.0
seed: 1
patient:
  kind: fixed
  delay_scale: 1.0
  delay_scale_changes:
    - {t_s: 2400, delay_scale: 2.0}
reference:
  - {t_s: 0, map_mmhg: 70}
  - {t_s: 120, map_mmhg: 80}
  - {t_s: 1500, map_mmhg: 90}
  - {t_s: 2700, map_mmhg: 85}
scheduling:
  source: estimator
controllers: [lpv, pi]
