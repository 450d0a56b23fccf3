# Paper case 1 (Fig. 3): MAP reference tracking, no disturbance, no noise.
# The paper gives no reference values: this step profile is a project default.
schema_version: 1
name: paper_tracking
description: >
  Tracking of MAP reference steps (70 -> 80 -> 90 -> 85 mmHg) by a hypotensive virtual patient
  (Table I midpoint coefficients), without output disturbance or measurement noise.
duration_s: 3600
control_period_s: 1.0
seed: 1
patient:
  kind: fixed          # Table I midpoints (map_interfaces.scenario.CoefficientsSpec defaults)
reference:
  - {t_s: 0, map_mmhg: 70}
  - {t_s: 120, map_mmhg: 80}
  - {t_s: 1500, map_mmhg: 90}
  - {t_s: 2700, map_mmhg: 85}
controllers: [lpv, pi]
