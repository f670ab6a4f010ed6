<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ocm_perception</name>
  <version>0.1.0</version>
  <description>The only place that builds the Markov model's scene from the world (scene_builder); the perception node does the same from observations.</description>
  <maintainer email="dev@example.com">ocm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ocm_core</exec_depend>
  <!-- perception_node only (the ROS node); the rest of the package is ROS-free -->
  <exec_depend>ocm_interfaces</exec_depend>
  <exec_depend>ocm_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
