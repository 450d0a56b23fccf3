<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>scenarios</name>
  <version>0.1.0</version>
  <description>Scenarios, lockstep runner (the only /clock publisher), MCAP recording and result folders of the closed-loop MAP control testbed.</description>
  <maintainer email="maintainers@map-testbed.invalid">map-testbed maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>map_interfaces</exec_depend>
  <exec_depend>map_patient_node</exec_depend>
  <exec_depend>lpv_controller_node</exec_depend>
  <exec_depend>scheduling_estimator</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
