"""Node `collision_detector` (namespace /cdpr): state + cable_states -> collision (docs/design.md §3, §8, §9).

Subscribes `state` (cdpr_msgs/PlatformState) and `cable_states` (sensor_msgs/JointState: position
= measured length, velocity = length rate, effort = measured tension) only, never `sim/*`.
Publishes `collision` (cdpr_msgs/CollisionEvent) once per plant step, stamped with the inputs'
stamp, and /diagnostics. All math is in cdpr_collision.detector.

Lockstep: step t_k is computed only from state@t_k and cable_states@t_k (exact integer-ns stamp
match, buffered in dicts, older entries dropped). A malformed/non-finite input is rejected
(counted, never applied); the step is still published with the previous decision re-stamped
(`held` counter) so that the lockstep chain keeps going. Realtime: also paired by exact stamp
(state and cable_states of one measurement carry one stamp, docs/design.md §3); a pair whose
partner is rejected or never arrives is skipped.

Parameters: scenario / robot_description (robot model), mode, config_file (collision YAML, empty
= bundled) and every field of its `detector` section (override, e.g. -p onset_samples:=3).
"""
from __future__ import annotations

import sys
from dataclasses import fields
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from sensor_msgs.msg import JointState

from cdpr_common.messages import (
    MAX_RESIDUAL_ABS, MAX_STATE_ABS, MAX_TENSION_ABS, InvalidMessage, finite_array, ns_to_stamp, seconds_to_ns,
    stamp_to_ns, state_from_msg,
)
from cdpr_common.lockstep import StampJoin
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos
from cdpr_msgs.msg import CollisionEvent, PlatformState

from .detector import (
    KIND_NAMES, CollisionDetector, DetectionOutput, DetectorConfig, InvalidInput, config_from_mapping,
    read_config_section,
)

NS_PER_S = 1e9


def declare_config(node: CdprNode, cls: type, section: str):
    """Parameter `config_file` + one parameter per field of `cls` (default from the YAML section);
    returns the validated config. Errors name the parameter/field (ConfigError / CollisionConfigError)."""
    path = node.declare("config_file", "", "Collision YAML (sections detector, manager); empty = bundled config/collision.yaml.")
    base = config_from_mapping(cls, read_config_section(path, section), section)
    values: dict[str, Any] = {}
    for spec in fields(cls):
        descriptor = ParameterDescriptor(description=spec.metadata["doc"], read_only=True, dynamic_typing=True)
        try:
            values[spec.name] = node.declare_parameter(spec.name, getattr(base, spec.name), descriptor).value
        except ParameterException as exc:
            raise ConfigError(f"parameter '{spec.name}': {exc}") from None
    return config_from_mapping(cls, values, section)


def cables_from_msg(msg: JointState, cable_count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """JointState -> (lengths [m], rates [m/s], tensions [N]) ordered cable_1..cable_m.
    Names may be empty (then in cable order) or any order of cable_1..cable_m."""
    expected = [f"cable_{i + 1}" for i in range(cable_count)]
    names = list(msg.name)
    order = np.arange(cable_count)
    if names and names != expected:
        if sorted(names) != sorted(expected):
            raise InvalidMessage(f"cable_states.name: expected {cable_count} names cable_1..cable_{cable_count}, got {names}")
        order = np.array([names.index(n) for n in expected])
    lengths = finite_array(msg.position, "cable_states.position", cable_count, MAX_STATE_ABS)[order]
    rates = finite_array(msg.velocity, "cable_states.velocity", cable_count, MAX_STATE_ABS)[order]
    tensions = finite_array(msg.effort, "cable_states.effort", cable_count, MAX_TENSION_ABS)[order]
    return lengths, rates, tensions


def detection_to_msg(out: DetectionOutput, stamp_ns: int) -> CollisionEvent:
    """DetectionOutput -> CollisionEvent stamped stamp_ns (onset/end: exact ns of their stamps)."""
    msg = CollisionEvent()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = "world"
    msg.in_collision = bool(out.in_collision)
    msg.cable, msg.kind = int(out.cable), int(out.kind)
    msg.onset = ns_to_stamp(seconds_to_ns(out.onset))
    msg.end = ns_to_stamp(seconds_to_ns(out.end))
    msg.residual = [float(r) for r in out.residual]
    msg.wrench_residual = [float(w) for w in out.wrench_residual]
    return msg


def detection_from_msg(msg: CollisionEvent, cable_count: int) -> DetectionOutput:
    """CollisionEvent -> DetectionOutput (validated: cable 0..m, kind 0..3, finite residuals)."""
    if not 0 <= msg.cable <= cable_count:
        raise InvalidMessage(f"collision.cable: must be 0..{cable_count}, got {msg.cable}")
    if msg.kind not in KIND_NAMES:
        raise InvalidMessage(f"collision.kind: unknown kind {msg.kind}")
    residual = finite_array(msg.residual, "collision.residual", cable_count, MAX_RESIDUAL_ABS)
    wrench = finite_array(msg.wrench_residual, "collision.wrench_residual", 6)
    return DetectionOutput(
        stamp=stamp_to_ns(msg.header.stamp) / NS_PER_S, in_collision=bool(msg.in_collision), cable=int(msg.cable),
        kind=int(msg.kind), onset=stamp_to_ns(msg.onset) / NS_PER_S, end=stamp_to_ns(msg.end) / NS_PER_S,
        residual=residual, wrench_residual=wrench,
    )


class CollisionDetectorNode(CdprNode):
    """Thin wrapper around CollisionDetector."""

    def __init__(self) -> None:
        super().__init__("collision_detector", namespace="/cdpr")
        self.scenario = self.declare_scenario()
        self.mode = self.declare_mode()
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.config = declare_config(self, DetectorConfig, "detector")
        self.detector = CollisionDetector(self.robot, self.config)
        self.pub = self.create_publisher(CollisionEvent, "collision", publisher_qos())
        qos = subscriber_qos(self.mode)
        self.create_subscription(PlatformState, "state", self.on_state, qos)
        self.create_subscription(JointState, "cable_states", self.on_cables, qos)
        self.join = StampJoin(("state", "cable_states"))
        self.last_ns = -1
        self.start_diagnostics()
        self.get_logger().info(f"collision detector ready: {self.m} cables, mode {self.mode}, onset "
                               f"{self.config.length_onset_threshold * 1e3:.2f} mm x {self.config.onset_samples}")

    # ---- inputs ---------------------------------------------------------------------------------
    def on_state(self, msg: PlatformState) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        state = self.accept("state", state_from_msg, msg)
        if self.mode == "realtime" and state is None:
            return  # realtime: a rejected state completes no step (the pair of that stamp is skipped)
        self.lockstep_input("state", stamp, state)

    def on_cables(self, msg: JointState) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        cables = self.accept("cable_states", cables_from_msg, msg, self.m)
        if self.mode == "realtime" and cables is None:
            return
        self.lockstep_input("cable_states", stamp, cables)

    # ---- steps ----------------------------------------------------------------------------------
    def lockstep_input(self, name: str, stamp: int, value) -> None:
        """Compute every complete step (state and cable_states of one stamp) in stamp order. Both
        modes pair by exact stamp (a pose paired with lengths of another instant would read
        speed x lag as a length residual); realtime skips pairs whose partner never comes."""
        if self.join.is_stale(stamp):
            self.reject(f"stale_{name}", f"stamp {stamp} ns already processed")
            return
        for done, inputs in self.join.add(name, stamp, value):
            self.step(done, inputs["state"], inputs["cable_states"])

    def step(self, stamp: int, state: np.ndarray | None, cables: tuple | None) -> None:
        out = None
        if state is not None and cables is not None:
            try:
                out = self.detector.update(stamp / NS_PER_S, state, *cables)
            except InvalidInput as exc:
                self.reject("input", str(exc))
        if out is None:
            out = self.detector.hold(stamp / NS_PER_S) or DetectionOutput.none(self.m, stamp / NS_PER_S)
            self.counters["held"] += 1
        self.pub.publish(detection_to_msg(out, stamp))
        self.last_ns = stamp
        self.counters["steps"] += 1
        if out.in_collision:
            self.counters[f"steps_{KIND_NAMES[out.kind]}"] += 1
        self.set_value("in_collision", out.in_collision)
        self.set_value("cable", out.cable)
        self.set_value("kind", KIND_NAMES[out.kind])
        self.set_value("max_residual_mm", f"{float(np.max(out.residual)) * 1e3:.3f}")
        self.set_value("mass_estimate", f"{out.mass_estimate:.3f}")


def main(args=None) -> None:
    sys.exit(run_node(lambda: CollisionDetectorNode(), args))


if __name__ == "__main__":
    main()
