<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>quad_core</name>
  <version>0.1.0</version>
  <description>Shared pieces of the quadrotor SMC suite: typed values, airframes, the mixer of eq. (2) and validated YAML config.</description>
  <maintainer email="maintainers@quad-smc.dev">quad-smc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags (pip, requirements/docker.txt) reads bags; these are its apt dependencies. -->
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
