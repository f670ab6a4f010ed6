<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ocm_bringup</name>
  <version>0.1.0</version>
  <description>Launch-free graph runner, client helpers and the ocm command line (run nodes, call services, send action goals).</description>
  <maintainer email="dev@example.com">ocm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ocm_interfaces</exec_depend>
  <exec_depend>ocm_core</exec_depend>
  <exec_depend>ocm_ros</exec_depend>
  <exec_depend>ocm_sim</exec_depend>
  <exec_depend>ocm_perception</exec_depend>
  <exec_depend>ocm_skills</exec_depend>
  <exec_depend>ocm_learner</exec_depend>
  <exec_depend>ocm_experiment</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
