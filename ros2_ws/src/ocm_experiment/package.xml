<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ocm_experiment</name>
  <version>0.1.0</version>
  <description>The Table 1 experiment of Liu et al. 2020: grid, runner, metrics, statistics, report and plots.</description>
  <maintainer email="dev@example.com">ocm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ocm_core</exec_depend>
  <exec_depend>ocm_learner</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
