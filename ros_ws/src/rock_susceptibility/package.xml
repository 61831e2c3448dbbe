<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rock_susceptibility</name>
  <version>0.1.0</version>
  <description>Offline rock slope analysis: discontinuities, kinematic rockfall susceptibility, tracking template; the map server node.</description>
  <maintainer email="dev@rockar.invalid">RockAR developers</maintainer>
  <license>GPL-2.0-or-later</license>

  <depend>rock_msgs_py</depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- Python libraries: rosdep keys of rosdistro's rosdep/python.yaml; the pip name where it has none (docs/packaging.md) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>mplstereonet</exec_depend>
  <exec_depend>laspy</exec_depend>
  <exec_depend>lazrs</exec_depend>
  <exec_depend>dask</exec_depend>
  <exec_depend>distributed</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
