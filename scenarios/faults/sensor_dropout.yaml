# Fault: the MAP monitor stops delivering samples for 120 s (it keeps re-sending its last one).
name: fault_sensor_dropout
description: MAP monitor drop-out from 900 s to 1020 s.
seed: 11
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
  - {kind: sensor_dropout, start_s: 900, duration_s: 120}
expect:
  behaviour: >
    Hold the last rate while the data is fresh, FALLBACK with a high-priority stale alarm once the
    last valid sample is older than 5 s, hold capped at 60 ml/h for 120 s then the safe rate, and
    return to AUTO bumplessly after 10 valid samples.
  alarms: [stale_measurement]
  detect_within_s: 7
  fallback_within_s: 7
  recovers_within_s: 15
  map_true_min_mmhg: 65
  map_true_max_mmhg: 100
