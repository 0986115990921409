<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpr_model</name>
  <version>0.1.0</version>
  <description>Robot description (YAML), kinematics, dynamics and wrench feasibility of cable-driven parallel robots; pure numpy, no rclpy.</description>
  <maintainer email="maintainers@cdpr-stack.org">CDPR stack maintainers</maintainer>
  <license>Apache-2.0</license>
  <!-- rosdep keys of what the modules import -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- proxsuite: pip-installed (requirements/runtime.txt proxsuite==0.8.0); rosdistro also has a `proxsuite` package -->
  <exec_depend>proxsuite</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
