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

from .messages import NS_PER_S, InvalidMessage, finite_array

_ENCAPSULATION = 4
_DOUBLES = 16  # position 3, orientation 4, euler_zyx 3, linear 3, angular 3
_STATE_INDEX = np.r_[0:3, 7:16]  # x = [p, euler_zyx, v, omega] (12,)
_DTYPES = {b"\x00\x01": (struct.Struct("<iII"), "<f8"), b"\x00\x00": (struct.Struct(">iII"), ">f8")}


def state_from_cdr(raw: bytes | memoryview) -> tuple[int, np.ndarray]:
    """(header.stamp [ns], x (12,)) of a serialized cdpr_msgs/PlatformState.

    Raises InvalidMessage (naming the field) for a truncated or unknown encoding and for the
    values state_from_msg rejects; x is identical to state_from_msg(deserialize_message(raw))."""
    kinds = _DTYPES.get(bytes(raw[:2]))
    if kinds is None or len(raw) < _ENCAPSULATION + 12:
        raise InvalidMessage("state: not a CDR-encoded PlatformState (unknown encapsulation or truncated)")
    head, f64 = kinds
    sec, nanosec, name_len = head.unpack_from(raw, _ENCAPSULATION)
    body = 12 + name_len
    body += -body % 8  # doubles are 8-aligned, counted from the end of the encapsulation header
    if _ENCAPSULATION + body + 8 * _DOUBLES > len(raw):
        raise InvalidMessage(f"state: truncated PlatformState ({len(raw)} bytes)")
    doubles = np.frombuffer(raw, f64, _DOUBLES, _ENCAPSULATION + body)
    state = finite_array(doubles[_STATE_INDEX].astype(float), "state", max_abs=MAX_STATE_ABS)
    return sec * NS_PER_S + nanosec, state
