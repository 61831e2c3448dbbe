<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rockar_tools</name>
  <version>0.1.0</version>
  <description>RockAR's tools: the rockar command line, benches, evaluations, the demo, the session report, overlay video and the test runner.</description>
  <maintainer email="dev@rockar.invalid">RockAR developers</maintainer>
  <license>GPL-2.0-or-later</license>

  <depend>rock_geometry</depend>
  <depend>rock_msgs_py</depend>
  <depend>rock_susceptibility</depend>
  <depend>rock_tracking</depend>
  <depend>rock_sim</depend>
  <exec_depend>rclpy</exec_depend>
  <!-- Python libraries: rosdep keys of rosdistro's rosdep/python.yaml; the pip name where it has none (docs/packaging.md) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-aiohttp</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-imageio</exec_depend>
  <exec_depend>playwright</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>laspy</exec_depend>
  <exec_depend>distributed</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
