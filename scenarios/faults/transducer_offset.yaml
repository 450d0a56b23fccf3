# Fault: the transducer reads 10 mmHg high (wrong height) from 900 s on.
name: fault_transducer_offset
description: +10 mmHg transducer offset from 900 s.
seed: 15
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
  - {kind: transducer_offset, start_s: 900, offset_mmhg: 10}
expect:
  behaviour: >
    The onset is a 10 mmHg jump: it fails the rate-of-change check for 3 samples (spike alarm) and
    is then accepted as a new level. From then on a constant offset is plausible to every
    single-sensor check: the controller tracks the biased reading, so the true MAP settles about
    10 mmHg below the target. Documented limitation: only a second sensor or re-zeroing catches it.
  alarms: [spike]
  no_fallback: true
  map_true_min_mmhg: 70
  map_true_max_mmhg: 90
