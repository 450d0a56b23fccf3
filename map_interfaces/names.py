"""Node and topic names (relative, so that a namespace ``-r __ns:=/bed2`` makes a bed).

The topic table of docs/ros.md and README has its one source here and in
:mod:`map_interfaces.wire` (types, QoS, message layout).
"""

from __future__ import annotations

PATIENT_NODE = "map_patient_node"
CONTROLLER_NODE = "lpv_controller_node"
RUNNER_NODE = "scenario_runner_node"
FAULT_AGENT_NODE = "fault_agent"
#: The fourth process, started only when a scenario schedules on the estimator.
ESTIMATOR_NODE = "scheduling_estimator_node"
NODES = (PATIENT_NODE, CONTROLLER_NODE, RUNNER_NODE)

CLOCK_TOPIC = "/clock"
STEP_TOPIC = "scenario/step"
MAP_TOPIC = "map"
SCHEDULING_TOPIC = "scheduling"
ESTIMATE_TOPIC = "scheduling/estimate"
TRUTH_TOPIC = "patient/truth"
INFUSION_TOPIC = "infusion_rate"
CONTROLLER_STATUS_TOPIC = "controller/status"
CONTROLLER_MODE_TOPIC = "controller/mode"
OPERATOR_TOPIC = "controller/operator"
PUMP_STATUS_TOPIC = "pump/status"
ALARMS_TOPIC = "alarms"
COMMAND_TIMEOUT_TOPIC = "scenario/command_timeout"
PATIENT_INFO_TOPIC = "patient/info"
CONTROLLER_INFO_TOPIC = "controller/info"
RUNNER_INFO_TOPIC = "runner/info"
ESTIMATOR_INFO_TOPIC = "estimator/info"
