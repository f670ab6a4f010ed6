<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ocm_core</name>
  <version>0.1.0</version>
  <description>The ROS-free, numpy-only model of the cell: constants, scene, task and its schema, the Markov rules, the OCM and linear rewards, scripted plans, frames, the skill-backend protocol and the abstract backend.</description>
  <maintainer email="dev@example.com">ocm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
