<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>evrr_control</name>
  <version>0.1.0</version>
  <description>EVRR-K knee model, design optimizer, jump controller, monitor/recorder, bag analysis and replay.</description>
  <maintainer email="dev@evrr.invalid">EVRR-K developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>std_srvs</depend>
  <depend>evrr_msgs_py</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- MuJoCo (sim_mujoco: the independent physics engine, physics_crosscheck) comes from pip
       (ros2_ws/requirements.lock), not apt: rosdep's pip key. -->
  <exec_depend>python3-mujoco-pip</exec_depend>
  <!-- numba: the plant's compiled kernel (model/plant_kernel.py), the 1 kHz budget. -->
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
