<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpr_bringup</name>
  <version>0.1.0</version>
  <description>Scenario configs, process orchestration, rosbag record/replay, topic tools, report and the cdpr CLI.</description>
  <maintainer email="maintainers@cdpr-stack.org">CDPR stack maintainers</maintainer>
  <license>Apache-2.0</license>
  <!-- rosdep keys; message packages for the types each module imports (the recorder and the topic
       tools also handle every type of the docs/design.md §3 topics) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>cdpr_model</exec_depend>
  <exec_depend>cdpr_common</exec_depend>
  <exec_depend>cdpr_sim</exec_depend>
  <exec_depend>cdpr_collision</exec_depend>
  <exec_depend>cdpr_control</exec_depend>
  <exec_depend>cdpr_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- campaign/report.py (statistics of a campaign) -->
  <exec_depend>python3-scipy</exec_depend>
  <!-- tools/estop.py (the emergency_stop SetBool service) -->
  <exec_depend>std_srvs</exec_depend>
  <!-- launch/stack.launch.py (`ros2 launch cdpr_bringup stack.launch.py`) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- rosbags (pip, requirements/runtime.txt rosbags==0.11.9): MCAP rosbag2 writer/reader; rosdep key
       python3-rosbags-pip (rosdep/python.yaml) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap (pip, requirements/runtime.txt mcap==1.6.0): sequential MCAP read up to a truncated tail
       (bagio). rosdep has no key for mcap itself; mcap-ros2-support (pip) depends on it -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- No rosdep keys (pip only, requirements/runtime.txt): foxglove-sdk (tools/foxglove_bridge.py),
       dask[distributed] (campaign/execute.py), pyarrow (campaign/store.py) -->
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
