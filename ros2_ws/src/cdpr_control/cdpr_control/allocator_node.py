"""Node `allocator`: tension distribution (1) behind the topic contract (docs/design.md §3, §7, §9).

Subscribes `state`, `tension_bounds` and `wrench_cmd`; publishes `tension_cmd` (CableTensions,
header.stamp = the wrench command's stamp = the stamp of the state it was computed from) and
/diagnostics. The math is TensionAllocator.allocate_at (W from the measured pose).

Parameters: mode, scenario, robot_description, config (control YAML, section `allocator`;
'' = bundled), max_command_age [s] and max_state_age [s] (realtime).
- lockstep: tensions for stamp t_k once state@t_k, tension_bounds@t_k and wrench_cmd@t_k have
  arrived (exact integer-ns match).
- realtime: on each wrench_cmd, the state with the command's stamp (else the latest) and the
  latest bounds are used. A command more than max_command_age older than the latest bounds or
  state is refused (counted, no tensions): it was computed without knowing the bounds in force.
  A timer at the control rate reports a missing state (newest older than max_state_age against
  the node clock) on /diagnostics; commands are refused while it lasts.
Malformed or non-finite inputs are rejected (counted in /diagnostics) and never used. Infeasible
wrenches are allocated by bounded least squares (docs/design.md §7), or, with control.yaml
`allocator.infeasible_fallback: scaled`, by the scaled fallback (w_hold + s dw, s the largest
producible scale of the part beyond the gravity hold; least squares when even the hold is
infeasible; cdpr_control.allocator); flagged in diagnostics (`last_wrench_scale` = s: 1 exact, NaN
least squares); tensions always stay within the bounds.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped

from cdpr_common import topics
from cdpr_common.cdr import bounds_from_cdr, state_from_cdr, tensions_to_cdr, wrench_from_cdr
from cdpr_common.messages import seconds_to_ns
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, sensor_subscriber_qos, subscriber_qos
from cdpr_common.policy import InputPolicy
from cdpr_msgs.msg import CableTensions, PlatformState, TensionBounds

from .allocator import ALLOCATION_SCALED, TensionAllocator
from .controllers import ControlConfigError, load_control_config

BUFFER_LIMIT = 256  # inputs kept while waiting for their partners
OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN  # per step: rclpy's constants are metaclass properties


class AllocatorNode(CdprNode):
    """Thin ROS wrapper around TensionAllocator."""

    def __init__(self, **node_options: Any) -> None:
        """node_options: rclpy Node keywords (cli_args, use_global_arguments...; cdpr_common.container)."""
        super().__init__("allocator", namespace="/cdpr", **node_options)
        self.mode = self.declare_mode()
        self.scenario = self.declare_scenario()
        config_path = self.declare("config", "", "Control YAML whose `allocator` section is used; empty = bundled.")
        try:
            config = load_control_config(config_path)
        except ControlConfigError as exc:
            raise ConfigError(f"parameter 'config': {exc}") from None
        self.max_command_age = self.positive(
            "max_command_age",
            0.03,
            "Realtime: refuse a wrench_cmd older than the latest bounds/state by more than this [s].",
        )
        self.max_state_age = self.positive(
            "max_state_age", 0.05, "Realtime: a newest state older than this [s] is missing: reported, no tensions."
        )
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.allocator = TensionAllocator.for_robot(self.robot, config.allocator)
        self.pub_tensions = self.create_publisher(CableTensions, topics.TENSION_CMD, publisher_qos())
        sub_qos = subscriber_qos(self.mode)
        # raw CDR inputs and output (cdpr_common.cdr): no rclpy message objects on the command path
        self.subscribe_input(PlatformState, topics.STATE, state_from_cdr, self.offer, sensor_subscriber_qos(self.mode))
        self.subscribe_input(TensionBounds, topics.TENSION_BOUNDS, bounds_from_cdr, self.offer, sub_qos, self.m)
        self.subscribe_input(WrenchStamped, topics.WRENCH_CMD, wrench_from_cdr, self.on_wrench, sub_qos)
        # lockstep: state, bounds and wrench_cmd of one stamp; realtime: on each wrench_cmd, the state of
        # its stamp (else the newest) and the newest bounds; newest state older than max_state_age: no
        # tensions; a command older than the newest state/bounds by max_command_age: refused
        self.policy = InputPolicy(
            self.mode,
            ("wrench_cmd", "state", "tension_bounds"),
            clock_ns=self.now_ns,
            max_age_ns={"state": seconds_to_ns(self.max_state_age)},
            max_lag_ns=seconds_to_ns(self.max_command_age),
            newest=("tension_bounds",),
            limit=BUFFER_LIMIT,
        )
        self.last_done_ns = -1
        if not self.policy.lockstep:
            from rclpy.clock import Clock, ClockType

            period = self.scenario.control_period
            self.create_timer(period, self.supervise, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.last_result: Any = None  # the last allocation (TensionAllocator result)
        self.diagnostic_values = self.step_values
        self.start_diagnostics()
        self.get_logger().info(f"allocator ready: scenario '{self.scenario.name}', mode {self.mode}")

    # ---- inputs -----------------------------------------------------------------------
    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def on_wrench(self, name: str, stamp: int, wrench: np.ndarray) -> None:
        """A decoded wrench_cmd: refused unless newer than the last allocated command."""
        if stamp <= self.last_done_ns:
            self.reject("wrench_cmd_stamp", f"stamp {stamp} ns not newer than the last allocated command")
            return
        self.offer(name, stamp, wrench)

    def offer(self, name: str, stamp: int, value) -> None:
        """Input policy -> allocate and publish every step (stale steps: refused, counted)."""
        steps = self.policy.offer(name, stamp, value)
        self.count_refusals(self.policy)
        for step in steps:
            if step.stale is not None:
                self.reject("wrench_cmd_missing_state", f"missing state: {step.stale}")
                continue
            lower, upper = step.inputs["tension_bounds"]
            self.publish(step.stamp, step.inputs["state"], step.inputs["wrench_cmd"], lower, upper)

    # ---- allocation ---------------------------------------------------------------------
    def supervise(self) -> None:
        """Realtime timer: report a missing state (newest older than max_state_age) while commanding."""
        age = self.policy.newest_age_ns("state")
        if self.last_done_ns >= 0 and (age is None or age * 1e-9 > self.max_state_age):
            why = "none received yet" if age is None else f"newest is {age * 1e-9:.3f} s old"
            self.counters["missing_state"] += 1
            self.set_status(WARN, f"missing state: {why}; no tensions commanded")

    def publish(self, stamp: int, state: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        result = self.allocator.allocate_at(self.robot, state, wrench, lower, upper)
        self.last_done_ns = stamp
        self.pub_tensions.publish(tensions_to_cdr(result.tensions, stamp))  # first
        self.counters["allocations"] += 1
        if result.feasible:
            self.set_status(OK, "ok")
        else:
            self.counters["infeasible_wrench"] += 1
            how = f"scaled, s = {result.scale:.3g}" if result.status == ALLOCATION_SCALED else "least squares"
            self.set_status(
                WARN,
                f"wrench infeasible within the bounds at t = {stamp * 1e-9:.2f} s "
                f"({how}, error {result.wrench_error:.3g})",
            )
        self.last_result = result  # its diagnostic values: step_values, when diagnostics are published

    def step_values(self) -> None:
        """The last allocation's values for /diagnostics."""
        result = self.last_result
        if result is None:
            return
        self.set_value("last_wrench_error", f"{result.wrench_error:.3e}")
        self.set_value("last_solve_time_s", f"{result.solve_time:.6f}")
        self.set_value("last_wrench_scale", f"{result.scale:.6f}")


def main(args=None) -> None:
    sys.exit(run_node(AllocatorNode, args))


if __name__ == "__main__":
    main()
