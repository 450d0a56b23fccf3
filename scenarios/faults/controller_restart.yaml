# Fault (process level): the controller process is killed (SIGKILL) at 300 s and started again
# by the harness once the run reaches 320 s. Three-process run only (map-testbed run / faults).
name: fault_controller_restart
description: Controller process killed at 300 s, restarted at 320 s (plus its start-up time).
seed: 18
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
  - {kind: controller_restart, start_s: 300, duration_s: 20}
expect:
  behaviour: >
    Sim time goes on without the controller (the runner waits a wall-clock grace per step, then
    the step proceeds without a command). The pump holds the last rate for 5 s, then its
    watchdog raises a high-priority pump_watchdog alarm and applies the safe rate (20 ml/h).
    The restarted controller re-synchronises from the rate the pump reports: its first command
    equals the delivered rate (controller_resync), so the infusion has no jump, and the loop
    tracks the target again.
  alarms: [pump_watchdog, controller_resync]
  absent_alarms: [intruder_publisher]  # the restarted controller is no intruder
  detect_within_s: 30
  max_resync_jump_ml_per_h: 2
  map_true_min_mmhg: 65
  map_true_max_mmhg: 100
  ros_only: true
