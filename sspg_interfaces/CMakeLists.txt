cmake_minimum_required(VERSION 3.8)
project(sspg_interfaces)

# The messages of sspg_ros (field names and units: the .msg files). Built by the same colcon build
# as sspg_ros; with ROS 2 from PyPI wheels, scripts/setup.sh passes
# -DCMAKE_PROJECT_INCLUDE=cmake/wheel_include_fixup.cmake (see that file).

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Transition.msg"
  "msg/Observation.msg"
  "msg/Action.msg"
  "msg/Reasoning.msg"
  "msg/EpisodeEvent.msg"
  "msg/LearnerProgress.msg"
  "srv/Reset.srv"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
