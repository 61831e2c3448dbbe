# tf2_msgs for RockAR: the ROS 2 Jazzy interface definitions of ros2/geometry2 (branch jazzy, tf2_msgs/),
# unchanged, built with the rosidl generators of the PyPI ROS 2 Jazzy wheels (scripts/bootstrap.sh,
# docs/tf.md).  Only this file and package.xml are RockAR's own.
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  "action/LookupTransform.action"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

# The wheels' exported <pkg>__rosidl_generator_py targets carry the include directories of the machine
# that built them (/opt/python/cp311-cp311/...), which do not exist here; CMake refuses imported targets
# with missing include paths.  Point every such target at this interpreter's Python and NumPy headers
# instead of editing the installed wheel files (idempotent, nothing outside this build changes).
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_property(_rockar_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _rockar_imported)
  if(_target MATCHES "__rosidl_generator_py$")
    set_target_properties(${_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

ament_package()
