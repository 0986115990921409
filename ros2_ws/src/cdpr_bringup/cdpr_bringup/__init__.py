"""Scenario configs, process orchestration, rosbag record/replay, topic tools, report and the cdpr CLI."""
