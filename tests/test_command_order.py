"""On the critical path the command goes out first: the controller publishes wrench_cmd before
controller_status and reference, the allocator publishes tension_cmd before anything else, and
neither publishes /diagnostics from an input callback (diagnostics go out from the 1 Hz timer).

The real nodes are built in this process (rclpy, no peers needed) and fed through their input
policy exactly as their raw subscriptions do; every publisher of the node is wrapped to record
the order of publish calls.
"""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from rclpy.serialization import deserialize_message

from cdpr_common import cdr
from cdpr_model.scenario import load_scenario

SCENARIO = load_scenario("reference")
ROBOT = SCENARIO.robot
START = np.concatenate((SCENARIO.start_position, SCENARIO.start_orientation, np.zeros(6)))


class _Recording:
    """A publisher stand-in that records (topic, payload) into a shared list and forwards."""

    def __init__(self, publisher, log: list, subscribers: int = 1):
        self._publisher, self._log, self._subscribers = publisher, log, subscribers

    def publish(self, msg) -> None:
        self._log.append((self._publisher.topic_name, msg))
        self._publisher.publish(msg)

    def get_subscription_count(self) -> int:
        return self._subscribers


@pytest.fixture()
def ros_context():
    # realtime; inputs up to 10 s old are fresh (the ticks below are stamped in the node clock's past)
    rclpy.init(args=["--ros-args", "-p", "mode:=realtime", "-p", "max_state_age:=10.0"])
    yield
    rclpy.shutdown()


def _record(node, names: list[str], log: list) -> None:
    for name in names:
        setattr(node, name, _Recording(getattr(node, name), log))


def test_controller_publishes_the_command_before_status_and_reference(ros_context):
    from cdpr_control.controller_node import ControllerNode

    node = ControllerNode()
    log: list = []
    try:
        _record(node, ["pub_wrench", "pub_status", "pub_reference", "_diag_pub"], log)
        now = node.get_clock().now().nanoseconds
        period = node.control_period_ns
        for k in range(4):  # realtime: a tick on every state one control period after the last
            stamp = now - (3 - k) * period
            node.offer("tension_bounds", stamp, (ROBOT.tension_min.copy(), ROBOT.tension_max.copy()))
            node.offer("state", stamp, START.copy())
        topics = [t for t, _ in log]
        assert topics.count("/cdpr/wrench_cmd") == 4, topics
        for k in range(4):  # each tick: wrench_cmd, then controller_status, then reference
            assert topics[3 * k : 3 * k + 3] == ["/cdpr/wrench_cmd", "/cdpr/controller_status", "/cdpr/reference"]
        assert "/diagnostics" not in topics
        stamp, wrench = cdr.wrench_from_cdr(log[0][1])
        assert stamp == now - 3 * period and np.all(np.isfinite(wrench))
    finally:
        node.destroy_node()


def test_allocator_publishes_tension_cmd_first_and_no_diagnostics_from_callbacks(ros_context):
    from cdpr_control.allocator_node import AllocatorNode
    from cdpr_msgs.msg import CableTensions

    node = AllocatorNode()
    log: list = []
    try:
        _record(node, ["pub_tensions", "_diag_pub"], log)
        now = node.get_clock().now().nanoseconds
        hold = -ROBOT.gravity_wrench if hasattr(ROBOT, "gravity_wrench") else np.zeros(6)
        node.offer("state", now, START.copy())
        node.offer("tension_bounds", now, (ROBOT.tension_min.copy(), ROBOT.tension_max.copy()))
        node.on_wrench("wrench_cmd", now, np.asarray(hold, dtype=float))
        assert [t for t, _ in log] == ["/cdpr/tension_cmd"]
        msg = deserialize_message(log[0][1], CableTensions)
        tensions = np.array(msg.tension)
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == now
        assert tensions.shape == (ROBOT.cable_count,)
        assert np.all(tensions >= ROBOT.tension_min - 1e-9) and np.all(tensions <= ROBOT.tension_max + 1e-9)
    finally:
        node.destroy_node()
