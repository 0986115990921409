"""Node `tension_manager` (namespace /cdpr): collision + state -> tension_bounds (docs/design.md §3, §7, §9).

Subscribes `collision` (cdpr_msgs/CollisionEvent) and `state` (cdpr_msgs/PlatformState);
publishes `tension_bounds` (cdpr_msgs/TensionBounds) for every plant step, stamped with the
state's stamp, and /diagnostics. All math is in cdpr_collision.bounds.

Lockstep: step t_k uses collision@t_k and state@t_k only (exact integer-ns stamps). A malformed
input is rejected (counted, never applied): a bad collision message is replaced by the last
valid detection, a bad state by the last valid state (the start pose before any), so that
tension_bounds@t_k is still published and the lockstep chain keeps going. Realtime: computed on
every collision message with the latest state.

Parameters: scenario / robot_description, mode, config_file and every field of the `manager`
section of the collision YAML (e.g. -p feasibility_margin:=3.0).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from cdpr_common import topics
from cdpr_common.cdr import bounds_to_cdr, state_from_cdr
from cdpr_common.node import CdprNode, publisher_qos, run_node, sensor_subscriber_qos, subscriber_qos
from cdpr_common.policy import InputPolicy
from cdpr_msgs.msg import CollisionEvent, PlatformState, TensionBounds

from .bounds import PHASE_NAMES, ManagerConfig, TensionBoundManager
from .detector import DetectionOutput, InvalidInput
from .detector_node import declare_config, detection_from_cdr

OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN  # per step: rclpy's constants are metaclass properties


class TensionManagerNode(CdprNode):
    """Thin wrapper around TensionBoundManager."""

    def __init__(self, **node_options: Any) -> None:
        """node_options: rclpy Node keywords (cli_args, use_global_arguments...; cdpr_common.container)."""
        super().__init__("tension_manager", namespace="/cdpr", **node_options)
        self.scenario = self.declare_scenario()
        self.mode = self.declare_mode()
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.config = declare_config(self, ManagerConfig, "manager")
        self.manager = TensionBoundManager(
            self.robot,
            self.config,  # held-interval bound over one control period
            self.scenario.control_period,
        )
        self.pub = self.create_publisher(TensionBounds, topics.TENSION_BOUNDS, publisher_qos())
        qos = subscriber_qos(self.mode)
        # raw CDR inputs and output (cdpr_common.cdr); a rejected input still offers its stamp (held step)
        self.subscribe_input(
            CollisionEvent, topics.COLLISION, detection_from_cdr, self.offer, qos, self.m, keep_rejected=True
        )
        state_qos = sensor_subscriber_qos(self.mode)
        self.subscribe_input(PlatformState, topics.STATE, state_from_cdr, self.offer, state_qos, keep_rejected=True)
        self.last_ns = -1
        self.last_detection = DetectionOutput.none(self.m)
        self.last_state = np.concatenate((self.scenario.start_position, self.scenario.start_orientation, np.zeros(6)))
        # lockstep: collision@t_k and state@t_k; realtime: on each collision, the state of its stamp (else the newest)
        self.policy = InputPolicy(
            self.mode, ("collision", "state"), trigger="collision", defaults={"state": self.last_state}
        )  # the start pose before any state
        self.last_out: Any = None  # the last step's BoundsOutput
        self.diagnostic_values = self.step_values
        self.start_diagnostics()
        self.get_logger().info(
            f"tension manager ready: ramp {self.config.ramp_time} s, hold {self.config.hold_time} s, "
            f"margin {self.config.feasibility_margin} N, mode {self.mode}"
        )

    # ---- inputs ---------------------------------------------------------------------------------
    # ---- steps ----------------------------------------------------------------------------------
    def offer(self, name: str, stamp: int, value) -> None:
        """Input policy -> every step to compute, in stamp order."""
        steps = self.policy.offer(name, stamp, value)
        self.count_refusals(self.policy)
        for step in steps:
            self.step(step.stamp, step.inputs["collision"], step.inputs["state"])

    def step(self, stamp: int, detection: DetectionOutput | None, state: np.ndarray | None) -> None:
        if detection is None:
            detection = self.last_detection
            self.counters["held_detection"] += 1
        if state is None:
            state = self.last_state
            self.counters["held_state"] += 1
        try:
            out = self.manager.update(stamp, detection, state)
        except InvalidInput as exc:
            self.reject("input", str(exc))
            return
        self.last_detection, self.last_state, self.last_ns = detection, state, stamp
        self.pub.publish(
            bounds_to_cdr(
                out.lower,
                out.upper,
                stamp,
                out.cable,
                out.phase,
                out.schedule,
                out.limited_by_feasibility,
                out.feasible_limit,
                out.upper_held,
            )
        )
        self.counters["steps"] += 1
        self.last_out = out  # its diagnostic values: step_values, when diagnostics are published
        if out.hold_infeasible:
            self.counters["hold_infeasible"] += 1
            self.set_status(WARN, "static hold infeasible even at tau_max for a managed cable")
        elif out.limited_by_feasibility:
            self.set_status(OK, f"release of cable {out.cable} limited to {out.feasible_limit:.2f} N (feasibility)")
        else:
            self.set_status(OK, "ok")

    def step_values(self) -> None:
        """The last step's values for /diagnostics."""
        out = self.last_out
        if out is None:
            return
        self.set_value("cable", out.cable)
        self.set_value("phase", PHASE_NAMES[out.phase])
        self.set_value("schedule", f"{out.schedule:.4f}")
        self.set_value("upper_min", f"{float(np.min(out.upper)):.3f}")
        self.set_value("limited_by_feasibility", out.limited_by_feasibility)


def main(args=None) -> None:
    sys.exit(run_node(lambda: TensionManagerNode(), args))


if __name__ == "__main__":
    main()
