# Fault (process level): as intruder_publisher, with the pump's intruder policy 'safe_rate': while
# a foreign commander is on the graph the pump delivers its safe rate whatever it is sent.
name: fault_intruder_safe_rate
description: Intruder on infusion_rate from 300 s to 600 s; pump policy intruder_action safe_rate.
seed: 20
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
  intruder_action: safe_rate
faults:
  - {kind: intruder_publisher, start_s: 300, duration_s: 300, intruder_rate_ml_per_h: 120}
expect:
  behaviour: >
    The pump detects the second commander (graph check) and raises a high-priority
    intruder_publisher alarm. Under 'safe_rate' it then delivers its safe rate (20 ml/h) until
    the intruder is gone, whatever the controller or the intruder sends; the intruder's 120 ml/h
    is never delivered. The MAP sags towards the level 20 ml/h sustains and the loop tracks again
    once the intruder leaves.
  alarms: [intruder_publisher]
  detect_within_s: 60
  delivered_after_detect_ml_per_h: 20
  map_true_min_mmhg: 70
  map_true_max_mmhg: 90
  ros_only: true
