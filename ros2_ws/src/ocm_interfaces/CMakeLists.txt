cmake_minimum_required(VERSION 3.8)
project(ocm_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ObjectState.msg"
  "msg/SceneState.msg"
  "msg/ObjectDetections.msg"
  "msg/ArmState.msg"
  "srv/RunSkill.srv"
  "srv/ComputeReward.srv"
  "srv/SetTask.srv"
  "srv/ResetWorld.srv"
  "srv/SetSuction.srv"
  "action/ExecuteSkill.action"
  "action/FollowJointTrajectory.action"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
