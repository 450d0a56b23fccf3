# Fault: the monitor's value freezes (a stuck transducer) for 300 s.
name: fault_frozen_value
description: MAP value frozen from 900 s to 1200 s.
seed: 12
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
  - {kind: frozen_value, start_s: 900, duration_s: 300}
expect:
  behaviour: >
    A noisy live signal is never bit-identical: 30 identical samples while infusing raise a
    high-priority frozen-signal alarm and move to FALLBACK; AUTO returns after the fault.
  alarms: [frozen_signal]
  detect_within_s: 32
  fallback_within_s: 32
  recovers_within_s: 15
  map_true_min_mmhg: 65
  map_true_max_mmhg: 100
