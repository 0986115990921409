"""Node `controller`: output-tracking controller behind the topic contract (docs/design.md §3, §9).

Subscribes `state` (PlatformState) and `tension_bounds` (TensionBounds); publishes `wrench_cmd`
(WrenchStamped, header.stamp = stamp of the state it was computed from), `controller_status`
(ControllerStatus) and `reference` (PlatformReference), all at the control rate, and /diagnostics.
All math is in cdpr_control.controllers.controller_step.

Parameters: controller (res_iss_clf_qp | clf_qp | pid), mode (lockstep | realtime), scenario,
robot_description, config (control YAML; '' = bundled), max_state_age [s] (realtime).
- lockstep: a tick is computed for stamp t_k (k a multiple of the control decimation) once both
  state@t_k and tension_bounds@t_k have arrived (exact integer-ns match); reference time
  t = t_k = stamp_ns / 1e9 (sim time starts at 0).
- realtime: a tick is computed when a state arrives at least one control period (less half a
  plant period) after the state of the last tick, on that state and the latest bounds (so the
  state-to-command latency is the transport and compute time, not a timer phase); a wall-clock
  timer at the control rate flags a missing state (no tick for 1.5 periods) as stale;
  reference time = state stamp - stamp of the state of the first tick with fresh inputs and a
  matched wrench_cmd subscriber, less start_delay (0.5 s: the reference rests at its start while the
  first commands find their way to the plant); the reference clock also pauses while the position
  error exceeds progress_error_limit (8 mm), so a platform that is not following (commands not
  applied yet, safe hold) is not left behind by a running trajectory (not of the first state received: a
  transient-local publisher replays old history to a late subscriber, and commands sent before the allocator is matched
  are lost while the reference would run on). A paused reference is a hold of its pose (zero
  velocity and acceleration); it resumes at a rate rising from 0 to 1 over 0.5 s
  (cdpr_control.reference_clock). With start_from_first_state (default)
  the trajectory starts at rest at the position of that first state instead of the scenario's
  start (same way-points and segment durations): a controller (re)started while the platform
  rests elsewhere, e.g. held by the plant's SAFE_HOLD after a controller crash, begins with zero
  reference error and velocity instead of jumping back to the scenario start. Inputs older than
  max_state_age (against the node clock) are stale: ControllerStatus with QP_STALE_INPUT, no
  wrench command.
Malformed or non-finite inputs are rejected (counted in /diagnostics) and never used.
Fallbacks of a tick are counted as `fallback.<name>` on /diagnostics; the PID-QP's saturated ticks
(`fallback.feedback_scaled`, `fallback.gravity_hold_scaled`, `fallback.feedback_unsaturated`) also set
`last_feedback_scale` (s* of cdpr_control.controllers.saturate_feedback).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped

from cdpr_common import topics
from cdpr_common.cdr import (
    bounds_from_cdr,
    controller_status_to_cdr,
    reference_to_cdr,
    state_from_cdr,
    wrench_stamped_to_cdr,
)
from cdpr_common.dynamic_params import DynamicParameters, finite_vector, non_negative, positive
from cdpr_common.messages import NS_PER_S, ns_to_stamp, seconds_to_ns, wrench_to_msg
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, sensor_subscriber_qos, subscriber_qos
from cdpr_common.policy import InputPolicy
from cdpr_model.timebase import ns_to_seconds
from cdpr_model.types import position
from cdpr_msgs.msg import ControllerStatus, PlatformReference, PlatformState, TensionBounds

from .controllers import (
    CONTROLLER_NAMES,
    QP_STALE_INPUT,
    ControlConfigError,
    ControlOutput,
    controller_step,
    load_control_config,
    make_controller,
)
from .goals import PoseSegment
from .reference_clock import ClockedPath, Path, ReferenceClock
from .trajectory import Trajectory

BUFFER_LIMIT = 256  # lockstep: inputs kept while waiting for their partner


def controller_status_msg(name: str, out, stamp: int) -> ControllerStatus:
    """ControlOutput -> cdpr_msgs/ControllerStatus stamped `stamp` [ns]."""
    msg = ControllerStatus()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.controller = name
    msg.lyapunov, msg.lyapunov_rate = float(out.lyapunov), float(out.lyapunov_rate)
    msg.lyapunov_bound, msg.slack = float(out.lyapunov_bound), float(out.slack)
    msg.error = [float(v) for v in out.error]
    msg.qp_status = int(out.qp_status)
    msg.solve_time = float(out.solve_time)
    msg.tension_proposal = [float(v) for v in out.tensions_proposal]
    msg.wrench = wrench_to_msg(out.wrench)
    msg.iterations = int(out.iterations)
    return msg


def controller_status_cdr(name: str, out, stamp: int) -> bytes:
    """ControlOutput -> serialized cdpr_msgs/ControllerStatus (decodes to controller_status_msg)."""
    return controller_status_to_cdr(
        name,
        stamp,
        lyapunov=out.lyapunov,
        lyapunov_rate=out.lyapunov_rate,
        lyapunov_bound=out.lyapunov_bound,
        slack=out.slack,
        error=out.error,
        qp_status=out.qp_status,
        solve_time=out.solve_time,
        tension_proposal=out.tensions_proposal,
        wrench=out.wrench,
        iterations=out.iterations,
    )


def reference_msg(y_d, yd_dot, yd_ddot, stamp: int) -> PlatformReference:
    """Reference sample (6,) x 3 -> cdpr_msgs/PlatformReference stamped `stamp` [ns]."""
    msg = PlatformReference()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.pose = [float(v) for v in y_d]
    msg.velocity = [float(v) for v in yd_dot]
    msg.acceleration = [float(v) for v in yd_ddot]
    return msg


class ControllerNode(CdprNode):
    """Thin ROS wrapper around controller_step()."""

    def __init__(self, **node_options: Any) -> None:
        """node_options: rclpy Node keywords (cli_args, use_global_arguments...; cdpr_common.container)."""
        super().__init__("controller", namespace="/cdpr", **node_options)
        name = self.declare("controller", CONTROLLER_NAMES[0], f"Controller: {' | '.join(CONTROLLER_NAMES)}.")
        if name not in CONTROLLER_NAMES:
            raise ConfigError(f"parameter 'controller': must be one of {', '.join(CONTROLLER_NAMES)}, got '{name}'")
        self.mode = self.declare_mode()
        self.scenario = self.declare_scenario()
        config_path = self.declare(
            "config", "", "Control gains YAML (cdpr_control/config/control.yaml layout); empty = bundled."
        )
        try:
            self.config = load_control_config(config_path)
        except ControlConfigError as exc:
            raise ConfigError(f"parameter 'config': {exc}") from None
        self.dynamic = DynamicParameters(self)
        self.dynamic.declare(
            "max_state_age",
            0.05,
            "Realtime: inputs older than this [s] are stale (no command).",
            positive,
            lambda v: setattr(self, "max_state_age", float(v)),
        )
        self.start_delay = float(
            self.declare(
                "start_delay",
                0.5,
                "Realtime: the reference stays at its start (at rest) for this long [s] after the first tick, "
                "so that the first commands reach the plant (discovery) before the trajectory moves.",
            )
        )
        if not self.start_delay >= 0.0:
            raise ConfigError(f"parameter 'start_delay': must be >= 0 s, got {self.start_delay!r}")
        self.dynamic.declare(
            "progress_error_limit",
            0.008,
            "Realtime: the reference clock pauses while the position error exceeds this [m] "
            "(a platform that does not follow, e.g. held by the plant's safe hold, is not left behind); "
            "0 = never pause.",
            non_negative,
            lambda v: setattr(self, "progress_error_limit", float(v)),
        )
        self.reference_clock = ReferenceClock(0.0)  # realtime reference time and its pause
        self.last_position_error = 0.0
        self.start_from_first_state = bool(
            self.declare(
                "start_from_first_state",
                True,
                "Realtime: the trajectory starts at the position of the state of the first control tick "
                "(a restarted controller does not jump back to the scenario start); "
                "false = the scenario's start position.",
            )
        )
        self.wait_for_goals = bool(
            self.declare(
                "wait_for_goals",
                False,
                "Realtime: no scenario trajectory; hold the first state's pose and wait for MoveTo goals "
                "(action move_to; goals are served in realtime with or without this).",
            )
        )
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.controller = make_controller(name, self.robot, self.config, self.scenario.control_period)
        self.trajectory = Trajectory.from_scenario(self.scenario)
        self.control_period_ns = self.scenario.control_decimation * seconds_to_ns(self.scenario.plant_period)
        if name == "pid":
            self._declare_pid_gains()
        self._warn_sampling_limit(name)

        qos = publisher_qos()
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.WRENCH_CMD, qos)
        self.pub_status = self.create_publisher(ControllerStatus, topics.CONTROLLER_STATUS, qos)
        self.pub_reference = self.create_publisher(PlatformReference, topics.REFERENCE, qos)
        sub_qos = subscriber_qos(self.mode)
        # raw CDR inputs and outputs (cdpr_common.cdr): no rclpy message objects on the command path
        self.subscribe_input(PlatformState, topics.STATE, state_from_cdr, self.offer, sensor_subscriber_qos(self.mode))
        self.subscribe_input(TensionBounds, topics.TENSION_BOUNDS, bounds_from_cdr, self.offer, sub_qos, self.m)
        self.last_tick_ns = -1
        self.last_tick_wall_ns = 0
        self.plant_period_ns = seconds_to_ns(self.scenario.plant_period)
        self.first_state_ns: int | None = None
        self.solve_times: list[float] = []
        # lockstep: state@t_k and tension_bounds@t_k of the control ticks; realtime: a tick when a state
        # arrives one control period (less half a plant period) after the last tick's, on the newest
        # bounds; state or bounds older than max_state_age (or an old state): stale, status only
        self.policy = InputPolicy(
            self.mode,
            ("state", "tension_bounds"),
            clock_ns=lambda: self.get_clock().now().nanoseconds,
            max_age_ns=seconds_to_ns(self.max_state_age),
            min_interval_ns=self.control_period_ns - self.plant_period_ns // 2,
            stamps=lambda stamp: stamp % self.control_period_ns == 0,
            newest=("tension_bounds",),
            old_is_stale=True,
            limit=BUFFER_LIMIT,
        )
        if not self.policy.lockstep:
            from rclpy.clock import Clock, ClockType

            self.create_timer(
                self.scenario.control_period,
                self.supervise,
                clock=Clock(clock_type=ClockType.STEADY_TIME),
            )
        self.goals = None
        if self.mode == "realtime":
            from .move_to_server import MoveToServer

            self.goals = MoveToServer(self)
        self.start_diagnostics()
        self.get_logger().info(
            f"controller '{name}' ready: scenario '{self.scenario.name}', mode {self.mode}, config {self.config.source}"
        )

    def _declare_pid_gains(self) -> None:
        """PID gains per axis (x, y, z, roll, pitch, yaw) as dynamic parameters pid.kp/ki/kd."""
        from dataclasses import replace

        for key, unit, strict in (("kp", "1/s^2", True), ("ki", "1/s^3", False), ("kd", "1/s", True)):

            def apply(value, key=key) -> None:
                self.controller.gains = replace(self.controller.gains, **{key: np.asarray(value, dtype=float)})

            self.dynamic.declare(
                f"pid.{key}",
                [float(v) for v in getattr(self.controller.gains, key)],
                f"PID gain {key} [{unit}] per axis x, y, z, roll, pitch, yaw (default: the control YAML).",
                finite_vector(6, 0.0, strict),
                apply,
            )

    def _trajectory_from(self, position: np.ndarray) -> Trajectory:
        """The scenario's trajectory re-started at rest at `position` [m]."""
        points = self.trajectory.points.copy()
        points[0] = position
        self.get_logger().info(f"trajectory starts at the first state's position {np.round(position, 4).tolist()} m")
        return Trajectory(points, self.trajectory.durations, self.trajectory.orientation)

    def _warn_sampling_limit(self, name: str) -> None:
        gains = self.config.res_iss_clf_qp if name == "res_iss_clf_qp" else None
        if gains is None or gains.epsilon_bar is None:
            return
        period = self.control_period_ns * 1e-9
        limit = float(self.controller.clf.p[6, 6]) * period  # ISS damping 2 p22 / eps_bar < 2 / T_c
        if gains.epsilon_bar <= limit:
            self.get_logger().warning(
                f"epsilon_bar {gains.epsilon_bar} <= p22 T_c = {limit:.3f}: the ISS damping "
                f"exceeds the sampled-data stability limit at {1 / period:.0f} Hz"
            )

    # ---- inputs -----------------------------------------------------------------------
    def offer(self, name: str, stamp: int, value) -> None:
        """Input policy -> a tick for every step (lockstep: reference time t_k; realtime: the
        node's reference clock); stale steps: a QP_STALE_INPUT status, no command."""
        steps = self.policy.offer(name, stamp, value)
        self.policy.take_refusals()  # lockstep: non-tick or repeated stamps are simply not ticks
        for step in steps:
            if step.stale is not None:
                self.report_stale(step.stamp, step.stale)
            elif self.policy.lockstep:
                lower, upper = step.inputs["tension_bounds"]
                self.last_tick_ns = step.stamp
                self.run_tick(step.stamp, ns_to_seconds(step.stamp), step.inputs["state"], lower, upper)
            else:
                self.realtime_tick(step.stamp, step.inputs["state"], step.inputs["tension_bounds"])

    # ---- ticks --------------------------------------------------------------------------

    def report_stale(self, stamp: int, why: str) -> None:
        """Realtime: inputs missing or too old: no command, a QP_STALE_INPUT status, counted."""
        self.counters["stale_inputs"] += 1
        self.set_status(DiagnosticStatus.WARN, f"{why}; no command")
        self.pub_status.publish(controller_status_to_cdr(self.controller.name, stamp, qp_status=QP_STALE_INPUT))

    def supervise(self) -> None:
        """Realtime watchdog at the control rate: flags a missing state (no tick for 1.5 periods)."""
        if self.first_state_ns is None:
            return
        now = self.get_clock().now().nanoseconds
        silent = now - self.last_tick_wall_ns
        if silent > 1.5 * self.control_period_ns:
            self.report_stale(now, f"missing state: none fresh for {silent / NS_PER_S:.3f} s")

    def realtime_tick(self, stamp: int, state: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> None:
        """A fresh realtime step: starts or advances the reference clock, then ticks."""
        lower, upper = bounds
        now = self.get_clock().now().nanoseconds
        if self.first_state_ns is None and self.pub_wrench.get_subscription_count() == 0:
            self.set_status(
                DiagnosticStatus.WARN, "waiting for a wrench_cmd subscriber (allocator) before starting the trajectory"
            )
            return
        self.set_status(DiagnosticStatus.OK, "ok")
        if self.first_state_ns is None:
            self.first_state_ns = stamp
            self.reference_clock = ReferenceClock(-self.start_delay)
            if self.wait_for_goals:
                self.trajectory = PoseSegment.hold(state[0:6])
            elif self.start_from_first_state:
                self.trajectory = self._trajectory_from(position(state))
        elif self.reference_clock.advance(
            (stamp - self.last_tick_ns) / NS_PER_S, self.last_position_error, self.progress_error_limit
        ):  # the platform does not follow (commands not applied yet, held, blocked): hold, wait for it
            self.counters["reference_paused"] += 1
        self.last_tick_ns = stamp
        self.last_tick_wall_ns = now
        path = ClockedPath(self.trajectory, self.reference_clock)
        out = self.run_tick(stamp, max(0.0, self.reference_clock.time), state, lower, upper, path)
        self.last_position_error = float(np.linalg.norm(out.error[0:3]))
        if self.goals is not None:
            self.goals.on_tick(self.last_position_error, float(np.linalg.norm(out.error[3:6])))

    @property
    def reference_time(self) -> float:
        """Realtime: the reference clock's time [s] (cdpr_control.reference_clock; MoveToServer)."""
        return self.reference_clock.time

    def run_tick(
        self,
        stamp: int,
        t: float,
        state: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        path: Path | None = None,
    ) -> ControlOutput:
        """One tick at reference time t [s] on `path` (default: the trajectory; realtime: ClockedPath)."""
        path = self.trajectory if path is None else path
        step = controller_step(self.controller, self.robot, path, t, state, lower, upper)
        out = step.output
        self.pub_wrench.publish(wrench_stamped_to_cdr(out.wrench, stamp))  # the command first
        self.pub_status.publish(controller_status_cdr(self.controller.name, out, stamp))
        self.pub_reference.publish(reference_to_cdr(step.y_d, step.yd_dot, step.yd_ddot, stamp))
        self.counters["ticks"] += 1
        if out.fallback:
            self.counters[f"fallback.{out.fallback}"] += 1
            if out.feedback_scale != 1.0:  # the PID-QP's saturated feedback (NaN: no producible base)
                self.set_value("last_feedback_scale", f"{out.feedback_scale:.6f}")
        self.solve_times.append(out.solve_time)
        if len(self.solve_times) >= 500:
            self.set_value("solve_time_median_s", f"{float(np.median(self.solve_times)):.6f}")
            self.solve_times.clear()
        return out


def main(args=None) -> None:
    sys.exit(run_node(ControllerNode, args))


if __name__ == "__main__":
    main()
