cmake_minimum_required(VERSION 3.8)
project(rehab_ilc_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

# The station's interfaces (docs/ros2.md). Their type hashes are computed by rehab-ilc as
# well; tests/ros2.rs checks them against rosidl's generator.
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Trajectory.msg"
  "msg/StationStatus.msg"
  "srv/GetTrajectory.srv"
  "srv/SubmitCycle.srv"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
