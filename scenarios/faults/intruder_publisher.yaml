# Fault (process level): a fourth participant publishes 120 ml/h on the pump's command topic
# from 300 s to 600 s. Three-process run only (map-testbed run / faults). Discovery of the new
# participant takes wall time, so `map-testbed faults` paces this run at 50x real time
# (scenarios.studies.fault_table.INTRUDER_REAL_TIME_FACTOR) to make "time to detect" meaningful.
name: fault_intruder_publisher
description: Intruder publishing 120 ml/h on infusion_rate from 300 s to 600 s.
seed: 19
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
faults:
  - {kind: intruder_publisher, start_s: 300, duration_s: 300, intruder_rate_ml_per_h: 120}
expect:
  behaviour: >
    The pump sees a second publisher on its command topic (graph check) and commands without the
    announced commander token: it raises a high-priority intruder_publisher alarm and never
    applies them (policy 'ignore'): every delivered rate is the controller's command and the MAP
    keeps tracking. Time to detect is discovery (wall) time, converted to sim time by the run's
    speed.
  alarms: [intruder_publisher]
  delivered_equals_commanded: true
  no_fallback: true
  map_true_min_mmhg: 75
  map_true_max_mmhg: 90
  ros_only: true
