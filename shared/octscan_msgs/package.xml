<?xml version="1.0"?>
<package format="3">
  <name>octscan_msgs</name>
  <version>1.0.0</version>
  <description>Messages of the octscan robot-bridge protocol v1 (see ../PROTOCOL.md).</description>
  <maintainer email="octscan@example.invalid">octscan developers</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
