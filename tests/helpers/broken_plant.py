"""A minimal fake hardware driver behind the topic contract, with a selectable deliberate fault.

Used by tests/test_check_plant.py: `cdpr check-plant` must pass it with fault `none` (a driver
that is not the simulator) and fail naming the item for each fault.

    python tests/helpers/broken_plant.py FAULT [--ros-args -r __ns:=/cdpr -p watchdog_time:=0.3]

The platform does not move: state is the scenario's start pose at rest, cable_states reports
the straight cable lengths of that pose and effort = the applied command (an ideal winch),
stamped with the wall clock at 100 Hz. Without a valid command for `watchdog_time` it applies
the static hold and reports diagnostics key `watchdog_key` = `watchdog_value` (SAFE_HOLD).
Faults:
- none:    contract-conformant.
- rate50:  publishes state and cable_states at 50 Hz.
- frame:   header.frame_id 'map' instead of 'world'.
- sensordata: contract-conformant, state and cable_states published best effort + volatile
           (the sensor-data profile of many drivers; the stack accepts it).
- nan:     applies every command, including non-finite and wrong-size ones (resized), and
           counts no rejection.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState

from cdpr_common.messages import InvalidMessage, ns_to_stamp, state_to_msg, tensions_from_msg
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos
from cdpr_model.feasibility import hold_wrench, wrench_feasibility
from cdpr_model.kinematics import anchors_world, rotation_zyx, straight_cables, straight_wrench_matrix
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CableTensions

FAULTS = ("none", "rate50", "frame", "nan", "sensordata")


class BrokenPlant(CdprNode):
    def __init__(self, fault: str) -> None:
        super().__init__("plant", namespace="/cdpr")
        if fault not in FAULTS:
            raise ConfigError(f"fault: must be one of {', '.join(FAULTS)}, got '{fault}'")
        self.fault = fault
        self.watchdog_time = self.positive(
            "watchdog_time", 0.3, "Seconds without a valid command before the safe hold."
        )
        self.watchdog_key = self.declare("watchdog_key", "safety.state", "Diagnostics key of the safety state.")
        self.watchdog_value = self.declare("watchdog_value", "SAFE_HOLD", "Value reported in the safe hold.")
        scenario = load_scenario("reference")
        robot = scenario.robot
        self.m = robot.cable_count
        self.state = np.concatenate((scenario.start_position, scenario.start_orientation, np.zeros(6)))
        p, theta = self.state[0:3], self.state[3:6]
        w = straight_wrench_matrix(robot.exit_points, robot.anchors, p, theta)
        self.hold = np.clip(
            wrench_feasibility(w, hold_wrench(robot.gravity_wrench), robot.tension_min, robot.tension_max).tensions,
            robot.tension_min,
            robot.tension_max,
        )
        self.lengths, _ = straight_cables(robot.exit_points, anchors_world(p, rotation_zyx(theta), robot.anchors))
        self.command = self.hold.copy()
        self.last_command = -1e9
        self.frame = "map" if fault == "frame" else "world"
        qos = publisher_qos()
        if fault == "sensordata":
            from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

            qos.reliability, qos.durability = ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE
        self.pub_state = self.create_publisher(type(state_to_msg(self.state, 0)), "state", qos)
        self.pub_cables = self.create_publisher(JointState, "cable_states", qos)
        self.create_subscription(CableTensions, "tension_cmd", self.on_command, subscriber_qos("realtime"))
        rate = 50.0 if fault == "rate50" else 100.0
        self.create_timer(1.0 / rate, self.tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self.publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.set_value(self.watchdog_key, "NOMINAL")
        self.get_logger().info(f"broken plant ready: fault {fault}")

    def on_command(self, msg: CableTensions) -> None:
        if self.fault == "nan":
            self.command = np.resize(np.asarray(msg.tension, dtype=float), self.m)
            self.last_command = time.monotonic()
            return
        try:
            self.command = tensions_from_msg(msg, self.m)
        except InvalidMessage as exc:
            self.reject("tension_cmd", str(exc))
            return
        self.last_command = time.monotonic()

    def tick(self) -> None:
        if time.monotonic() - self.last_command > self.watchdog_time:
            self.command = self.hold.copy()
            self.set_value(self.watchdog_key, self.watchdog_value)
        else:
            self.set_value(self.watchdog_key, "NOMINAL")
        stamp = self.get_clock().now().nanoseconds
        self.pub_state.publish(state_to_msg(self.state, stamp, self.frame))
        js = JointState()
        js.header.stamp = ns_to_stamp(stamp)
        js.header.frame_id = self.frame
        js.name = [f"cable_{i + 1}" for i in range(self.m)]
        js.position = [float(v) for v in self.lengths]
        js.velocity = [0.0] * self.m
        js.effort = [float(v) for v in self.command]
        self.pub_cables.publish(js)


def main() -> None:
    fault = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "none"
    sys.exit(run_node(lambda: BrokenPlant(fault)))


if __name__ == "__main__":
    main()
