"""Node `plant`: the simulated CDPR behind the topic contract (DESIGN sections 3 and 9).

Publishes state, cable_states, sim/wrap, sim/external_wrench, markers, /clock (lockstep) and
/diagnostics; consumes tension_cmd. All physics lives in cdpr_sim.simulator.
Modes: lockstep (publishes /clock; on control ticks waits for the tension_cmd stamped with the
current state; waits before step 0 until its peers are matched) and realtime (100 Hz wall timer,
zero-order hold of the latest valid command).
"""
from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_common.messages import (
    InvalidMessage, ns_to_stamp, seconds_to_ns, stamp_to_ns, state_to_msg, tensions_from_msg,
    wrench_stamped_to_msg,
)
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos
from cdpr_model.kinematics import euler_to_quaternion
from cdpr_msgs.msg import CableTensions, WrapState

from .markers import frame_edges, quaternion_z_to, tension_colour
from .simulator import PlantSimulator, plant_config_from_dict
from .wrapping import wrapped_path

SENSOR_FIELDS = ("position_std", "angle_std", "velocity_std", "angular_velocity_std", "length_std",
                 "length_rate_std", "tension_std", "length_quantum", "tension_quantum")


class PlantNode(CdprNode):
    """Thin ROS wrapper around PlantSimulator."""

    def __init__(self) -> None:
        super().__init__("plant", namespace="/cdpr")
        self.scenario = self.declare_scenario()
        self.mode = self.declare_mode()
        sensors = {k: self.declare(f"sensors.{k}", 0.0, f"Sensor model: {k.replace('_', ' ')} (SI units; 0 = off).") for k in SENSOR_FIELDS}
        sensors["latency_steps"] = self.declare("sensors.latency_steps", 0, "Measurement latency in plant steps (0 = none).")
        sensors["seed"] = self.declare("sensors.seed", 0, "Seed of the sensor-noise generator.")
        config = plant_config_from_dict({
            "substeps": self.declare("substeps", 1, "RK4 substeps per 10 ms plant step."),
            "winch_time_constant": self.declare("winch_time_constant", 0.0, "First-order winch lag [s]; 0 = ideal."),
            "sensors": sensors,
        })
        self.duration = self.declare("duration", -1.0, "Run length [s]; <= 0 = the scenario's duration; the node exits after it (lockstep).")
        if self.duration <= 0:
            self.duration = self.scenario.duration
        self.expected_state_subscribers = self.declare("expected_state_subscribers", 1, "Lockstep: wait for this many subscribers of `state` before step 0.")
        self.expected_peers = list(self.declare("expected_nodes", [""], "Lockstep: node names that must be present before step 0 (empty = none)."))
        self.start_timeout = self.positive("start_timeout", 30.0, "Lockstep: wall-clock seconds to wait for peers before failing.")
        self.command_timeout = self.positive("command_timeout", 10.0, "Lockstep: wall-clock seconds to wait for a tension_cmd before failing.")
        self.marker_decimation = int(self.declare("marker_decimation", 10, "Publish markers every N plant steps (10 = 10 Hz)."))
        self.sim = PlantSimulator(self.scenario, config)
        self.m = self.scenario.robot.cable_count
        self.period_ns = seconds_to_ns(self.scenario.plant_period)
        self.decimation = self.scenario.control_decimation
        self.last_step = int(round(self.duration * self.scenario.plant_rate))
        self.stop_at_end = bool(self.declare("stop_at_end", True, "Realtime: exit after `duration` (false = run until stopped, like a driver)."))
        self.command = self.sim.hold_tensions()  # static hold until the first command arrives
        self.last_command_wall = time.monotonic()

        qos = publisher_qos()
        self.pub_state = self.create_publisher(type(state_to_msg(self.sim.state, 0)), "state", qos)
        self.pub_cables = self.create_publisher(JointState, "cable_states", qos)
        self.pub_wrap = self.create_publisher(WrapState, "sim/wrap", qos)
        self.pub_ext = self.create_publisher(type(wrench_stamped_to_msg(np.zeros(6), 0)), "sim/external_wrench", qos)
        self.pub_markers = self.create_publisher(MarkerArray, "markers", publisher_qos(100))
        self.pub_clock = self.create_publisher(Clock, "/clock", qos) if self.mode == "lockstep" else None
        self.sub_cmd = self.create_subscription(CableTensions, "tension_cmd", self.on_command, subscriber_qos(self.mode))
        self.cable_names = [f"cable_{i + 1}" for i in range(self.m)]
        self.pending: dict[int, np.ndarray] = {}
        self.waiting_stamp: int | None = None
        self.started = False
        self.finished = False
        self.exit_code = 0
        self.wait_since = time.monotonic()
        self.step_wall: list[float] = []
        if self.mode == "lockstep":
            self.create_timer(0.02, self.lockstep_supervisor, clock=self._wall_clock())
        else:
            self.create_timer(self.scenario.plant_period, self.realtime_tick, clock=self._wall_clock())
        self.create_timer(1.0, self.publish_diagnostics, clock=self._wall_clock())
        self.get_logger().info(f"plant ready: scenario '{self.scenario.name}', mode {self.mode}, {self.m} cables, {self.duration:.2f} s")

    def _wall_clock(self):
        from rclpy.clock import Clock as RclClock, ClockType

        return RclClock(clock_type=ClockType.STEADY_TIME)

    # ---- inputs -----------------------------------------------------------------------
    def on_command(self, msg: CableTensions) -> None:
        try:
            tensions = tensions_from_msg(msg, self.m)
        except InvalidMessage as exc:
            self.reject("tension_cmd", str(exc))
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if self.mode == "realtime":
            self.command = tensions
            self.last_command_wall = time.monotonic()
            self.counters["commands"] += 1
            return
        if self.waiting_stamp is not None and stamp < self.waiting_stamp:
            self.reject("tension_cmd_stamp", f"stamp {stamp} ns older than the pending step")
            return
        self.pending[stamp] = tensions
        self.counters["commands"] += 1
        self.advance()

    # ---- lockstep ---------------------------------------------------------------------
    def peers_ready(self) -> tuple[bool, str]:
        if self.count_subscribers("state") < self.expected_state_subscribers:
            return False, f"{self.count_subscribers('state')}/{self.expected_state_subscribers} subscribers of state"
        if self.count_publishers("tension_cmd") < 1:
            return False, "a publisher of tension_cmd (allocator)"
        present = set(self.get_node_names())
        missing = [n for n in self.expected_peers if n and n not in present]
        if missing:
            return False, f"node(s) {', '.join(missing)}"
        return True, ""

    def lockstep_supervisor(self) -> None:
        if self.finished:
            return
        if not self.started:
            ready, missing = self.peers_ready()
            if ready:
                self.started = True
                self.get_logger().info("all peers matched; starting lockstep run")
                self.publish_step()
                self.advance()
            elif time.monotonic() - self.wait_since > self.start_timeout:
                self.get_logger().error(f"lockstep start timed out after {self.start_timeout:.0f} s waiting for {missing}")
                self.exit_code, self.finished = 3, True
            return
        if self.waiting_stamp is not None and time.monotonic() - self.wait_since > self.command_timeout:
            self.get_logger().error(
                f"no tension_cmd stamped {self.waiting_stamp / 1e9:.2f} s within {self.command_timeout:.0f} s; is the allocator running?")
            self.exit_code, self.finished = 4, True

    def advance(self) -> None:
        """Step while inputs allow: non-control steps run on; control ticks need their command."""
        while self.started and not self.finished:
            k = self.sim.step_index
            stamp = k * self.period_ns
            if k % self.decimation == 0:
                if stamp not in self.pending:
                    if self.waiting_stamp != stamp:
                        self.waiting_stamp, self.wait_since = stamp, time.monotonic()
                    return
                self.command = self.pending.pop(stamp)
                self.pending = {s: c for s, c in self.pending.items() if s > stamp}
                self.waiting_stamp = None
            if k >= self.last_step:
                self.get_logger().info(f"run complete at t = {self.sim.time:.2f} s")
                self.finished = True
                return
            self.step_and_publish()

    def step_and_publish(self) -> None:
        start = time.perf_counter()
        self.sim.step(self.command)
        self.step_wall.append(time.perf_counter() - start)
        self.publish_step()

    # ---- realtime ---------------------------------------------------------------------
    def realtime_tick(self) -> None:
        if not self.started:
            self.started = True
            self.publish_step()
            return
        self.step_and_publish()
        if self.stop_at_end and self.sim.step_index >= self.last_step:
            self.get_logger().info(f"run complete at t = {self.sim.time:.2f} s")
            self.finished = True

    # ---- outputs ----------------------------------------------------------------------
    def stamp_now(self) -> int:
        if self.mode == "lockstep":
            return self.sim.step_index * self.period_ns
        return self.get_clock().now().nanoseconds

    def diagnostics_stamp_ns(self) -> int:
        return self.stamp_now() if self.mode == "lockstep" else super().diagnostics_stamp_ns()

    def publish_step(self) -> None:
        stamp = self.stamp_now()
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=ns_to_stamp(stamp)))
        meas = self.sim.measure()
        self.pub_state.publish(state_to_msg(meas.state, stamp))
        js = JointState()
        js.header.stamp = ns_to_stamp(stamp)
        js.header.frame_id = "world"
        js.name = self.cable_names
        js.position = meas.lengths.tolist()
        js.velocity = meas.length_rates.tolist()
        js.effort = meas.tensions.tolist()
        self.pub_cables.publish(js)
        snap = self.sim.wrap_snapshot()
        self.pub_wrap.publish(self.wrap_msg(snap, stamp))
        self.pub_ext.publish(wrench_stamped_to_msg(self.sim.external_wrench(self.sim.time), stamp))
        if self.sim.step_index % self.marker_decimation == 0:
            self.pub_markers.publish(self.marker_msg(snap, stamp))
        self.counters["steps"] = self.sim.step_index

    def wrap_msg(self, snap, stamp: int) -> WrapState:
        g = snap.geometry
        msg = WrapState()
        msg.header.stamp = ns_to_stamp(stamp)
        msg.header.frame_id = "world"
        msg.wrapped = [bool(w) for w in g.wrapped]
        msg.wrapped_length = g.length.tolist()
        msg.straight_length = g.straight_length.tolist()
        msg.point_c = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in g.point_c]
        msg.point_d = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in g.point_d]
        f = snap.obstacle_force
        msg.obstacle_force.x, msg.obstacle_force.y, msg.obstacle_force.z = (float(c) for c in f)
        msg.obstacle_present = snap.obstacle is not None
        if snap.obstacle is not None:
            c, q = snap.obstacle.center, quaternion_z_to(snap.obstacle.axis)
            msg.obstacle_pose.position.x, msg.obstacle_pose.position.y, msg.obstacle_pose.position.z = (float(v) for v in c)
            o = msg.obstacle_pose.orientation
            o.x, o.y, o.z, o.w = (float(v) for v in q)
        return msg

    def marker_msg(self, snap, stamp: int) -> MarkerArray:
        robot = self.scenario.robot
        out = MarkerArray()

        def base(ns: str, mid: int, mtype: int) -> Marker:
            mk = Marker(ns=ns, id=mid, type=mtype, action=Marker.ADD)
            mk.header.stamp = ns_to_stamp(stamp)
            mk.header.frame_id = "world"
            mk.pose.orientation.w = 1.0
            mk.color.a = 1.0
            return mk

        frame = base("frame", 0, Marker.LINE_LIST)
        frame.scale.x = 0.01
        frame.color.r = frame.color.g = frame.color.b = 0.6
        frame.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in frame_edges(robot.frame_bounds)]
        out.markers.append(frame)
        anchors = self.sim.anchors_world()
        for i in range(self.m):
            cable = base("cables", i + 1, Marker.LINE_STRIP)
            cable.scale.x = 0.005
            cable.color.r, cable.color.g, cable.color.b = tension_colour(self.sim.applied_tensions[i], robot.tension_min[i], robot.tension_max[i])
            path = wrapped_path(robot.exit_points[i], anchors[i], snap.obstacle, int(self.sim.memory.side[i]), float(self.sim.memory.arc[i]))
            cable.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in path]
            out.markers.append(cable)
        box = base("platform", 0, Marker.CUBE)
        x = self.sim.state
        box.pose.position.x, box.pose.position.y, box.pose.position.z = (float(v) for v in x[0:3])
        q = euler_to_quaternion(x[3:6])
        box.pose.orientation.x, box.pose.orientation.y, box.pose.orientation.z, box.pose.orientation.w = (float(v) for v in q)
        box.scale.x, box.scale.y, box.scale.z = (float(v) for v in robot.platform_box)
        box.color.r, box.color.g, box.color.b = 0.2, 0.4, 0.9
        out.markers.append(box)
        if snap.obstacle is not None:
            cyl = base("obstacle", 0, Marker.CYLINDER)
            c, q = snap.obstacle.center, quaternion_z_to(snap.obstacle.axis)
            cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z = (float(v) for v in c)
            cyl.pose.orientation.x, cyl.pose.orientation.y, cyl.pose.orientation.z, cyl.pose.orientation.w = (float(v) for v in q)
            cyl.scale.x = cyl.scale.y = 2.0 * snap.obstacle.radius
            cyl.scale.z = snap.obstacle.length
            cyl.color.r, cyl.color.g, cyl.color.b = 0.9, 0.7, 0.5
            out.markers.append(cyl)
        return out

    def publish_diagnostics(self) -> None:
        self.set_value("sim_time", f"{self.sim.time:.3f}")
        self.set_value("slack_events", self.sim.slack_count)
        self.set_value("wrapped_cables", ",".join(str(i + 1) for i in np.flatnonzero(self.sim.memory.side)) or "none")
        if self.step_wall:
            self.set_value("step_time_median_s", f"{float(np.median(self.step_wall[-1000:])):.6f}")
        if self.mode == "realtime" and time.monotonic() - self.last_command_wall > 0.5:
            self.set_status(DiagnosticStatus.WARN, "no valid tension_cmd for > 0.5 s (holding last command)")
        super().publish_diagnostics()


def main(args=None) -> None:
    sys.exit(run_node(PlantNode, args))


if __name__ == "__main__":
    main()
