"""The contract every process and package of the testbed shares, and that depends on nothing above it.

Like a ROS ``*_interfaces`` / ``nav2_msgs`` package: node and topic names, the shared value types,
units, the one error hierarchy, the scenario file format every node reads, and (in
:mod:`map_interfaces.wire`, the only module here that imports ``rclpy``) the QoS profiles and one
encode/decode pair per topic. docs/architecture.md shows who imports whom.
"""
