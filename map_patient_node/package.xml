<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>map_patient_node</name>
  <version>0.1.0</version>
  <description>Virtual patient for closed-loop MAP control: pure model (Table I, laws 24a-c, plant 22) and a thin rclpy node publishing MAP (sensor_msgs/FluidPressure, Pa), scheduling and ground truth.</description>
  <maintainer email="maintainers@map-testbed.invalid">map-testbed maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>map_interfaces</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
