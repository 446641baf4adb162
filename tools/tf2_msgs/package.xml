<?xml version="1.0"?>
<package format="3">
  <!-- The one message of tf2_msgs that bayes_cad_node publishes (/tf_static), built from the same
       definition as ROS 2 Jazzy's tf2_msgs/msg/TFMessage (so the type and its hash are the same on the
       wire). PyPI has no tf2_msgs wheel: ./dev.sh builds this into the venv so the TF path is tested.
       On an apt ROS install the real tf2_msgs is used and this directory is not built. -->
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/msg/TFMessage only, for test environments built from PyPI wheels</description>
  <maintainer email="maintainers@users.noreply.bayescadros.example">bayes_cad_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
