# Fault (process level): as intruder_publisher, with the pump's intruder policy 'stop': while a
# foreign commander is on the graph the pump stops the infusion.
name: fault_intruder_stop
description: Intruder on infusion_rate from 300 s to 600 s; pump policy intruder_action stop.
seed: 21
schema_version: 1
duration_s: 900
control_period_s: 1.0
patient:
  kind: fixed
reference:
  - {t_s: 0, map_mmhg: 70}
  - {t_s: 120, map_mmhg: 85}
noise:
  intensity_mmhg2_s: 0.05
controllers: [pi, lpv]
pump:
  intruder_action: stop
faults:
  - {kind: intruder_publisher, start_s: 300, duration_s: 300, intruder_rate_ml_per_h: 120}
expect:
  behaviour: >
    The pump detects the second commander (graph check) and raises a high-priority
    intruder_publisher alarm. Under 'stop' it then delivers nothing until the intruder is gone,
    whatever the controller or the intruder sends; the intruder's 120 ml/h is never delivered.
    The MAP falls towards the baseline (70 mmHg) and the loop tracks again once the intruder
    leaves. The controller is not told that the pump refuses its commands, so its integrator
    winds up while the infusion is stopped and the MAP overshoots the target after the release
    (measured: about 95 mmHg with the LPV, 87 mmHg with the PI); the bound below allows that.
  alarms: [intruder_publisher]
  detect_within_s: 60
  delivered_after_detect_ml_per_h: 0
  map_true_min_mmhg: 65
  map_true_max_mmhg: 100
  ros_only: true
