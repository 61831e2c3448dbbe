<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rock_sim</name>
  <version>0.1.0</version>
  <description>RockAR's simulator: synthetic fractured-cliff sites, DFN, survey, camera effects, trajectories, IMU, recorded sessions, and the synthetic scenes the benches share.</description>
  <maintainer email="dev@rockar.invalid">RockAR developers</maintainer>
  <license>GPL-2.0-or-later</license>

  <depend>rock_geometry</depend>
  <depend>rock_msgs_py</depend>
  <depend>rock_susceptibility</depend>
  <depend>rock_tracking</depend>
  <exec_depend>rclpy</exec_depend>
  <!-- Python libraries: rosdep keys of rosdistro's rosdep/python.yaml; the pip name where it has none (docs/packaging.md) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>laspy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>xatlas</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
