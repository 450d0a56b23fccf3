# Fault: the infusion line is occluded for 5 minutes (commanded rate not delivered).
name: fault_pump_occlusion
description: Pump occlusion (nothing delivered) from 900 s to 1200 s.
seed: 16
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
controllers: [lpv, pi]
faults:
  - {kind: pump_occlusion, start_s: 900, duration_s: 300, delivered_fraction: 0.0}
expect:
  behaviour: >
    MAP falls while nothing is delivered; the command rises to the pump limit and anti-windup
    stops the integrator there, so after the occlusion clears the MAP returns without a large
    overshoot. (Pump-side occlusion alarms belong to the pump node.)
  no_fallback: true
  map_true_min_mmhg: 65
  map_true_max_mmhg: 95
