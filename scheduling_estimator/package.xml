<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>scheduling_estimator</name>
  <version>0.1.0</version>
  <description>Online estimator of the scheduling parameters (K, T, tau) from the measured MAP and the delivered infusion rate: a pure core (delay bank of extended Kalman filters, numba kernel) and a thin rclpy node publishing scheduling/estimate.</description>
  <maintainer email="maintainers@map-testbed.invalid">map-testbed maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>map_interfaces</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
