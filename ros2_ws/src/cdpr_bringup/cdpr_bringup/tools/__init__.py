"""Stand-ins for ros2cli: `cdpr topic` (topic_tools), `cdpr bag` (bag_tools, bagio: rosbag2 files),
`cdpr check-plant`."""
