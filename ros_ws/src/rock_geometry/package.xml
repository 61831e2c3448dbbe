<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rock_geometry</name>
  <version>0.1.0</version>
  <description>RockAR's ROS-free core: SE(3) and pose maths, the pinhole camera model, the shared file formats (template.json), errors and mesh ray casting; numpy/numba/OpenCV/Embree only.</description>
  <maintainer email="dev@rockar.invalid">RockAR developers</maintainer>
  <license>GPL-2.0-or-later</license>

  <!-- Python libraries: rosdep keys of rosdistro's rosdep/python.yaml; the pip name where it has none (docs/packaging.md) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>embreex</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
