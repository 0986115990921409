<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpr_control</name>
  <version>0.1.0</version>
  <description>RES-ISS-CLF-QP, CLF-QP and PID-QP controllers and the QP tension allocator for CDPRs.</description>
  <maintainer email="maintainers@cdpr-stack.org">CDPR stack maintainers</maintainer>
  <license>Apache-2.0</license>
  <!-- rosdep keys of what the modules import -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>cdpr_model</exec_depend>
  <exec_depend>cdpr_common</exec_depend>
  <exec_depend>cdpr_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
