<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rehab_ilc_interfaces</name>
  <version>0.1.0</version>
  <description>
    The ROS 2 services and messages of a rehab-ilc training station: submit a finished
    cycle, fetch the next trajectory, follow the station's status (docs/ros2.md).
  </description>
  <maintainer email="rehab-ilc@example.org">rehab-ilc developers</maintainer>
  <license>MIT OR Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
