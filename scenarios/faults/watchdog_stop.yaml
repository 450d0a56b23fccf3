# Fault (process level): the controller is killed at 300 s and restarted at 320 s, with the pump's
# watchdog action 'stop': once the watchdog fires, the pump stops the infusion.
name: fault_watchdog_stop
description: Controller killed at 300 s, restarted at 320 s; pump watchdog_action stop.
seed: 23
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
  watchdog_action: stop
faults:
  - {kind: controller_restart, start_s: 300, duration_s: 20}
expect:
  behaviour: >
    Without commands the pump holds the last rate; after 5 s of silence its watchdog raises the
    high-priority pump_watchdog alarm and, under 'stop', delivers nothing until the restarted
    controller commands again; the controller re-synchronises from the rate the pump reports
    (0 ml/h, controller_resync, no jump) and brings the MAP back.
  alarms: [pump_watchdog, controller_resync]
  absent_alarms: [intruder_publisher]  # the restarted controller is no intruder
  detect_within_s: 30
  delivered_after_detect_ml_per_h: 0
  max_resync_jump_ml_per_h: 2
  map_true_min_mmhg: 65
  map_true_max_mmhg: 95
  ros_only: true
