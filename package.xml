<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bayes_cad_ros</name>
  <version>0.1.0</version>
  <description>
    Bayesian CAD modeler (Mekhnacha, Mazer and Bessiere, Advanced Robotics 2001) for ROS 2:
    probabilistic kinematic graphs, Monte Carlo marginals and an annealed genetic algorithm for
    calibration and most-precise inverse kinematics under geometric uncertainty.
  </description>
  <maintainer email="maintainers@users.noreply.bayescadros.example">bayes_cad_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- optional: estimated frames go to /tf_static when tf2_msgs is importable -->
  <exec_depend>tf2_msgs</exec_depend>
  <!-- launch/bayes_cad.launch.xml -->
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <exec_depend>urdfdom_py</exec_depend>
  <!-- mcap, mcap-ros2-support and rosbags (MCAP recording, replay, recovery), numba (fused kernels)
       and dask/distributed (design sweeps) have no rosdep keys: pip install them (they are pinned
       in requirements.lock). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-flake8</test_depend>
  <test_depend>python3-pydocstyle</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
