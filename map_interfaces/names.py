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

#: Every node a bed consists of (the estimator only in estimator runs): a second node with one of
#: these names in a bed's namespace and domain is a second bed (map_interfaces.graph_guard).
BED_NODES = (PATIENT_NODE, CONTROLLER_NODE, RUNNER_NODE, ESTIMATOR_NODE)

#: The control plane: each topic a node steps, records or starts on, and the one node of the bed
#: that publishes it. A publisher of another name in the namespace stops the run (docs/safety.md,
#: "One bed per namespace"), except on ``infusion_rate``, where the pump's intruder policy and
#: the commander token decide. ``/clock`` is not here: namespaced beds in one domain share it.
PUBLISHER_OF = {
    STEP_TOPIC: RUNNER_NODE, COMMAND_TIMEOUT_TOPIC: RUNNER_NODE, RUNNER_INFO_TOPIC: RUNNER_NODE,
    MAP_TOPIC: PATIENT_NODE, SCHEDULING_TOPIC: PATIENT_NODE, TRUTH_TOPIC: PATIENT_NODE,
    PUMP_STATUS_TOPIC: PATIENT_NODE, PATIENT_INFO_TOPIC: PATIENT_NODE,
    ESTIMATE_TOPIC: ESTIMATOR_NODE, ESTIMATOR_INFO_TOPIC: ESTIMATOR_NODE,
    INFUSION_TOPIC: CONTROLLER_NODE, CONTROLLER_STATUS_TOPIC: CONTROLLER_NODE,
    CONTROLLER_INFO_TOPIC: CONTROLLER_NODE,
}
#: Each bed node's latched info topic (the topic a second node of that name is named on).
INFO_TOPIC_OF = {node: topic for topic, node in PUBLISHER_OF.items() if topic.endswith("/info")}


def endpoint_label(node_namespace: str, node_name: str, gid_hex: str) -> str:
    """How a publisher on the graph is named in alarms and errors: ``/ns/name (gid <16 hex>)``.

    DDS delivers a participant's node name after its endpoints: until then it is
    ``(name not yet known)``.
    """
    name = node_name if "UNKNOWN" not in node_name else "(name not yet known)"
    return f"{node_namespace.rstrip('/')}/{name} (gid {gid_hex[:16]})".replace(
        "_NODE_NAMESPACE_UNKNOWN_", "")
