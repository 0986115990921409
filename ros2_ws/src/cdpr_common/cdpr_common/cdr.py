"""Decoding a serialized PlatformState (CDR bytes, as a `raw=True` subscription delivers them)
straight into the state vector, without building rclpy's Python message objects.

rclpy's deserialize_message builds one Python object per nested message (Header, Time, Pose,
Point, Quaternion, Vector3 x 3, Twist), which is most of what a node spends per received state;
a PlatformState has a fixed layout apart from header.frame_id, so its 16 doubles can be read in
one numpy call. Pure function of the bytes (no rclpy import); validated like
cdpr_common.messages.state_from_msg (finite, |value| <= MAX_STATE_ABS).

Layout (XCDR1 / plain CDR, what rmw_fastrtps writes for ROS 2 messages): a 4-byte encapsulation
header (0x00 0x01 = little-endian CDR, 0x00 0x00 = big-endian), then, with alignment counted from
the end of that header: int32 stamp.sec, uint32 stamp.nanosec, uint32 length of frame_id
(including its terminating NUL) and its bytes, padding to 8, then the doubles pose.position (3),
pose.orientation (4), euler_zyx (3), twist.linear (3), twist.angular (3).
"""

from __future__ import annotations

import struct

import numpy as np

from cdpr_model.limits import MAX_STATE_ABS

from .messages import MAX_WRENCH_ABS, NS_PER_S, InvalidMessage, bounds_from_arrays, finite_array

_ENCAPSULATION = 4
_DOUBLES = 16  # position 3, orientation 4, euler_zyx 3, linear 3, angular 3
_STATE_INDEX = np.r_[0:3, 7:16]  # x = [p, euler_zyx, v, omega] (12,)
_DTYPES = {b"\x00\x01": (struct.Struct("<iII"), "<f8"), b"\x00\x00": (struct.Struct(">iII"), ">f8")}


def _header(raw: bytes | memoryview, field: str = "state", kind: str = "PlatformState") -> tuple[int, int, str]:
    """(stamp [ns], frame_id length incl. NUL, numpy float64 dtype) of a serialized message that
    starts with a std_msgs/Header (`field`, `kind`: the topic and type named in the error)."""
    kinds = _DTYPES.get(bytes(raw[:2]))
    if kinds is None or len(raw) < _ENCAPSULATION + 12:
        raise InvalidMessage(f"{field}: not a CDR-encoded {kind} (unknown encapsulation or truncated)")
    head, f64 = kinds
    sec, nanosec, name_len = head.unpack_from(raw, _ENCAPSULATION)
    return sec * NS_PER_S + nanosec, name_len, f64


def state_stamp_from_cdr(raw: bytes | memoryview) -> int:
    """header.stamp [ns] of a serialized PlatformState (what stamp_to_ns gives for the message),
    readable even when the state values are rejected; raises InvalidMessage when truncated."""
    return _header(raw)[0]


def state_from_cdr(raw: bytes | memoryview) -> tuple[int, np.ndarray]:
    """(header.stamp [ns], x (12,)) of a serialized cdpr_msgs/PlatformState.

    Raises InvalidMessage (naming the field) for a truncated or unknown encoding and for the
    values state_from_msg rejects; x is identical to state_from_msg(deserialize_message(raw))."""
    stamp, name_len, f64 = _header(raw)
    body = 12 + name_len
    body += -body % 8  # doubles are 8-aligned, counted from the end of the encapsulation header
    if _ENCAPSULATION + body + 8 * _DOUBLES > len(raw):
        raise InvalidMessage(f"state: truncated PlatformState ({len(raw)} bytes)")
    doubles = np.frombuffer(raw, f64, _DOUBLES, _ENCAPSULATION + body)
    state = finite_array(doubles[_STATE_INDEX].astype(float), "state", max_abs=MAX_STATE_ABS)
    return stamp, state


def _doubles(raw: bytes | memoryview, pos: int, f64: str, u32: struct.Struct, field: str) -> tuple[np.ndarray, int]:
    """A float64[] sequence at byte `pos` (uint32 length, 4-aligned; elements 8-aligned, alignment
    counted from the end of the encapsulation header) -> (copy of the values, position after it)."""
    pos += -(pos - _ENCAPSULATION) % 4
    if pos + 4 > len(raw):
        raise InvalidMessage(f"{field}: truncated TensionBounds ({len(raw)} bytes)")
    (count,) = u32.unpack_from(raw, pos)
    pos += 4
    if count:
        pos += -(pos - _ENCAPSULATION) % 8
    if pos + 8 * count > len(raw):
        raise InvalidMessage(f"{field}: truncated TensionBounds ({len(raw)} bytes)")
    return np.frombuffer(raw, f64, count, pos).astype(float), pos + 8 * count


_U32 = {"<f8": struct.Struct("<I"), ">f8": struct.Struct(">I")}


def bounds_from_cdr(raw: bytes | memoryview, cable_count: int) -> tuple[int, tuple[np.ndarray, np.ndarray]]:
    """(header.stamp [ns], (lower, upper) [N] (cable_count,)) of a serialized cdpr_msgs/TensionBounds,
    identical to bounds_from_msg(deserialize_message(raw), cable_count), with the same rejections
    (InvalidMessage naming the field) and also for a truncated or unknown encoding.

    Layout after the header (as for PlatformState): float64[] lower, float64[] upper, uint8 cable,
    uint8 phase, float64 schedule, bool limited_by_feasibility, float64 feasible_limit,
    float64[] upper_held."""
    stamp, name_len, f64 = _header(raw, "tension_bounds", "TensionBounds")
    u32 = _U32[f64]
    lower, pos = _doubles(raw, _ENCAPSULATION + 12 + name_len, f64, u32, "tension_bounds.lower")
    upper, pos = _doubles(raw, pos, f64, u32, "tension_bounds.upper")
    pos += 2  # cable, phase
    pos += -(pos - _ENCAPSULATION) % 8 + 8 + 1  # schedule, limited_by_feasibility
    pos += -(pos - _ENCAPSULATION) % 8 + 8  # feasible_limit
    held, _ = _doubles(raw, pos, f64, u32, "tension_bounds.upper_held")
    return stamp, bounds_from_arrays(lower, upper, held, cable_count)


def wrench_from_cdr(raw: bytes | memoryview) -> tuple[int, np.ndarray]:
    """(header.stamp [ns], wrench [f; m] (6,) [N, N m]) of a serialized geometry_msgs/WrenchStamped
    (header, then force xyz and torque xyz as 8-aligned doubles), identical to
    wrench_from_msg(deserialize_message(raw).wrench, "wrench_cmd.wrench") with the same rejections."""
    stamp, name_len, f64 = _header(raw, "wrench_cmd", "WrenchStamped")
    body = 12 + name_len
    body += -body % 8
    if _ENCAPSULATION + body + 8 * 6 > len(raw):
        raise InvalidMessage(f"wrench_cmd: truncated WrenchStamped ({len(raw)} bytes)")
    values = np.frombuffer(raw, f64, 6, _ENCAPSULATION + body).astype(float)
    return stamp, finite_array(values, "wrench_cmd.wrench", max_abs=MAX_WRENCH_ABS)
