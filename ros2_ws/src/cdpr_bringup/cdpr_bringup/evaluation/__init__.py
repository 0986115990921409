"""Evaluating runs: metrics from a bag, the HTML/figure report, the in-process closed loop (no ROS)."""
