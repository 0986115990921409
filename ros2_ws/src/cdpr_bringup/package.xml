<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpr_bringup</name>
  <version>0.1.0</version>
  <description>Scenario configs, process orchestration, rosbag record/replay, topic tools, report and the cdpr CLI.</description>
  <maintainer email="maintainers@cdpr-stack.org">CDPR stack maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>cdpr_model</exec_depend>
  <exec_depend>cdpr_common</exec_depend>
  <exec_depend>cdpr_sim</exec_depend>
  <exec_depend>cdpr_collision</exec_depend>
  <exec_depend>cdpr_control</exec_depend>
  <exec_depend>cdpr_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>rosbags</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
