"""Node `state_estimator` (namespace /cdpr): cable_states (+ tracker/pose) -> state, state_estimate.

Subscribes `cable_states` (sensor_msgs/JointState: position = encoder length [m], velocity [m/s],
effort = measured tension [N]) and, with `tracker:=true`, `tracker/pose` (geometry_msgs/
PoseStamped, stamp = capture time). Publishes `state` (cdpr_msgs/PlatformState), `state_estimate`
(cdpr_msgs/StateEstimate: FK pose, FK residual, fit quality, tracker innovation) with the stamp of
the cable sample, and /diagnostics (fit RMS, iterations, rejected inputs). All math is in
cdpr_collision.estimation.

Lockstep: the state of stamp t_k is computed only from cable_states@t_k, and, when a tracker
sample is due at t_k (capture stamp s = t_k - ceil(latency / period) period on the tracker grid,
the schedule of the simulated tracker), only after that sample has arrived: the output is then
the same as the in-process loop's. Realtime: each cable sample is processed on arrival and
tracker samples are fused when they arrive (by their capture stamp).
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from cdpr_common.cdr import state_to_cdr
from cdpr_common.messages import InvalidMessage, finite_array, ns_to_stamp, stamp_to_ns, state_to_msg
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos
from cdpr_model.kinematics import quaternion_to_euler
from cdpr_model.timebase import NS_PER_S, ns_to_seconds, seconds_to_ns
from cdpr_msgs.msg import StateEstimate

from .detector_node import cables_from_cdr
from .estimation import Estimate, EstimatorConfig, EstimatorInputError, StateEstimator


def tracker_pose_from_msg(msg: PoseStamped) -> np.ndarray:
    """PoseStamped -> [x, y, z, roll, pitch, yaw] (6,) [m, rad] (validated, finite, unit quaternion)."""
    p, q = msg.pose.position, msg.pose.orientation
    quaternion = finite_array([q.x, q.y, q.z, q.w], "tracker/pose.orientation", 4)
    norm = float(np.linalg.norm(quaternion))
    if abs(norm - 1.0) > 1e-3:
        raise InvalidMessage(f"tracker/pose.orientation: quaternion norm {norm:.6f}, expected 1")
    position = finite_array([p.x, p.y, p.z], "tracker/pose.position", 3)
    return np.concatenate((position, quaternion_to_euler(quaternion / norm)))


def estimate_to_msg(est: Estimate, stamp_ns: int) -> StateEstimate:
    msg = StateEstimate()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = "world"
    msg.fk_pose = [float(v) for v in est.fk_pose]
    msg.residual = [float(v) for v in est.residual]
    msg.fit_rms = float(est.fit_rms)
    msg.iterations = int(est.iterations)
    msg.converged = bool(est.converged)
    msg.tracker_valid = not math.isnan(est.tracker_stamp)
    if msg.tracker_valid:
        msg.tracker_stamp = ns_to_stamp(seconds_to_ns(est.tracker_stamp))
    msg.tracker_innovation = [float(v) for v in est.tracker_innovation]
    msg.bias = [float(v) for v in est.bias]
    return msg


def estimate_from_msg(msg: StateEstimate, state: np.ndarray, cable_count: int) -> Estimate:
    """StateEstimate (+ the state of the same stamp) -> Estimate (validated)."""
    tracker_stamp = ns_to_seconds(stamp_to_ns(msg.tracker_stamp)) if msg.tracker_valid else math.nan
    return Estimate(
        stamp=ns_to_seconds(stamp_to_ns(msg.header.stamp)),
        state=state,
        fk_pose=finite_array(msg.fk_pose, "state_estimate.fk_pose", 6),
        residual=finite_array(msg.residual, "state_estimate.residual", cable_count),
        fit_rms=float(msg.fit_rms),
        iterations=int(msg.iterations),
        converged=bool(msg.converged),
        tracker_innovation=finite_array(msg.tracker_innovation, "state_estimate.tracker_innovation", 6),
        tracker_stamp=tracker_stamp,
        bias=finite_array(msg.bias, "state_estimate.bias", 6),
    )


class StateEstimatorNode(CdprNode):
    """Thin wrapper around StateEstimator."""

    def __init__(self, **node_options: Any) -> None:
        """node_options: rclpy Node keywords (cli_args, use_global_arguments...; cdpr_common.container)."""
        super().__init__("state_estimator", namespace="/cdpr", **node_options)
        self.scenario = self.declare_scenario()
        self.mode = self.declare_mode()
        robot = self.scenario.robot
        self.m = robot.cable_count
        self.tracker = bool(self.declare("tracker", False, "Fuse tracker/pose (motion capture)."))
        rate = self.positive("tracker_rate", 100.0, "Lockstep: tracker rate [Hz] (the schedule of its samples).")
        latency = self.declare(
            "tracker_latency", 0.015, "Lockstep: tracker latency [s] (samples due at capture + latency)."
        )
        config = EstimatorConfig(
            max_iterations=int(self.declare("max_iterations", 20, "Levenberg-Marquardt iterations per sample.")),
            tracker_time_constant=self.positive(
                "tracker_time_constant", 0.1, "Time constant [s] of the tracker bias filter."
            ),
            compensate_stretch=bool(
                self.declare("compensate_stretch", True, "Undo the elastic stretch with the measured tensions.")
            ),
        )
        if latency < 0 or config.max_iterations < 1:
            raise ConfigError("parameter 'tracker_latency' must be >= 0 s and 'max_iterations' >= 1")
        period_ns = seconds_to_ns(self.scenario.plant_period)
        ratio = self.scenario.plant_rate / rate
        if self.tracker and (abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1):
            raise ConfigError(
                f"parameter 'tracker_rate': {rate} Hz must divide the plant rate {self.scenario.plant_rate} Hz"
            )
        self.period_ns, self.decimation = period_ns, max(1, int(round(ratio)))
        self.latency_steps = int(math.ceil(latency * self.scenario.plant_rate - 1e-9))
        start = np.concatenate((self.scenario.start_position, self.scenario.start_orientation))
        self.estimator = StateEstimator(robot, start, config)
        qos = publisher_qos()
        self.pub_state = self.create_publisher(type(state_to_msg(np.zeros(12), 0)), "state", qos)
        self.pub_estimate = self.create_publisher(StateEstimate, "state_estimate", qos)
        # raw CDR input and state output (cdpr_common.cdr): the estimate is the command path's state
        self.subscribe_input(
            JointState, "cable_states", cables_from_cdr, self.on_cables, subscriber_qos(self.mode), self.m
        )
        if self.tracker:
            self.create_subscription(PoseStamped, "tracker/pose", self.on_tracker, subscriber_qos(self.mode))
        self.cables: dict[int, tuple] = {}
        self.tracker_seen: set[int] = set()
        self.last_ns = -1
        self.start_diagnostics()
        self.get_logger().info(
            f"state estimator ready: {self.m} cables, mode {self.mode}, tracker {'on' if self.tracker else 'off'}"
        )

    def expected_tracker_ns(self, stamp: int) -> int | None:
        """Lockstep: capture stamp [ns] of the tracker sample due at cable stamp `stamp`, or None."""
        if not self.tracker or self.mode != "lockstep":
            return None
        k = stamp // self.period_ns - self.latency_steps
        return k * self.period_ns if k >= 0 and k % self.decimation == 0 else None

    def on_tracker(self, msg: PoseStamped) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        pose = self.accept("tracker_pose", tracker_pose_from_msg, msg)
        self.tracker_seen.add(stamp)  # a rejected sample still releases the lockstep wait
        if pose is not None and not self.estimator.add_tracker(ns_to_seconds(stamp), pose):
            self.reject("tracker_stamp", f"tracker stamp {stamp} ns has no FK pose in the history")
        self.process()

    def on_cables(self, name: str, stamp: int, cables: tuple) -> None:
        """A decoded, valid cable_states sample: buffered unless its stamp was processed already."""
        if stamp <= self.last_ns:
            self.reject("stale_cable_states", f"stamp {stamp} ns already processed")
            return
        self.cables[stamp] = cables
        self.process()

    def process(self) -> None:
        """Estimate every buffered cable sample, in stamp order, whose due tracker sample is in."""
        for stamp in sorted(self.cables):
            due = self.expected_tracker_ns(stamp)
            if due is not None and due not in self.tracker_seen:
                return
            cables = self.cables.pop(stamp)
            self.tracker_seen = {s for s in self.tracker_seen if s > stamp - 2 * NS_PER_S}
            try:
                est = self.estimator.update(ns_to_seconds(stamp), *cables)
            except EstimatorInputError as exc:
                self.reject("input", str(exc))
                continue
            self.pub_state.publish(state_to_cdr(est.state, stamp))
            self.pub_estimate.publish(estimate_to_msg(est, stamp))
            self.last_ns = stamp
            self.counters["steps"] += 1
            self.set_value("fit_rms_mm", f"{est.fit_rms * 1e3:.4f}")
            self.set_value("iterations", est.iterations)
            self.set_value("converged", est.converged)
            self.set_value("rejected_tracker", self.estimator.rejected_tracker)
            if not est.converged:
                self.counters["not_converged"] += 1


def main(args=None) -> None:
    sys.exit(run_node(lambda: StateEstimatorNode(), args))


if __name__ == "__main__":
    main()
