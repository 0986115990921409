"""Conversions between cdpr_msgs / standard messages and numpy, with validation.

Every conversion from a received message validates it: a wrong size or a non-finite value raises
:class:`InvalidMessage` naming the field, so nodes can reject, count and report it.
Stamps travel as integer nanoseconds inside the nodes (exact, hashable for lockstep matching).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Wrench, WrenchStamped

from cdpr_model.kinematics import euler_to_quaternion
from cdpr_model.limits import (  # noqa: F401 (re-exported)
    MAX_RESIDUAL_ABS,
    MAX_STATE_ABS,
    MAX_TENSION_ABS,
    MAX_WRENCH_ABS,
)
from cdpr_model.timebase import NS_PER_S, seconds_to_ns  # noqa: F401 (re-exported)
from cdpr_model.types import angular_velocity, linear_velocity, orientation, position
from cdpr_msgs.msg import CableTensions, PlatformState, TensionBounds

from .topics import WORLD_FRAME


class InvalidMessage(ValueError):
    """A received message that must not be applied; str() names the field and the reason."""


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(ns // NS_PER_S), nanosec=int(ns % NS_PER_S))


def finite_array(
    values: Sequence[float], field: str, expected_len: int | None = None, max_abs: float = MAX_WRENCH_ABS
) -> np.ndarray:
    """Validate a float sequence: length (when given), finiteness and |value| <= max_abs."""
    arr = np.asarray(values, dtype=float)
    if expected_len is not None and arr.shape != (expected_len,):
        raise InvalidMessage(f"{field}: expected {expected_len} values, got {arr.size}")
    peak = float(np.abs(arr).max()) if arr.size else 0.0  # NaN and inf propagate: one reduction on the hot path
    if not peak <= max_abs:
        if not np.isfinite(arr).all():
            raise InvalidMessage(f"{field}: non-finite value")
        raise InvalidMessage(f"{field}: implausible magnitude {peak:.3g} (limit {max_abs:g})")
    return arr


def state_to_msg(state: np.ndarray, stamp_ns: int, frame_id: str = WORLD_FRAME) -> PlatformState:
    """x = [p, theta, v, omega] (12,) -> PlatformState (pose quaternion from the ZYX angles)."""
    msg = PlatformState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    p, th, v, w = (
        (float(x) for x in position(state)),
        orientation(state),
        linear_velocity(state),
        angular_velocity(state),
    )
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p
    q = euler_to_quaternion(th)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(c) for c in q)
    msg.euler_zyx.x, msg.euler_zyx.y, msg.euler_zyx.z = (float(c) for c in th)
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(c) for c in v)
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (float(c) for c in w)
    return msg


def state_from_msg(msg: PlatformState) -> np.ndarray:
    """PlatformState -> x (12,) using euler_zyx (exact) for the orientation."""
    p, e, lin, ang = msg.pose.position, msg.euler_zyx, msg.twist.linear, msg.twist.angular
    return finite_array(
        [p.x, p.y, p.z, e.x, e.y, e.z, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], "state", max_abs=MAX_STATE_ABS
    )


def tensions_to_msg(tensions: Iterable[float], stamp_ns: int) -> CableTensions:
    msg = CableTensions()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.tension = [float(t) for t in tensions]
    return msg


def tensions_from_msg(msg: CableTensions, cable_count: int) -> np.ndarray:
    return finite_array(msg.tension, "tension_cmd.tension", cable_count, MAX_TENSION_ABS)


def bounds_to_msg(
    lower,
    upper,
    stamp_ns: int,
    cable: int,
    phase: int,
    schedule: float,
    limited: bool = False,
    feasible_limit: float = 0.0,
    upper_held=None,
) -> TensionBounds:
    msg = TensionBounds()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.lower = [float(x) for x in lower]
    msg.upper = [float(x) for x in upper]
    msg.cable, msg.phase, msg.schedule = int(cable), int(phase), float(schedule)
    msg.limited_by_feasibility, msg.feasible_limit = bool(limited), float(feasible_limit)
    msg.upper_held = [] if upper_held is None else [float(x) for x in upper_held]
    return msg


def bounds_from_msg(msg: TensionBounds, cable_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) to command against: upper is msg.upper_held (the lowest bound over the hold
    interval) when the message carries it, else msg.upper."""
    return bounds_from_arrays(msg.lower, msg.upper, msg.upper_held, cable_count)


def bounds_from_arrays(
    lower: Sequence[float], upper: Sequence[float], upper_held: Sequence[float], cable_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The validation of bounds_from_msg on the fields lower, upper, upper_held [N] (cable_count,)
    (upper_held may be empty) -> (lower, upper to command against)."""
    lower = finite_array(lower, "tension_bounds.lower", cable_count, MAX_TENSION_ABS)
    upper = finite_array(upper, "tension_bounds.upper", cable_count, MAX_TENSION_ABS)
    if len(upper_held):
        held = finite_array(upper_held, "tension_bounds.upper_held", cable_count, MAX_TENSION_ABS)
        if np.any(held > upper):
            raise InvalidMessage("tension_bounds: upper_held above upper")
        upper = held
    if np.any(lower > upper):
        raise InvalidMessage("tension_bounds: lower above upper")
    return lower, upper


def wrench_to_msg(wrench: np.ndarray) -> Wrench:
    msg = Wrench()
    msg.force.x, msg.force.y, msg.force.z = (float(c) for c in wrench[:3])
    msg.torque.x, msg.torque.y, msg.torque.z = (float(c) for c in wrench[3:6])
    return msg


def wrench_stamped_to_msg(wrench: np.ndarray, stamp_ns: int, frame_id: str = WORLD_FRAME) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.wrench = wrench_to_msg(wrench)
    return msg


def wrench_from_msg(msg: Wrench, field: str = "wrench") -> np.ndarray:
    f, t = msg.force, msg.torque
    return finite_array([f.x, f.y, f.z, t.x, t.y, t.z], field)
