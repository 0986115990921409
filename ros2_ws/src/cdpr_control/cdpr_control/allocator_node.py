"""Node `allocator`: tension distribution (1) behind the topic contract (DESIGN sections 3, 7, 9).

Subscribes `state`, `tension_bounds` and `wrench_cmd`; publishes `tension_cmd` (CableTensions,
header.stamp = the wrench command's stamp = the stamp of the state it was computed from) and
/diagnostics. The math is TensionAllocator.allocate_at (W from the measured pose).

Parameters: mode, scenario, robot_description, config (control YAML, section `allocator`;
'' = bundled), max_command_age [s] (realtime).
- lockstep: tensions for stamp t_k once state@t_k, tension_bounds@t_k and wrench_cmd@t_k have
  arrived (exact integer-ns match).
- realtime: on each wrench_cmd, the state with the command's stamp (else the latest) and the
  latest bounds are used. A command more than max_command_age older than the latest bounds or
  state is refused (counted, no tensions): it was computed without knowing the bounds in force.
Malformed or non-finite inputs are rejected (counted in /diagnostics) and never used. Infeasible
wrenches are allocated by bounded least squares (flagged in diagnostics); tensions always stay
within the bounds.
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped

from cdpr_common.messages import (
    InvalidMessage, bounds_from_msg, stamp_to_ns, state_from_msg, tensions_to_msg, wrench_from_msg,
)
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos
from cdpr_msgs.msg import CableTensions, PlatformState, TensionBounds

from .allocator import TensionAllocator
from .controllers import ControlConfigError, load_control_config

BUFFER_LIMIT = 256  # inputs kept while waiting for their partners


class AllocatorNode(CdprNode):
    """Thin ROS wrapper around TensionAllocator."""

    def __init__(self) -> None:
        super().__init__("allocator", namespace="/cdpr")
        self.mode = self.declare_mode()
        self.scenario = self.declare_scenario()
        config_path = self.declare("config", "", "Control YAML whose `allocator` section is used; empty = bundled.")
        try:
            config = load_control_config(config_path)
        except ControlConfigError as exc:
            raise ConfigError(f"parameter 'config': {exc}") from None
        self.max_command_age = self.positive(
            "max_command_age", 0.03, "Realtime: refuse a wrench_cmd older than the latest bounds/state by more than this [s].")
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.allocator = TensionAllocator(config.allocator)
        self.pub_tensions = self.create_publisher(CableTensions, "tension_cmd", publisher_qos())
        sub_qos = subscriber_qos(self.mode)
        self.create_subscription(PlatformState, "state", self.on_state, sub_qos)
        self.create_subscription(TensionBounds, "tension_bounds", self.on_bounds, sub_qos)
        self.create_subscription(WrenchStamped, "wrench_cmd", self.on_wrench, sub_qos)
        self.states: dict[int, np.ndarray] = {}
        self.bounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.wrenches: dict[int, np.ndarray] = {}
        self.last_done_ns = -1
        self.start_diagnostics()
        self.get_logger().info(f"allocator ready: scenario '{self.scenario.name}', mode {self.mode}")

    # ---- inputs -----------------------------------------------------------------------
    def on_state(self, msg: PlatformState) -> None:
        try:
            state = state_from_msg(msg)
        except InvalidMessage as exc:
            self.reject("state", str(exc))
            return
        self._store(self.states, stamp_to_ns(msg.header.stamp), state)

    def on_bounds(self, msg: TensionBounds) -> None:
        try:
            bounds = bounds_from_msg(msg, self.m)
        except InvalidMessage as exc:
            self.reject("tension_bounds", str(exc))
            return
        self._store(self.bounds, stamp_to_ns(msg.header.stamp), bounds)

    def on_wrench(self, msg: WrenchStamped) -> None:
        try:
            wrench = wrench_from_msg(msg.wrench, "wrench_cmd.wrench")
        except InvalidMessage as exc:
            self.reject("wrench_cmd", str(exc))
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp <= self.last_done_ns:
            self.reject("wrench_cmd_stamp", f"stamp {stamp} ns not newer than the last allocated command")
            return
        if self.mode == "realtime":
            self.realtime_allocate(stamp, wrench)
            return
        self._store(self.wrenches, stamp, wrench)

    def _store(self, store: dict, stamp: int, value) -> None:
        if stamp <= self.last_done_ns and self.mode == "lockstep":
            return
        store[stamp] = value
        if len(store) > BUFFER_LIMIT:
            del store[min(store)]
        if self.mode == "lockstep":
            self.try_allocate(stamp)

    # ---- allocation ---------------------------------------------------------------------
    def try_allocate(self, stamp: int) -> None:
        if stamp not in self.states or stamp not in self.bounds or stamp not in self.wrenches:
            return
        state, (lower, upper), wrench = self.states[stamp], self.bounds[stamp], self.wrenches[stamp]
        self.states = {s: v for s, v in self.states.items() if s > stamp}
        self.bounds = {s: v for s, v in self.bounds.items() if s > stamp}
        self.wrenches = {s: v for s, v in self.wrenches.items() if s > stamp}
        self.publish(stamp, state, wrench, lower, upper)

    def realtime_allocate(self, stamp: int, wrench: np.ndarray) -> None:
        if not self.states or not self.bounds:
            self.reject("wrench_cmd_no_inputs", "no valid state or tension_bounds yet")
            return
        bounds_stamp = max(self.bounds)
        newest = max(bounds_stamp, max(self.states))
        if (newest - stamp) * 1e-9 > self.max_command_age:
            self.reject("wrench_cmd_stale", f"command {(newest - stamp) * 1e-9:.3f} s older than the latest bounds/state")
            return
        state = self.states.get(stamp, self.states[max(self.states)])
        lower, upper = self.bounds[bounds_stamp]
        self.states = {s: v for s, v in self.states.items() if s >= stamp}
        self.bounds = {bounds_stamp: self.bounds[bounds_stamp]}
        self.publish(stamp, state, wrench, lower, upper)

    def publish(self, stamp: int, state: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        result = self.allocator.allocate_at(self.robot, state, wrench, lower, upper)
        self.last_done_ns = stamp
        self.pub_tensions.publish(tensions_to_msg(result.tensions, stamp))
        self.counters["allocations"] += 1
        if not result.feasible:
            self.counters["infeasible_wrench"] += 1
            self.set_status(DiagnosticStatus.WARN, f"wrench infeasible within the bounds at t = {stamp * 1e-9:.2f} s "
                                                   f"(least squares, error {result.wrench_error:.3g})")
        self.set_value("last_wrench_error", f"{result.wrench_error:.3e}")
        self.set_value("last_solve_time_s", f"{result.solve_time:.6f}")


def main(args=None) -> None:
    sys.exit(run_node(AllocatorNode, args))


if __name__ == "__main__":
    main()
