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
wrenches are allocated by bounded least squares (flagged in diagnostics); tensions always stay
within the bounds.
"""
from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped

from cdpr_common.messages import (
    bounds_from_msg, stamp_to_ns, state_from_msg, tensions_to_msg, wrench_from_msg,
)
from cdpr_common.lockstep import StampJoin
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
        self.max_state_age = self.positive(
            "max_state_age", 0.05, "Realtime: a newest state older than this [s] is missing: reported, no tensions.")
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.allocator = TensionAllocator(config.allocator)
        self.pub_tensions = self.create_publisher(CableTensions, "tension_cmd", publisher_qos())
        sub_qos = subscriber_qos(self.mode)
        self.create_subscription(PlatformState, "state", self.on_state, sub_qos)
        self.create_subscription(TensionBounds, "tension_bounds", self.on_bounds, sub_qos)
        self.create_subscription(WrenchStamped, "wrench_cmd", self.on_wrench, sub_qos)
        self.states: dict[int, np.ndarray] = {}  # realtime: recent states by stamp
        self.bounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # realtime: the latest bounds
        self.join = StampJoin(("state", "tension_bounds", "wrench_cmd"), BUFFER_LIMIT)  # lockstep
        self.last_done_ns = -1
        if self.mode == "realtime":
            from rclpy.clock import Clock, ClockType

            period = self.scenario.plant_period * self.scenario.control_decimation
            self.create_timer(period, self.supervise, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.start_diagnostics()
        self.get_logger().info(f"allocator ready: scenario '{self.scenario.name}', mode {self.mode}")

    # ---- inputs -----------------------------------------------------------------------
    def on_state(self, msg: PlatformState) -> None:
        state = self.accept("state", state_from_msg, msg)
        if state is None:
            return
        self._store("state", self.states, stamp_to_ns(msg.header.stamp), state)

    def on_bounds(self, msg: TensionBounds) -> None:
        bounds = self.accept("tension_bounds", bounds_from_msg, msg, self.m)
        if bounds is None:
            return
        self._store("tension_bounds", self.bounds, stamp_to_ns(msg.header.stamp), bounds)

    def on_wrench(self, msg: WrenchStamped) -> None:
        wrench = self.accept("wrench_cmd", wrench_from_msg, msg.wrench, "wrench_cmd.wrench")
        if wrench is None:
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp <= self.last_done_ns:
            self.reject("wrench_cmd_stamp", f"stamp {stamp} ns not newer than the last allocated command")
            return
        if self.mode == "realtime":
            self.realtime_allocate(stamp, wrench)
            return
        self._store("wrench_cmd", None, stamp, wrench)

    def _store(self, name: str, store: dict | None, stamp: int, value) -> None:
        if self.mode == "lockstep":
            # only control-tick stamps complete (a wrench exists for those alone)
            for done, inputs in self.join.add(name, stamp, value):
                lower, upper = inputs["tension_bounds"]
                self.publish(done, inputs["state"], inputs["wrench_cmd"], lower, upper)
            return
        if name == "state":
            store[stamp] = value
            if len(store) > BUFFER_LIMIT:
                del store[min(store)]
        elif store is not None:
            store.clear()
            store[stamp] = value

    # ---- allocation ---------------------------------------------------------------------
    def state_missing(self) -> str | None:
        """Realtime: why the newest state cannot be used (None when it is fresh)."""
        if not self.states:
            return "missing state: none received yet"
        age = (self.get_clock().now().nanoseconds - max(self.states)) * 1e-9
        return f"missing state: newest is {age:.3f} s old" if age > self.max_state_age else None

    def supervise(self) -> None:
        why = self.state_missing()
        if why is not None and self.last_done_ns >= 0:
            self.counters["missing_state"] += 1
            self.set_status(DiagnosticStatus.WARN, f"{why}; no tensions commanded")

    def realtime_allocate(self, stamp: int, wrench: np.ndarray) -> None:
        if not self.states or not self.bounds:
            self.reject("wrench_cmd_no_inputs", "no valid state or tension_bounds yet")
            return
        why = self.state_missing()
        if why is not None:
            self.reject("wrench_cmd_missing_state", why)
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
        if result.feasible:
            self.set_status(DiagnosticStatus.OK, "ok")
        else:
            self.counters["infeasible_wrench"] += 1
            self.set_status(DiagnosticStatus.WARN, f"wrench infeasible within the bounds at t = {stamp * 1e-9:.2f} s "
                                                   f"(least squares, error {result.wrench_error:.3g})")
        self.set_value("last_wrench_error", f"{result.wrench_error:.3e}")
        self.set_value("last_solve_time_s", f"{result.solve_time:.6f}")


def main(args=None) -> None:
    sys.exit(run_node(AllocatorNode, args))


if __name__ == "__main__":
    main()
