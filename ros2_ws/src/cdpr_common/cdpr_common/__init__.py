"""cdpr_common: ROS 2 glue shared by every CDPR node (conversions, validation, QoS, lifecycle)."""
