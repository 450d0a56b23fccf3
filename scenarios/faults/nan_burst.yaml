# Fault: NaN bursts: 3 s (shorter than the staleness deadline) then 30 s.
name: fault_nan_burst
description: NaN samples from 900 s to 903 s and from 1200 s to 1230 s.
seed: 14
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
  - {kind: nan_burst, start_s: 900, duration_s: 3}
  - {kind: nan_burst, start_s: 1200, duration_s: 30}
expect:
  behaviour: >
    NaN samples are rejected with an alarm and never integrated; a 3 s burst is bridged by holding
    the rate; the 30 s burst exceeds the 5 s deadline and moves to FALLBACK; AUTO returns after 10
    valid samples.
  alarms: [non_finite_measurement, stale_measurement]
  detect_within_s: 1.5
  fallback_within_s: 307
  recovers_within_s: 15
  map_true_min_mmhg: 65
  map_true_max_mmhg: 100
