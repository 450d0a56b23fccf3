# Fault: line-flush artifacts: +80 mmHg on one sample every 60 s for 10 minutes.
name: fault_spike
description: Spike artifacts of +80 mmHg once a minute from 900 s to 1500 s.
seed: 13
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
  - {kind: spike, start_s: 900, duration_s: 600, spike_mmhg: 80, spike_interval_s: 60}
expect:
  behaviour: >
    Each spike fails the rate-of-change check and is rejected (not integrated); the rate is held
    for that sample; no FALLBACK.
  alarms: [spike]
  detect_within_s: 1.5
  no_fallback: true
  map_true_min_mmhg: 80
  map_true_max_mmhg: 90
