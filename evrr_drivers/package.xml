<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>evrr_drivers</name>
  <version>0.1.0</version>
  <description>EVRR-K Elmo/CiA 402 drive layer (sim and CANopen backends), the 1 kHz driver node, the launcher and the jump command.</description>
  <maintainer email="dev@evrr.invalid">EVRR-K developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>std_srvs</depend>
  <depend>lifecycle_msgs</depend>
  <depend>evrr_msgs_py</depend>
  <depend>evrr_control</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-canopen</exec_depend>
  <!-- pysoem (SOEM) has no Debian package: rosdep's pip key -->
  <exec_depend>python3-pysoem-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
