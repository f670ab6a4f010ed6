<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ocm_learner</name>
  <version>0.1.0</version>
  <description>Learner of ocm: one gymnasium env (ManipulationEnv) over any skill backend, the batched vector env, PPO (MAPPO: PPO with the factored actor), A3C, training, evaluation and rollouts, and its reward and learner nodes.</description>
  <maintainer email="dev@example.com">ocm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ocm_interfaces</exec_depend>
  <exec_depend>ocm_core</exec_depend>
  <exec_depend>ocm_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-gymnasium</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
