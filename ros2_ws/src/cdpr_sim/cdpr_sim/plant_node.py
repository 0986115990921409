"""Node `plant`: the CDPR behind the topic contract (docs/design.md §3 and §9), simulated or real.

Publishes state, pose (geometry_msgs/PoseStamped, the state's pose), cable_states, markers,
/clock (lockstep) and /diagnostics, plus the ground truth sim/wrap and sim/external_wrench when
the backend has it (and sim/state, tracker/pose when the pose is estimated); consumes tension_cmd
and emergency_stop (std_msgs/Bool topic and std_srvs/SetBool service: true = stop, idempotent;
false is refused: the release needs the operator token, parameter emergency_stop_release /
`cdpr estop off`). In realtime a tension_cmd is applied only when stamped with a state published
in the last max_command_age s. Which command applies is decided by the input policy of every node
(cdpr_common.policy.InputPolicy, the plant's own states as its `source`): lockstep joins each
control tick's state with the tension_cmd of exactly that stamp; realtime takes a command only as
an answer to a recently published state.
The plant talks to a backend (cdpr_sim.backends: `backend:=sim` PlantSimulator in-process, or
`backend:=socket` a drive gateway over TCP, e.g. drive_emulator) through the safety layer
(cdpr_sim.safety: clamp, rate limit, watchdog, SAFE_HOLD, e-stop); all math lives there.
Modes: lockstep (sim backend only; publishes /clock; on control ticks waits for the tension_cmd
stamped with the current state; waits before step 0 until its peers are matched; no watchdog)
and realtime (sim: 100 Hz wall timer; socket: one cycle per measurement frame of the drives;
zero-order hold of the latest valid command, watchdog on wall-clock time). In realtime the plant
measures the loop latency as it sees it, (receive time of tension_cmd) - (stamp of the state it
was computed from), on its own clock, and reports median / p99 / max over the last 6000 commands
in /diagnostics (loop_latency.*) and at the end of a run (unstamped commands are not counted).
Safety state changes are logged and published on /diagnostics at once (besides the 1 Hz report).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from functools import wraps
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point, PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_common import cdr, topics
from cdpr_common.messages import ns_to_stamp, seconds_to_ns, stamp_to_ns, state_to_msg, wrench_stamped_to_msg
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos
from cdpr_common.policy import InputPolicy, Step
from cdpr_model.kinematics import anchors_world, euler_to_quaternion, rotation_zyx
from cdpr_model.timebase import ns_to_seconds
from cdpr_model.types import orientation, position
from cdpr_msgs.msg import CableTensions, WrapState

from .backends import (
    BACKENDS,
    BackendConfigError,
    BackendError,
    BackendRequest,
    PlantBackend,
    SimBackend,
    backend_parameters,
    make_backend,
)
from .markers import (
    CUBE,
    CYLINDER,
    IDENTITY_POSE,
    LINE_LIST,
    LINE_STRIP,
    MarkerSpec,
    frame_edges,
    marker_array_cdr,
    quaternion_z_to_cached,
    tension_colour,
)
from .safety import ESTOP, NORMAL, SAFE_HOLD, SafetyConfig, SafetyLayer, release_authorised
from .sensing import SensingModel, sensing_config_from_dict
from .simulator import Measurement, plant_config_from_dict

# realtime sim: at most this many missed periods (1 s at 100 Hz) are stepped at once; a longer gap
# (the process stopped) resumes the simulation from the current time instead
MAX_CATCH_UP_STEPS = 100
SENSOR_FIELDS = (
    "position_std",
    "angle_std",
    "velocity_std",
    "angular_velocity_std",
    "length_std",
    "length_rate_std",
    "tension_std",
    "length_quantum",
    "tension_quantum",
)


def locked(method):
    """Run a node callback under self.lock (executor thread vs. drive receiver thread)."""

    @wraps(method)
    def wrapper(self, *args, **kwargs):
        with self.lock:
            return method(self, *args, **kwargs)

    return wrapper


def wrap_state_msg(snap, stamp: int) -> WrapState:
    """WrapSnapshot (cdpr_sim.simulator) -> cdpr_msgs/WrapState stamped `stamp` [ns]."""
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
        c, q = snap.obstacle.center, quaternion_z_to_cached(snap.obstacle.axis)
        msg.obstacle_pose.position.x, msg.obstacle_pose.position.y, msg.obstacle_pose.position.z = (float(v) for v in c)
        o = msg.obstacle_pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


def wrap_state_cdr(snap, stamp: int) -> bytes:
    """WrapSnapshot -> serialized cdpr_msgs/WrapState (decodes to wrap_state_msg(snap, stamp))."""
    g, obstacle = snap.geometry, snap.obstacle
    pose = None if obstacle is None else np.concatenate((obstacle.center, quaternion_z_to_cached(obstacle.axis)))
    args = (g.wrapped, g.length, g.straight_length, g.point_c, g.point_d, snap.obstacle_force, pose)
    return cdr.wrap_state_to_cdr(stamp, *args)


def pose_stamped_msg(pose: np.ndarray, stamp: int) -> PoseStamped:
    """[x, y, z, roll, pitch, yaw] (6,) -> geometry_msgs/PoseStamped in `world` stamped `stamp` [ns]."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pose[:3])
    q = msg.pose.orientation
    q.x, q.y, q.z, q.w = (float(v) for v in euler_to_quaternion(pose[3:6]))
    return msg


def marker_specs(
    robot, x: np.ndarray, tensions: np.ndarray, paths: list[np.ndarray], obstacle, frame_points: list[float]
) -> list[MarkerSpec]:
    """The plant's markers: frame outline (frame_points: flattened edge endpoints [m]), each cable's
    path (m points (k, 3) [m]) coloured by its tension [N], the platform box at the pose of x, the
    obstacle (a Cylinder, or None)."""
    grey = (0.6, 0.6, 0.6, 1.0)
    specs = [MarkerSpec("frame", 0, LINE_LIST, IDENTITY_POSE, (0.01, 0.0, 0.0), grey, frame_points)]
    t_min, t_max = robot.tension_min.tolist(), robot.tension_max.tolist()
    for i, (path, tension) in enumerate(zip(paths, tensions.tolist())):
        colour = (*tension_colour(tension, t_min[i], t_max[i]), 1.0)
        specs.append(
            MarkerSpec("cables", i + 1, LINE_STRIP, IDENTITY_POSE, (0.005, 0.0, 0.0), colour, path.ravel().tolist())
        )
    box_pose = (*position(x).tolist(), *euler_to_quaternion(orientation(x)).tolist())
    box_scale = tuple(robot.platform_box.tolist())
    specs.append(MarkerSpec("platform", 0, CUBE, box_pose, box_scale, (0.2, 0.4, 0.9, 1.0), []))
    if obstacle is not None:
        pose = (*obstacle.center.tolist(), *quaternion_z_to_cached(obstacle.axis).tolist())
        d = 2.0 * obstacle.radius
        specs.append(MarkerSpec("obstacle", 0, CYLINDER, pose, (d, d, obstacle.length), (0.9, 0.7, 0.5, 1.0), []))
    return specs


def marker_array_msg(specs: list[MarkerSpec], stamp: int) -> MarkerArray:
    """MarkerArray message object of `specs`, every marker stamped `stamp` [ns] in `world`."""
    out = MarkerArray()
    for spec in specs:
        mk = Marker(ns=spec.ns, id=spec.id, type=spec.type, action=Marker.ADD)
        mk.header.stamp = ns_to_stamp(stamp)
        mk.header.frame_id = "world"
        p, o = mk.pose.position, mk.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = spec.pose
        mk.scale.x, mk.scale.y, mk.scale.z = spec.scale
        mk.color.r, mk.color.g, mk.color.b, mk.color.a = spec.colour
        pts = spec.points
        mk.points = [Point(x=pts[k], y=pts[k + 1], z=pts[k + 2]) for k in range(0, len(pts), 3)]
        out.markers.append(mk)
    return out


def summary_of_ns(samples_ns: deque[int]) -> dict[str, str]:
    """samples, median, p99, max [s] of durations in ns, as /diagnostics strings ({} when empty)."""
    if not samples_ns:
        return {}
    seconds = np.asarray(samples_ns, dtype=float) * 1e-9
    median, p99 = np.percentile(seconds, [50, 99])
    return {
        "samples": str(seconds.size),
        "median_s": f"{median:.6f}",
        "p99_s": f"{p99:.6f}",
        "max_s": f"{seconds.max():.6f}",
    }


class PlantNode(CdprNode):
    """Thin ROS wrapper: backend + safety layer behind the topic contract."""

    def __init__(self, **node_options: Any) -> None:
        """node_options: rclpy Node keywords (cli_args, use_global_arguments...; cdpr_common.container)."""
        super().__init__("plant", namespace="/cdpr", **node_options)
        # the socket backend runs its cycle in the receiver thread: callbacks share this lock
        self.lock = threading.RLock()
        self.scenario = self.declare_scenario()
        self.mode = self.declare_mode()
        sensors = {
            k: self.declare(f"sensors.{k}", 0.0, f"Sensor model: {k.replace('_', ' ')} (SI units; 0 = off).")
            for k in SENSOR_FIELDS
        }
        sensors["latency_steps"] = self.declare(
            "sensors.latency_steps", 0, "Measurement latency in plant steps (0 = none)."
        )
        sensors["seed"] = self.declare("sensors.seed", 0, "Seed of the sensor-noise generator.")
        config = plant_config_from_dict(
            {
                "substeps": self.declare("substeps", 1, "RK4 substeps per 10 ms plant step."),
                "winch_time_constant": self.declare(
                    "winch_time_constant", 0.0, "First-order winch lag [s]; 0 = ideal."
                ),
                "sensors": sensors,
            }
        )
        self.duration = self.declare(
            "duration", -1.0, "Run length [s]; <= 0 = the scenario's duration; the node exits after it (lockstep)."
        )
        if self.duration <= 0:
            self.duration = self.scenario.duration
        self.expected_state_subscribers = self.declare(
            "expected_state_subscribers",
            1,
            "Lockstep, and a realtime run with expected_nodes: wait for this many subscribers of `state` "
            "before step 0.",
        )
        self.expected_peers = list(
            self.declare(
                "expected_nodes",
                [""],
                "Node names that must be present before step 0 (empty = none): lockstep, and a realtime run "
                "(stop_at_end) of the sim backend, which then starts its clock once its peers are matched.",
            )
        )
        self.start_timeout = self.positive(
            "start_timeout", 30.0, "Lockstep or a realtime run with expected_nodes: seconds to wait for peers."
        )
        self.command_timeout = self.positive(
            "command_timeout", 10.0, "Lockstep: wall-clock seconds to wait for a tension_cmd before failing."
        )
        self.marker_decimation = int(
            self.declare("marker_decimation", 10, "Publish markers every N plant steps (10 = 10 Hz).")
        )
        self.m = self.scenario.robot.cable_count
        self.period_ns = seconds_to_ns(self.scenario.plant_period)
        self.dt = self.scenario.plant_period
        self.decimation = self.scenario.control_decimation
        self.last_step = int(round(self.duration * self.scenario.plant_rate))
        self.stop_at_end = bool(
            self.declare(
                "stop_at_end",
                False,
                "Realtime: exit after `duration` (cdpr run sets it); false = run until stopped, like a driver.",
            )
        )
        self.safety = SafetyLayer(self.scenario.robot, self._safety_config(), np.zeros(self.m))
        self.policy, self.operator_token = self._input_policy(), self._operator_token()
        self.backend = self._make_backend(config)
        self.cable_names = [f"cable_{i + 1}" for i in range(self.m)]
        self.waiting_stamp: int | None = None
        self.deferred: list[tuple[object, object]] = []  # (publisher, message) off the command path
        self.started = False
        self.finished = False
        self.exit_code = 0
        self.wait_since = time.monotonic()
        self.step_wall: list[float] = []
        self.loop_latency_ns: deque[int] = deque(maxlen=6000)  # realtime: tension_cmd receive - its stamp
        self.timer_lateness_ns: deque[int] = deque(maxlen=6000)  # realtime sim: publish time - its grid instant
        self.published = 0  # measurements published (plant steps in realtime)
        self.measurement: Measurement | None = None
        self.backend_ok = True
        self.ready = False  # set at the end of __init__ (the drive thread may call earlier)

        qos = publisher_qos()
        sensing = self.declare(
            "sensing", "", "Sensing: ideal | realistic | realistic_tracker; empty = the scenario's `sensing` section."
        )
        self.sensing = sensing_config_from_dict(self.scenario.sensing, sensing or None)
        if self.sensing.estimated and not isinstance(self.backend, SimBackend):
            raise ConfigError(
                "parameter 'sensing': realistic sensing is simulated for backend:=sim only "
                "(a driver reports its own sensors)"
            )
        self.sensor_model = (
            SensingModel(self.scenario.robot, self.sensing, self.scenario.plant_rate)
            if self.sensing.estimated
            else None
        )
        # pose estimated: the truth goes to sim/state and state_estimator publishes `state`
        self.pub_state = self.create_publisher(
            type(state_to_msg(np.zeros(12), 0)), topics.SIM_STATE if self.sensor_model else topics.STATE, qos
        )
        self.pub_tracker = (
            self.create_publisher(PoseStamped, topics.TRACKER_POSE, qos) if self.sensing.tracker else None
        )
        self.tracker_step_stamps: dict[int, int] = {}  # plant step index -> its stamp [ns] (tracker capture stamps)
        self.pub_cables = self.create_publisher(JointState, topics.CABLE_STATES, qos)
        has_truth = isinstance(self.backend, SimBackend)
        self.pub_wrap = self.create_publisher(WrapState, topics.SIM_WRAP, qos) if has_truth else None
        self.pub_ext = (
            self.create_publisher(type(wrench_stamped_to_msg(np.zeros(6), 0)), topics.SIM_EXTERNAL_WRENCH, qos)
            if has_truth
            else None
        )
        self._frame_points: list[float] | None = None  # the frame outline of the markers (constant)
        self.pub_markers = self.create_publisher(MarkerArray, topics.MARKERS, publisher_qos(100))
        self.pub_pose = self.create_publisher(PoseStamped, topics.POSE, qos)  # the pose for RViz / Foxglove 3-D panels
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, qos) if self.mode == "lockstep" else None
        self.sub_cmd = self.create_subscription(
            CableTensions, topics.TENSION_CMD, self.on_command, subscriber_qos(self.mode)
        )
        estop_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Bool, topics.EMERGENCY_STOP, self.on_emergency_topic, estop_qos)
        self.create_service(SetBool, topics.EMERGENCY_STOP, self.on_emergency_service)
        wall = self._wall_clock()
        try:
            self.backend.start()
        except BackendError as exc:
            raise ConfigError(f"parameter 'backend' ({self.backend_name}): {exc}") from None
        self.safety.output = self.backend.initial_tensions()  # tensions the drives apply before the first write
        if self.mode == "lockstep":
            self.create_timer(0.02, self.lockstep_supervisor, clock=wall)
        elif isinstance(self.backend, SimBackend):
            self.realtime_timer = self.create_timer(self.scenario.plant_period, self.realtime_tick, clock=wall)
        else:
            self.create_timer(0.05, self.check_backend, clock=wall)
        self.create_timer(1.0, self.publish_diagnostics, clock=wall)
        self.ready = True
        watchdog_ns = self.safety.config.watchdog_timeout_ns
        watchdog = "off" if watchdog_ns is None else f"{ns_to_seconds(watchdog_ns):.3f} s"
        self.get_logger().info(
            f"plant ready: scenario '{self.scenario.name}', mode {self.mode}, backend {self.backend_name}, "
            f"{self.m} cables, {self.duration:.2f} s, watchdog {watchdog}"
        )

    def _safety_config(self) -> SafetyConfig:
        rate = self.declare(
            "max_tension_rate",
            500.0,
            "Safety: largest tension change written to the drives [N/s] per cable; 0 = no limit.",
        )
        watchdog = self.declare(
            "watchdog_timeout",
            0.1,
            "Safety (realtime only): SAFE_HOLD when no valid tension_cmd arrived for this long [s] (wall clock); "
            "0 = off.",
        )
        frequency = self.positive(
            "safe_hold.frequency",
            2.5,
            "Safety: natural frequency of the SAFE_HOLD pose PD [Hz] (stiffness I_s (2 pi f)^2).",
        )
        damping = self.positive("safe_hold.damping_ratio", 1.0, "Safety: damping ratio of the SAFE_HOLD pose PD [-].")
        for name, value in (("max_tension_rate", rate), ("watchdog_timeout", watchdog)):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"parameter '{name}': must be a number >= 0 (0 = off), got {value!r}")
        return SafetyConfig(
            max_tension_rate=float(rate) if rate > 0 else math.inf,
            watchdog_timeout_ns=seconds_to_ns(watchdog) if watchdog > 0 and self.mode == "realtime" else None,
            hold_frequency=frequency,
            hold_damping_ratio=damping,
        )

    def _input_policy(self) -> InputPolicy:
        """Lockstep: the control tick's state joined with the tension_cmd of its stamp; realtime: a
        tension_cmd is applied when it answers a state published in the last max_command_age."""
        age = self.declare(
            "max_command_age",
            0.25,
            "Realtime: apply a tension_cmd only if its stamp is that of a state published in the last this many "
            "seconds; 0 = off.",
        )
        if not isinstance(age, (int, float)) or not math.isfinite(age) or age < 0:
            raise ConfigError(f"parameter 'max_command_age': must be a number >= 0 [s] (0 = off), got {age!r}")
        tick_ns = self.period_ns * self.decimation
        return InputPolicy(
            self.mode,
            ("state", "tension_cmd"),
            source="state",
            clock_ns=self.now_ns,
            max_age_ns={"state": seconds_to_ns(age)} if age > 0 else None,
            stamps=lambda stamp: stamp % tick_ns == 0,
        )

    def now_ns(self) -> int:
        """Node clock [ns] (the time base of the realtime state stamps)."""
        return self.get_clock().now().nanoseconds

    def _operator_token(self) -> bytes:
        """Operator token that releases the e-stop (file parameter, else $CDPR_OPERATOR_TOKEN; none = latched)."""
        import os
        from pathlib import Path

        path = self.declare(
            "operator_token_file",
            "",
            "File with the operator token that releases the e-stop "
            "(empty = $CDPR_OPERATOR_TOKEN; none = the e-stop latches).",
        )
        try:
            token = (
                Path(path).read_bytes().strip() if path else os.environ.get("CDPR_OPERATOR_TOKEN", "").strip().encode()
            )
        except OSError as exc:
            raise ConfigError(f"parameter 'operator_token_file': {path}: {exc.strerror}") from None
        from rcl_interfaces.msg import ParameterDescriptor

        self.declare_parameter(
            "emergency_stop_release",
            "",
            ParameterDescriptor(
                description="Set to the operator token to release the e-stop (never stored; `cdpr estop off`)."
            ),
        )
        self.add_on_set_parameters_callback(self.on_release_request)
        return token

    def _make_backend(self, config) -> PlantBackend:
        """The backend of parameter `backend` from the registry cdpr_sim.backends.BACKENDS (every
        backend's parameters are declared, whichever runs)."""
        self.backend_name = self.declare(
            "backend",
            "sim",
            f"Plant backend: {' | '.join(BACKENDS)} (sim: PlantSimulator "
            "in this process; socket: drive gateway over TCP, realtime only).",
        )
        values = {
            p.name: (self.positive if p.positive else self.declare)(p.name, p.default, p.description)
            for p in backend_parameters()
        }
        request = BackendRequest(self.scenario, config, self.mode, values, on_measurement=self.on_drive_measurement)
        try:
            return make_backend(self.backend_name, request)
        except BackendConfigError as exc:
            raise ConfigError(str(exc)) from None

    def _wall_clock(self):
        from rclpy.clock import Clock as RclClock
        from rclpy.clock import ClockType

        return RclClock(clock_type=ClockType.STEADY_TIME)

    def close(self) -> None:
        self.backend.stop()

    def safety_now_ns(self) -> int:
        """Clock of the safety layer [ns]: wall (monotonic) in realtime, sim time in lockstep."""
        if self.policy.lockstep:
            return self.backend.step_index * self.period_ns
        return time.monotonic_ns()

    # ---- inputs -----------------------------------------------------------------------
    @locked
    def on_command(self, msg: CableTensions) -> None:
        tensions, reason = self.safety.validate(msg.tension)
        if tensions is None:
            self.reject("tension_cmd", reason)
            return
        if self.apply(self.policy.offer("tension_cmd", stamp_to_ns(msg.header.stamp), tensions)):
            if self.policy.lockstep:
                self.advance()
            else:
                self.report_transitions()

    def apply(self, steps: list[Step]) -> bool:
        """The input policy's steps: each step's command becomes current (refusals counted; stale
        realtime commands also as safety.stale_commands). Returns whether a command was applied."""
        for refusal in self.policy.take_refusals():
            if refusal.key == "tension_cmd_stale":
                self.safety.counts["stale_commands"] += 1
            self.reject(refusal.key, refusal.detail)
        for step in steps:
            if not self.policy.lockstep and step.stamp > 0:  # unstamped commands (typed by hand): no latency
                self.loop_latency_ns.append(self.now_ns() - step.stamp)
            self.safety.submit(step.inputs["tension_cmd"], self.safety_now_ns())
            self.counters["commands"] += 1
        return bool(steps)

    @locked
    def on_emergency_topic(self, msg: Bool) -> None:
        """true engages (idempotent: nothing logged or published unless the state changes);
        false is refused and counted: releasing needs the operator token."""
        if msg.data:
            if self.safety.emergency_stop(True, self.safety_now_ns()):
                self.report_transitions()
        else:
            self.counters["estop_release_refused"] += 1

    @locked
    def on_emergency_service(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        if not request.data:
            self.counters["estop_release_refused"] += 1
            response.success = False
            response.message = (
                "release refused: it needs the operator token (`cdpr estop off`, parameter "
                "emergency_stop_release); " + self.safety.state
            )
            return response
        changed = self.safety.emergency_stop(True, self.safety_now_ns())
        self.report_transitions()
        response.success = True
        response.message = f"{self.safety.state}{'' if changed else ' (unchanged)'}"
        return response

    def on_release_request(self, params):
        """Parameter emergency_stop_release: the operator token releases the e-stop. The value is
        never stored (the result is unsuccessful either way; its reason says what happened)."""
        from rcl_interfaces.msg import SetParametersResult

        for param in params:
            if param.name != "emergency_stop_release":
                continue
            if not release_authorised(self.operator_token, str(param.value)):
                self.counters["estop_release_refused"] += 1
                self.get_logger().warning(
                    "e-stop release refused: wrong or no operator token", throttle_duration_sec=1.0
                )
                return SetParametersResult(successful=False, reason="refused: wrong operator token")
            with self.lock:
                changed = self.safety.emergency_stop(False, self.safety_now_ns())
                self.report_transitions()
            return SetParametersResult(
                successful=False,
                reason=f"released: {self.safety.state}" if changed else f"not engaged: {self.safety.state}",
            )
        return SetParametersResult(successful=True)

    # ---- lockstep ---------------------------------------------------------------------
    def peers_ready(self) -> tuple[bool, str]:
        # own `state` publisher: the subscriptions DDS has matched to it (the graph may list one earlier)
        subscribers = (
            self.count_subscribers(topics.STATE) if self.sensor_model else self.pub_state.get_subscription_count()
        )
        if subscribers < self.expected_state_subscribers:
            return False, f"{subscribers}/{self.expected_state_subscribers} subscribers of state"
        if self.count_publishers(topics.TENSION_CMD) < 1:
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
                self.get_logger().error(
                    f"lockstep start timed out after {self.start_timeout:.0f} s waiting for {missing}"
                )
                self.exit_code, self.finished = 3, True
            return
        if self.waiting_stamp is not None and time.monotonic() - self.wait_since > self.command_timeout:
            self.get_logger().error(
                f"no tension_cmd stamped {self.waiting_stamp / 1e9:.2f} s within {self.command_timeout:.0f} s; "
                "is the allocator running?"
            )
            self.exit_code, self.finished = 4, True

    def advance(self) -> None:
        """Step while inputs allow: non-control steps run on; control ticks need their command.
        The messages off the command path go out once the plant waits (or the run ends)."""
        while self.started and not self.finished:
            k = self.backend.step_index
            stamp = k * self.period_ns
            if k % self.decimation == 0 and self.policy.last_stamp != stamp:  # its command has not come yet
                if self.waiting_stamp != stamp:
                    self.waiting_stamp, self.wait_since = stamp, time.monotonic()
                break
            self.waiting_stamp = None
            if k >= self.last_step:
                self.get_logger().info(f"run complete at t = {self.backend.time:.2f} s")
                self.finished = True
                break
            self.step_and_publish()
        self.publish_deferred()

    def step_and_publish(self) -> None:
        """One plant step of a simulated backend: safety -> write -> step -> publish."""
        start = time.perf_counter()
        self.backend.write_tensions(self.safety.update(self.safety_now_ns(), self.measurement.state, self.period_ns))
        self.backend.step(self.dt)
        self.step_wall.append(time.perf_counter() - start)
        self.report_transitions()
        self.publish_step()

    # ---- realtime ---------------------------------------------------------------------
    def realtime_tick(self) -> None:
        """Sim backend, 100 Hz wall timer. Simulated time is locked to the timer's grid: state k is
        stamped (node clock) at the timer instant k periods after state 0, and a callback later
        than a period (rcl skips the missed instants) first steps the missed periods unpublished
        (zero-order hold of the command, as the drives would), so a stamp difference is always the
        simulated time between two states. (Stamping with the callback's own time while stepping
        one period per callback let the controller's stamp-driven reference run ahead of the
        physics by every late or skipped callback: tracking errors of 10 mm at 0.75 m/s under load.)"""
        if self.finished:
            return  # the spin loop ends at its next turn; no step after the end
        instant = time.monotonic_ns() + self.realtime_timer.time_until_next_call() - self.period_ns  # this call's grid
        index = self.backend.step_index
        if not self.started:
            if self.stop_at_end and any(self.expected_peers) and not self.realtime_peers_ready():
                return
            self.started = True
            wall = self.get_clock().now().nanoseconds - (time.monotonic_ns() - instant)
            self.realtime_origin_ns = (instant - index * self.period_ns, wall - index * self.period_ns)  # of step 0
            self.publish_step()
            return
        missed = round((instant - self.realtime_origin_ns[0]) / self.period_ns) - index - 1
        if self.stop_at_end:
            missed = min(missed, self.last_step - index - 1)
        if missed > MAX_CATCH_UP_STEPS:  # the process was stopped (SIGSTOP, debugger): resume from now
            self.counters["realtime.resyncs"] += 1
            shift = (missed - MAX_CATCH_UP_STEPS) * self.period_ns
            self.realtime_origin_ns = (self.realtime_origin_ns[0] + shift, self.realtime_origin_ns[1] + shift)
            missed = MAX_CATCH_UP_STEPS
        for _ in range(missed):
            self.backend.write_tensions(
                self.safety.update(self.safety_now_ns(), self.measurement.state, self.period_ns)
            )
            self.backend.step(self.dt)
            self.measurement = self.backend.read()
        if missed > 0:
            self.counters["realtime.missed_periods"] += missed
        self.timer_lateness_ns.append(time.monotonic_ns() - instant)
        self.step_and_publish()
        if self.stop_at_end and self.backend.step_index >= self.last_step:
            self.get_logger().info(f"run complete at t = {self.backend.time:.2f} s")
            self.log_loop_latency()
            self.finished = True

    def realtime_peers_ready(self) -> bool:
        """A realtime run (`cdpr run`, expected_nodes given) starts its clock at step 0 once the
        stack is matched (peers_ready, as lockstep): a node that starts late, or is discovered late
        on a loaded machine, does not miss the start of the run. Exit status 3 after start_timeout."""
        ready, missing = self.peers_ready()
        if ready:
            self.get_logger().info("all peers matched; starting realtime run")
        elif time.monotonic() - self.wait_since > self.start_timeout:
            self.get_logger().error(f"realtime start timed out after {self.start_timeout:.0f} s waiting for {missing}")
            self.exit_code, self.finished = 3, True
        return ready

    @locked
    def on_drive_measurement(self) -> None:
        """Socket backend, called by the receiver thread: one cycle per new measurement frame
        (publish, safety, write)."""
        if not self.ready or self.finished or self.backend.measurement_count == self.published:
            return
        skipped = self.backend.measurement_count - self.published - 1
        if skipped > 0 and self.started:
            self.counters["measurements_skipped"] += skipped
        self.started = True
        self.published = self.backend.measurement_count - 1
        start = time.perf_counter()
        self.publish_step()
        self.backend.write_tensions(self.safety.update(self.safety_now_ns(), self.measurement.state, self.period_ns))
        self.step_wall.append(time.perf_counter() - start)
        self.report_transitions()
        if self.stop_at_end and self.published >= self.last_step + 1:
            self.get_logger().info(f"run complete after {self.published} measurements")
            self.log_loop_latency()
            self.finished = True

    def log_loop_latency(self) -> None:
        summary = self.loop_latency_summary()  # (run_node publishes the final /diagnostics report)
        if summary:
            self.get_logger().info(
                f"loop latency (tension_cmd received - its state's stamp) over {summary['samples']} commands: median "
                f"{float(summary['median_s']) * 1e3:.2f} ms, p99 {float(summary['p99_s']) * 1e3:.2f} ms, "
                f"max {float(summary['max_s']) * 1e3:.2f} ms"
            )
        lateness = summary_of_ns(self.timer_lateness_ns)
        if lateness:
            self.get_logger().info(
                f"timer lateness (step started - its grid instant) over {lateness['samples']} periods: median "
                f"{float(lateness['median_s']) * 1e3:.2f} ms, p99 {float(lateness['p99_s']) * 1e3:.2f} ms, "
                f"max {float(lateness['max_s']) * 1e3:.2f} ms; "
                f"{self.counters['realtime.missed_periods']} missed periods stepped unpublished"
            )

    @locked
    def check_backend(self) -> None:
        ok, message = self.backend.health()
        if ok != self.backend_ok:
            self.backend_ok = ok
            if ok:
                self.get_logger().info(f"backend {self.backend_name}: connection restored")
            else:
                self.counters["backend_losses"] += 1
                self.get_logger().error(f"backend {self.backend_name}: {message}")
            self.publish_diagnostics()

    def report_transitions(self) -> None:
        events = self.safety.take_events()
        for event in events:
            text = f"safety {event.previous} -> {event.state}: {event.reason}"
            if event.state == NORMAL:  # (rclpy: one severity per call site)
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)
        if events:
            self.publish_diagnostics()

    # ---- outputs ----------------------------------------------------------------------
    def stamp_now(self) -> int:
        if self.mode == "lockstep":
            return self.backend.step_index * self.period_ns
        origin = getattr(self, "realtime_origin_ns", None)
        if origin is not None:  # realtime sim: the timer grid instant of the step (realtime_tick)
            return origin[1] + self.backend.step_index * self.period_ns
        return self.get_clock().now().nanoseconds

    def diagnostics_stamp_ns(self) -> int:
        return self.stamp_now() if self.mode == "lockstep" else super().diagnostics_stamp_ns()

    def publish_step(self) -> None:
        stamp = self.stamp_now()
        if self.pub_clock is not None:
            self.later(self.pub_clock, Clock(clock=ns_to_stamp(stamp)))
        meas = self.measurement = self.backend.read()
        self.apply(self.policy.offer("state", stamp, stamp))  # lockstep: the command may be here already
        self.pub_state.publish(cdr.state_to_cdr(meas.state, stamp))  # CDR bytes: no rclpy message objects
        pose = meas.state[:6]
        self.later(self.pub_pose, lambda: cdr.pose_stamped_to_cdr(pose, stamp))
        reading = (
            meas
            if self.sensor_model is None
            else self.sensor_model.cable_reading(meas.lengths, meas.length_rates, meas.tensions)
        )
        self.pub_cables.publish(
            cdr.joint_state_to_cdr(self.cable_names, reading.lengths, reading.length_rates, reading.tensions, stamp)
        )
        if self.pub_tracker is not None:
            # stamped at capture with the stamp of the plant step it was captured at (realtime: the
            # wall-clock stamp of that step's cable_states, not the simulated time)
            step_stamps = self.tracker_step_stamps
            step_stamps[self.backend.step_index] = stamp
            step_stamps.pop(self.backend.step_index - int(10 * self.scenario.plant_rate), None)
            for sample in self.sensor_model.tracker_samples(self.backend.step_index, meas.state[:6]):
                captured = step_stamps.get(round(sample.stamp * self.scenario.plant_rate), seconds_to_ns(sample.stamp))
                self.pub_tracker.publish(pose_stamped_msg(sample.pose, captured))
        snap = self.backend.wrap_snapshot()
        if snap is not None and self.pub_wrap is not None:
            self.later(self.pub_wrap, lambda: wrap_state_cdr(snap, stamp))  # (a snapshot: built later)
            self.later(self.pub_ext, lambda: cdr.wrench_stamped_to_cdr(self.backend.external_wrench(snap.time), stamp))
        if self.published % self.marker_decimation == 0:
            self.later(self.pub_markers, self.marker_cdr(meas, snap, stamp))
        self.published += 1
        self.counters["steps"] = self.published - 1
        if not self.policy.lockstep:
            self.publish_deferred()

    def later(self, publisher, msg) -> None:
        """Queue a message off the command path (/clock, pose, ground truth, markers), or a function
        building it from values that do not change (a wrap snapshot), for publish_deferred
        (lockstep: once the plant waits for a command, so that the state and cable_states of the
        next control tick reach the controller chain first)."""
        self.deferred.append((publisher, msg))

    def publish_deferred(self) -> None:
        deferred, self.deferred = self.deferred, []
        for publisher, msg in deferred:
            publisher.publish(msg() if callable(msg) else msg)

    def marker_specs(self, meas: Measurement, snap) -> list[MarkerSpec]:
        """The markers of `markers` (marker_specs of this robot, the backend's cable paths)."""
        paths = self.backend.cable_paths()
        if paths is None:
            robot, x = self.scenario.robot, meas.state
            anchors = anchors_world(position(x), rotation_zyx(orientation(x)), robot.anchors)
            paths = [np.vstack((robot.exit_points[i], anchors[i])) for i in range(self.m)]
        obstacle = None if snap is None else snap.obstacle
        if self._frame_points is None:
            self._frame_points = frame_edges(self.scenario.robot.frame_bounds).ravel().tolist()
        return marker_specs(self.scenario.robot, meas.state, meas.tensions, paths, obstacle, self._frame_points)

    def marker_msg(self, meas: Measurement, snap, stamp: int) -> MarkerArray:
        """The MarkerArray message object of marker_cdr (the bytes published; this is their reference)."""
        return marker_array_msg(self.marker_specs(meas, snap), stamp)

    def marker_cdr(self, meas: Measurement, snap, stamp: int) -> bytes:
        """Frame, cables (wrapped paths when the backend knows them, else straight) coloured by
        the measured tensions, platform at the measured pose, obstacle (ground truth), as the CDR
        bytes of the MarkerArray (serialize_message(marker_msg(...)), without message objects)."""
        return marker_array_cdr(self.marker_specs(meas, snap), stamp)

    @locked
    def publish_diagnostics(self) -> None:
        for key, value in self.backend.diagnostics().items():
            self.set_value(key, value)
        if self.step_wall:
            self.set_value("step_time_median_s", f"{float(np.median(self.step_wall[-1000:])):.6f}")
        for key, value in self.loop_latency_summary().items():
            self.set_value(f"loop_latency.{key}", value)
        for key, value in summary_of_ns(self.timer_lateness_ns).items():
            self.set_value(f"timer_lateness.{key}", value)
        self.set_safety_diagnostics()
        super().publish_diagnostics()

    def loop_latency_summary(self) -> dict[str, str]:
        """Realtime: samples, median, p99, max [s] of tension_cmd receive time - its stamp."""
        return summary_of_ns(self.loop_latency_ns)

    def set_safety_diagnostics(self) -> None:
        """safety.* values and the node's level: ERROR for ESTOP or lost drives, WARN in SAFE_HOLD."""
        safety, now = self.safety, self.safety_now_ns()
        self.set_value("safety.state", safety.state)
        self.set_value("safety.reason", safety.reason)
        for key in (
            "commands",
            "clamped_commands",
            "rate_limited_steps",
            "rejected_commands",
            "stale_commands",
            "watchdog_trips",
            "estops",
            "hold_steps",
        ):
            self.set_value(f"safety.{key}", safety.counts[key])
        age = safety.command_age_ns(now)
        self.set_value("safety.command_age_s", "none" if age is None else f"{ns_to_seconds(age):.4f}")
        if safety.command_age_at_engage_ns is not None:
            self.set_value("safety.command_age_at_engage_s", f"{ns_to_seconds(safety.command_age_at_engage_ns):.4f}")
        pose = safety.hold_pose if safety.state != NORMAL else None
        self.set_value("safety.hold_pose", "none" if pose is None else " ".join(f"{v:.6f}" for v in pose))
        ok, message = self.backend.health()
        if not ok:
            self.set_status(DiagnosticStatus.ERROR, message)
        elif safety.state == ESTOP:
            self.set_status(DiagnosticStatus.ERROR, "emergency stop: SAFE_HOLD latched until released")
        elif safety.state == SAFE_HOLD:
            self.set_status(DiagnosticStatus.WARN, f"SAFE_HOLD: {safety.reason}")
        else:
            self.set_status(DiagnosticStatus.OK, "ok")


def main(args=None) -> None:
    sys.exit(run_node(PlantNode, args))


if __name__ == "__main__":
    main()
