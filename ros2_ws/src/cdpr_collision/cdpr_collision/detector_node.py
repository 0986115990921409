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

from cdpr_common import topics
from cdpr_common.cdr import (
    cable_values_from_cdr,
    collision_fields_from_cdr,
    collision_to_cdr,
    collision_values_from_cdr,
    joint_state_from_cdr,
    state_from_cdr,
    within,
)
from cdpr_common.messages import (
    MAX_RESIDUAL_ABS,
    MAX_STATE_ABS,
    MAX_TENSION_ABS,
    MAX_WRENCH_ABS,
    InvalidMessage,
    finite_array,
    ns_to_stamp,
    stamp_to_ns,
)
from cdpr_common.node import CdprNode, ConfigError, publisher_qos, run_node, sensor_subscriber_qos
from cdpr_common.policy import InputPolicy
from cdpr_msgs.msg import CollisionEvent, PlatformState

from .detector import (
    KIND_NAMES,
    CollisionDetector,
    DetectionOutput,
    DetectorConfig,
    InvalidInput,
    config_from_mapping,
    read_config_section,
)


def declare_config(node: CdprNode, cls: type, section: str):
    """Parameter `config_file` + one parameter per field of `cls` (default from the YAML section);
    returns the validated config. Errors name the parameter/field (ConfigError / CollisionConfigError)."""
    path = node.declare(
        "config_file", "", "Collision YAML (sections detector, manager); empty = bundled config/collision.yaml."
    )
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
    return cables_from_arrays(list(msg.name), msg.position, msg.velocity, msg.effort, cable_count)


def cables_from_cdr(raw: bytes, cable_count: int) -> tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(header.stamp [ns], cables_from_msg(deserialize_message(raw))) of a serialized JointState,
    with the same rejections, without rclpy's message objects (the plant's layout, valid: one
    struct unpack and checks on Python floats; anything else: the general decoder)."""
    fast = cable_values_from_cdr(raw, cable_count)
    if fast is not None:
        stamp, position, velocity, effort = fast
        if within(position, MAX_STATE_ABS) and within(velocity, MAX_STATE_ABS) and within(effort, MAX_TENSION_ABS):
            return stamp, (np.array(position), np.array(velocity), np.array(effort))
    stamp, (names, position, velocity, effort) = joint_state_from_cdr(raw)
    return stamp, cables_from_arrays(names, position, velocity, effort, cable_count)


def cables_from_arrays(
    names: list[str], position, velocity, effort, cable_count: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The validation of cables_from_msg on the JointState fields name, position [m], velocity
    [m/s], effort [N] -> (lengths, rates, tensions) (cable_count,) ordered cable_1..cable_m."""
    expected = [f"cable_{i + 1}" for i in range(cable_count)]
    order = np.arange(cable_count)
    if names and names != expected:
        if sorted(names) != sorted(expected):
            raise InvalidMessage(
                f"cable_states.name: expected {cable_count} names cable_1..cable_{cable_count}, got {names}"
            )
        order = np.array([names.index(n) for n in expected])
    lengths = finite_array(position, "cable_states.position", cable_count, MAX_STATE_ABS)[order]
    rates = finite_array(velocity, "cable_states.velocity", cable_count, MAX_STATE_ABS)[order]
    tensions = finite_array(effort, "cable_states.effort", cable_count, MAX_TENSION_ABS)[order]
    return lengths, rates, tensions


def detection_to_msg(out: DetectionOutput, stamp_ns: int) -> CollisionEvent:
    """DetectionOutput -> CollisionEvent stamped stamp_ns (onset/end: exact ns of their stamps)."""
    msg = CollisionEvent()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = "world"
    msg.in_collision = bool(out.in_collision)
    msg.cable, msg.kind = int(out.cable), int(out.kind)
    msg.onset = ns_to_stamp(out.onset)
    msg.end = ns_to_stamp(out.end)
    msg.residual = [float(r) for r in out.residual]
    msg.wrench_residual = [float(w) for w in out.wrench_residual]
    return msg


def detection_to_cdr(out: DetectionOutput, stamp_ns: int) -> bytes:
    """DetectionOutput -> serialized CollisionEvent (decodes to detection_to_msg(out, stamp_ns))."""
    return collision_to_cdr(
        stamp_ns, out.in_collision, out.cable, out.kind, out.onset, out.end, out.residual, out.wrench_residual
    )


def detection_from_msg(msg: CollisionEvent, cable_count: int) -> DetectionOutput:
    """CollisionEvent -> DetectionOutput (validated: cable 0..m, kind 0..3, finite residuals)."""
    fields_ = (msg.in_collision, msg.cable, msg.kind, stamp_to_ns(msg.onset), stamp_to_ns(msg.end))
    return detection_from_fields(
        stamp_to_ns(msg.header.stamp), *fields_, msg.residual, msg.wrench_residual, cable_count
    )


def detection_from_cdr(raw: bytes, cable_count: int) -> tuple[int, DetectionOutput]:
    """(header.stamp [ns], detection_from_msg(deserialize_message(raw))) of a serialized
    CollisionEvent, with the same rejections, without rclpy's message objects (the detector's
    layout, valid: one struct unpack and checks on Python floats; anything else: the general decoder)."""
    fast = collision_values_from_cdr(raw, cable_count)
    if fast is not None:
        stamp, in_collision, cable, kind, onset, end, residual, wrench = fast
        if (
            0 <= cable <= cable_count
            and kind in KIND_NAMES
            and within(residual, MAX_RESIDUAL_ABS)
            and within(wrench, MAX_WRENCH_ABS)
        ):
            return stamp, DetectionOutput(
                stamp=stamp,
                in_collision=bool(in_collision),
                cable=cable,
                kind=kind,
                onset=onset,
                end=end,
                residual=np.array(residual),
                wrench_residual=np.array(wrench),
            )
    stamp, values = collision_fields_from_cdr(raw)
    return stamp, detection_from_fields(stamp, *values, cable_count)


def detection_from_fields(
    stamp: int, in_collision, cable: int, kind: int, onset: int, end: int, residual, wrench_residual, cable_count: int
) -> DetectionOutput:
    """The validation of detection_from_msg on the CollisionEvent fields (stamps in ns)."""
    if not 0 <= cable <= cable_count:
        raise InvalidMessage(f"collision.cable: must be 0..{cable_count}, got {cable}")
    if kind not in KIND_NAMES:
        raise InvalidMessage(f"collision.kind: unknown kind {kind}")
    residual = finite_array(residual, "collision.residual", cable_count, MAX_RESIDUAL_ABS)
    wrench = finite_array(wrench_residual, "collision.wrench_residual", 6)
    return DetectionOutput(
        stamp=stamp,
        in_collision=bool(in_collision),
        cable=int(cable),
        kind=int(kind),
        onset=onset,
        end=end,
        residual=residual,
        wrench_residual=wrench,
    )


class CollisionDetectorNode(CdprNode):
    """Thin wrapper around CollisionDetector."""

    def __init__(self, **node_options: Any) -> None:
        """node_options: rclpy Node keywords (cli_args, use_global_arguments...; cdpr_common.container)."""
        super().__init__("collision_detector", namespace="/cdpr", **node_options)
        self.scenario = self.declare_scenario()
        self.mode = self.declare_mode()
        self.robot = self.scenario.robot
        self.m = self.robot.cable_count
        self.config = declare_config(self, DetectorConfig, "detector")
        self.detector = CollisionDetector(self.robot, self.config)
        self.pub = self.create_publisher(CollisionEvent, topics.COLLISION, publisher_qos())
        qos = sensor_subscriber_qos(self.mode)
        # raw CDR inputs and output (cdpr_common.cdr); a rejected input still offers its stamp (held step)
        self.subscribe_input(PlatformState, topics.STATE, state_from_cdr, self.offer, qos, keep_rejected=True)
        self.subscribe_input(
            JointState, topics.CABLE_STATES, cables_from_cdr, self.offer, qos, self.m, keep_rejected=True
        )
        # both modes pair state and cable_states by exact stamp (a pose paired with lengths of another
        # instant would read speed x lag as a length residual); realtime skips pairs whose partner
        # is rejected or never comes
        inputs = ("state", "cable_states")
        self.estimated = self.declare_pose_source()
        if self.estimated is not None:  # detection on the estimate (sensing realistic*): also state_estimate
            from cdpr_msgs.msg import StateEstimate

            self.create_subscription(StateEstimate, topics.STATE_ESTIMATE, self.on_estimate, qos)
            inputs += ("state_estimate",)
        self.policy = InputPolicy(self.mode, inputs, exact=True)
        self.ambiguous_seen: set[int] = set()  # estimated pose: cables reported indistinguishable so far
        self.last_ns = -1
        self.last_out: DetectionOutput | None = None
        self.diagnostic_values = self.step_values
        self.start_diagnostics()
        self.get_logger().info(
            f"collision detector ready: {self.m} cables, mode {self.mode}, onset "
            f"{self.config.length_onset_threshold * 1e3:.2f} mm x {self.config.onset_samples}"
        )

    # ---- inputs ---------------------------------------------------------------------------------
    def declare_pose_source(self):
        """Parameters pose_source (measured | estimated) and tracker; the detector on the estimate or None."""
        source = self.declare(
            "pose_source",
            "measured",
            "measured: state is a measured pose; estimated: from state_estimator "
            "(detection by residual signatures, needs state_estimate).",
        )
        if source not in ("measured", "estimated"):
            raise ConfigError(f"parameter 'pose_source': must be measured or estimated, got '{source}'")
        tracker = bool(self.declare("tracker", False, "Estimated pose: use the tracker innovation of state_estimate."))
        if source == "measured":
            return None
        from .sensed import EstimatedPoseDetector, default_signature_config

        return EstimatedPoseDetector(self.robot, self.config, default_signature_config(tracker))

    def on_estimate(self, msg) -> None:
        self.offer("state_estimate", stamp_to_ns(msg.header.stamp), msg)

    # ---- steps ----------------------------------------------------------------------------------
    def offer(self, name: str, stamp: int, value) -> None:
        """Input policy -> every complete step (state, cable_states and, on an estimated pose,
        state_estimate of one stamp), in stamp order."""
        steps = self.policy.offer(name, stamp, value)
        self.count_refusals(self.policy)
        for step in steps:
            self.step(step.stamp, step.inputs["state"], step.inputs["cable_states"], step.inputs.get("state_estimate"))

    def step(self, stamp: int, state: np.ndarray | None, cables: tuple | None, estimate=None) -> None:
        out = None
        if state is not None and cables is not None and self.estimated is not None:
            out = self.step_estimated(state, cables, estimate)
        elif state is not None and cables is not None:
            try:
                out = self.detector.update(stamp, state, *cables)
            except InvalidInput as exc:
                self.reject("input", str(exc))
        if out is None:
            out = self.detector.hold(stamp) or DetectionOutput.none(self.m, stamp)
            self.counters["held"] += 1
        self.pub.publish(detection_to_cdr(out, stamp))
        self.last_ns = stamp
        self.counters["steps"] += 1
        if out.in_collision:
            self.counters[f"steps_{KIND_NAMES[out.kind]}"] += 1
        self.last_out = out  # its diagnostic values: step_values, when diagnostics are published

    def step_values(self) -> None:
        """The last step's values for /diagnostics."""
        out = self.last_out
        if out is None:
            return
        self.set_value("in_collision", out.in_collision)
        self.set_value("cable", out.cable)
        self.set_value("kind", KIND_NAMES[out.kind])
        self.set_value("max_residual_mm", f"{float(np.max(out.residual)) * 1e3:.3f}")
        self.set_value("mass_estimate", f"{out.mass_estimate:.3f}")

    def step_estimated(self, state: np.ndarray, cables: tuple, estimate) -> DetectionOutput | None:
        """Detection on the estimate (cdpr_collision.sensed); None after rejecting the input."""
        from .estimator_node import estimate_from_msg

        try:
            est = estimate_from_msg(estimate, state, self.m)
            lengths, rates = self.estimated.compensated(est, *cables)
            out = self.estimated.update(est, lengths, rates, cables[2])
            self.ambiguous_seen.update(self.estimated.last_signature.ambiguous)  # union over the run
            self.set_value("ambiguous_cables", " ".join(map(str, sorted(self.ambiguous_seen))) or "none")
            return out
        except (InvalidMessage, InvalidInput) as exc:
            self.reject("state_estimate", str(exc))
            return None


def main(args=None) -> None:
    sys.exit(run_node(lambda: CollisionDetectorNode(), args))


if __name__ == "__main__":
    main()
