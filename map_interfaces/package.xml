<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>map_interfaces</name>
  <version>0.1.0</version>
  <description>The contract of the closed-loop MAP testbed: node and topic names, shared value types, units, errors, the scenario file format, QoS profiles and one encode/decode pair per topic (standard common_interfaces messages only).</description>
  <maintainer email="maintainers@map-testbed.invalid">map-testbed maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
