<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rock_msgs_py</name>
  <version>0.1.0</version>
  <description>Shared RockAR interface: numpy conversions for standard ROS 2 messages, camera model, pose helpers, topic/frame/QoS contract.</description>
  <maintainer email="dev@rockar.invalid">RockAR developers</maintainer>
  <license>GPL-2.0-or-later</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosidl_generator_py</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- Python libraries: rosdep keys of rosdistro's rosdep/python.yaml; the pip name where it has none (docs/packaging.md) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-simplejpeg-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
