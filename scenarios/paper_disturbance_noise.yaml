# Paper case 2 (Figs. 4 and 5): tracking under output disturbances and measurement noise.
# Disturbance shapes and sizes are project defaults (the paper shows a profile without numbers):
# a hemorrhage (sustained fall), a lactated-Ringer fluid bolus (transient rise) and a sodium
# nitroprusside vasodilator dose (transient fall). Noise intensity 1e-3 as in the paper, i.e.
# sigma = sqrt(1e-3 / control period) mmHg.
schema_version: 1
name: paper_disturbance_noise
description: >
  Tracking of a 85 mmHg target under a hemorrhage (-10 mmHg ramp from 15 min), a fluid bolus
  (+6 mmHg pulse from 30 min), a vasodilator (-8 mmHg from 45 min) and white measurement noise of
  intensity 1e-3 mmHg^2 s.
duration_s: 3600
control_period_s: 1.0
seed: 2
patient:
  kind: fixed
reference:
  - {t_s: 0, map_mmhg: 70}
  - {t_s: 120, map_mmhg: 85}
disturbances:
  - {label: hemorrhage, shape: ramp, start_s: 900, amplitude_mmhg: -10, rise_s: 300}
  - {label: fluid bolus (LR), shape: pulse, start_s: 1800, amplitude_mmhg: 6, rise_s: 120, hold_s: 300, fall_s: 600}
  - {label: vasodilator (SNP), shape: exponential, start_s: 2700, amplitude_mmhg: -8, rise_s: 60, hold_s: 300, fall_s: 300}
noise:
  intensity_mmhg2_s: 1.0e-3
controllers: [lpv, pi]
