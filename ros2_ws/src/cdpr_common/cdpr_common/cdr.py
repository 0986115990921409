"""Decoding a serialized PlatformState (CDR bytes, as a `raw=True` subscription delivers them)
straight into the state vector, without building rclpy's Python message objects.

rclpy's deserialize_message builds one Python object per nested message (Header, Time, Pose,
Point, Quaternion, Vector3 x 3, Twist), which is most of what a node spends per received state;
a PlatformState has a fixed layout apart from header.frame_id, so its 16 doubles can be read in
one call. Pure function of the bytes (no rclpy import); validated like
cdpr_common.messages.state_from_msg (finite, |value| <= MAX_STATE_ABS).

Fast paths: the layouts the stack's nodes publish (little-endian, the expected sizes, cable
names in order) are read with one cached struct.Struct unpack each and checked on the Python
floats (`within`: -limit <= v <= limit, false for NaN, the same test as finite_array's); any
other message, or one that fails a check, goes through the general decoder, which returns the
same values or raises the rejection naming the field. The results are the same bits either way
(tests/test_cdr_encode.py, test_cdr_state.py).

Layout (XCDR1 / plain CDR, what rmw_fastrtps writes for ROS 2 messages): a 4-byte encapsulation
header (0x00 0x01 = little-endian CDR, 0x00 0x00 = big-endian), then, with alignment counted from
the end of that header: int32 stamp.sec, uint32 stamp.nanosec, uint32 length of frame_id
(including its terminating NUL) and its bytes, padding to 8, then the doubles pose.position (3),
pose.orientation (4), euler_zyx (3), twist.linear (3), twist.angular (3).
"""

from __future__ import annotations

import functools
import operator
import struct
from collections.abc import Callable, Sequence

import numpy as np

from cdpr_model.limits import MAX_STATE_ABS

from .messages import MAX_TENSION_ABS, MAX_WRENCH_ABS, NS_PER_S, InvalidMessage, bounds_from_arrays, finite_array

_ENCAPSULATION = 4
_DOUBLES = 16  # position 3, orientation 4, euler_zyx 3, linear 3, angular 3
_STATE_INDEX = np.r_[0:3, 7:16]  # x = [p, euler_zyx, v, omega] (12,)
JointStateFields = tuple[list[str], np.ndarray, np.ndarray, np.ndarray]
CollisionFields = tuple[bool, int, int, int, int, np.ndarray, np.ndarray]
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


def within(values: Sequence[float], limit: float) -> bool:
    """True when every value v satisfies -limit <= v <= limit (NaN fails: the fast paths' check,
    the same as messages.finite_array's |v| <= limit on the same floats)."""
    for v in values:  # noqa: SIM110 (a loop: faster than all() over a generator, per message)
        if not -limit <= v <= limit:
            return False
    return True


_LE = b"\x00\x01"
_HEAD_LE = struct.Struct("<iII")
_STATE_LE = struct.Struct("<16d")
_WRENCH_LE = struct.Struct("<6d")


def _le_header(raw: bytes | memoryview) -> tuple[int, int] | None:
    """Fast paths: (stamp [ns], frame_id length incl. NUL) of a little-endian message starting
    with a std_msgs/Header, or None (another encoding or truncated: the general decoder decides)."""
    if raw[:2] != _LE or len(raw) < _ENCAPSULATION + 12:
        return None
    sec, nanosec, name_len = _HEAD_LE.unpack_from(raw, _ENCAPSULATION)
    if name_len > len(raw) - _ENCAPSULATION - 12:  # frame_id past the end: truncated (general decoder)
        return None
    return sec * NS_PER_S + nanosec, name_len


_CACHE_LIMIT = 64  # layouts kept per fast path (frame_id lengths x sizes): fuzzed headers cannot grow them


def _bounded(cache: dict) -> dict:
    """`cache`, emptied first when full (a new layout is rare: the stack publishes one per topic)."""
    if len(cache) >= _CACHE_LIMIT:
        cache.clear()
    return cache


def state_from_cdr(raw: bytes | memoryview) -> tuple[int, np.ndarray]:
    """(header.stamp [ns], x (12,)) of a serialized cdpr_msgs/PlatformState.

    Raises InvalidMessage (naming the field) for a truncated or unknown encoding and for the
    values state_from_msg rejects; x is identical to state_from_msg(deserialize_message(raw)).
    Little-endian and valid: one struct unpack and a check on Python floats; anything else goes
    through the general decoder (the same values, or its rejection)."""
    head = _le_header(raw)
    if head is not None:
        start = _ENCAPSULATION + 12 + head[1]
        start += -(start - _ENCAPSULATION) % 8
        if start + 8 * _DOUBLES <= len(raw):
            d = _STATE_LE.unpack_from(raw, start)
            x = d[0:3] + d[7:16]
            if within(x, MAX_STATE_ABS):
                return head[0], np.array(x)
    return _state_from_cdr(raw)


def _state_from_cdr(raw: bytes | memoryview) -> tuple[int, np.ndarray]:
    """state_from_cdr's general decoder (either byte order; every rejection)."""
    stamp, name_len, f64 = _header(raw)
    body = 12 + name_len
    body += -body % 8  # doubles are 8-aligned, counted from the end of the encapsulation header
    if _ENCAPSULATION + body + 8 * _DOUBLES > len(raw):
        raise InvalidMessage(f"state: truncated PlatformState ({len(raw)} bytes)")
    doubles = np.frombuffer(raw, f64, _DOUBLES, _ENCAPSULATION + body)
    state = finite_array(doubles[_STATE_INDEX].astype(float), "state", max_abs=MAX_STATE_ABS)
    return stamp, state


def _doubles(
    raw: bytes | memoryview, pos: int, f64: str, u32: struct.Struct, field: str, kind: str = "TensionBounds"
) -> tuple[np.ndarray, int]:
    """A float64[] sequence at byte `pos` (uint32 length, 4-aligned; elements 8-aligned, alignment
    counted from the end of the encapsulation header) -> (copy of the values, position after it)."""
    pos += -(pos - _ENCAPSULATION) % 4
    if pos + 4 > len(raw):
        raise InvalidMessage(f"{field}: truncated {kind} ({len(raw)} bytes)")
    (count,) = u32.unpack_from(raw, pos)
    pos += 4
    if count:
        pos += -(pos - _ENCAPSULATION) % 8
    if pos + 8 * count > len(raw):
        raise InvalidMessage(f"{field}: truncated {kind} ({len(raw)} bytes)")
    return np.frombuffer(raw, f64, count, pos).astype(float), pos + 8 * count


_U32 = {"<f8": struct.Struct("<I"), ">f8": struct.Struct(">I")}
_U32_LE = _U32["<f8"]


def bounds_from_cdr(raw: bytes | memoryview, cable_count: int) -> tuple[int, tuple[np.ndarray, np.ndarray]]:
    """(header.stamp [ns], (lower, upper) [N] (cable_count,)) of a serialized cdpr_msgs/TensionBounds,
    identical to bounds_from_msg(deserialize_message(raw), cable_count), with the same rejections
    (InvalidMessage naming the field) and also for a truncated or unknown encoding.

    Layout after the header (as for PlatformState): float64[] lower, float64[] upper, uint8 cable,
    uint8 phase, float64 schedule, bool limited_by_feasibility, float64 feasible_limit,
    float64[] upper_held."""
    head = _le_header(raw)
    if head is not None:
        fast = _bounds_le(raw, head, cable_count)
        if fast is not None:
            return head[0], fast
    return _bounds_from_cdr(raw, cable_count)


_BOUNDS_LE: dict[tuple[int, int, bool], struct.Struct] = {}


def _bounds_struct(name_len: int, m: int, held: bool) -> struct.Struct:
    """Little-endian TensionBounds with frame_id length name_len, lower/upper of m, upper_held of
    m (held) or empty; from the start (encapsulation included)."""
    key = (name_len, m, held)
    packer = _BOUNDS_LE.get(key)
    if packer is None:
        items = (("i", 1), ("I", 1), ("I", 1), ("s", name_len), ("I", 1), ("d", m), ("I", 1), ("d", m))
        items += (("B", 2), ("d", 1), ("?", 1), ("d", 1), ("I", 1), ("d", m if held else 0))
        packer = _bounded(_BOUNDS_LE)[key] = _packer(items)
    return packer


def _bounds_le(raw: bytes | memoryview, head: tuple[int, int], m: int) -> tuple[np.ndarray, np.ndarray] | None:
    """bounds_from_cdr's fast path: (lower, upper to command against) of a valid little-endian
    message whose sequences have m values (upper_held m or none), else None."""
    bare = _bounds_struct(head[1], m, False)
    if len(raw) < bare.size:
        return None
    (held_count,) = _U32_LE.unpack_from(raw, bare.size - 4)
    packer = bare if held_count == 0 else _bounds_struct(head[1], m, True)
    if (held_count != 0 and held_count != m) or len(raw) < packer.size:
        return None
    v = packer.unpack_from(raw)
    i = 5 if head[1] else 4  # after encapsulation, stamp, frame_id length and bytes: lower's count
    if v[i] != m or v[i + 1 + m] != m:
        return None
    lower, upper = v[i + 1 : i + 1 + m], v[i + 2 + m : i + 2 + 2 * m]
    if not (within(lower, MAX_TENSION_ABS) and within(upper, MAX_TENSION_ABS)):
        return None
    if held_count:
        held = v[len(v) - m :]
        if not within(held, MAX_TENSION_ABS) or any(h > u for h, u in zip(held, upper)):
            return None
        upper = held
    if any(lo > up for lo, up in zip(lower, upper)):
        return None
    return np.array(lower), np.array(upper)


def _bounds_from_cdr(raw: bytes | memoryview, cable_count: int) -> tuple[int, tuple[np.ndarray, np.ndarray]]:
    """bounds_from_cdr's general decoder (either byte order; every rejection)."""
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
    head = _le_header(raw)
    if head is not None:
        start = _ENCAPSULATION + 12 + head[1]
        start += -(start - _ENCAPSULATION) % 8
        if start + 8 * 6 <= len(raw):
            w = _WRENCH_LE.unpack_from(raw, start)
            if within(w, MAX_WRENCH_ABS):
                return head[0], np.array(w)
    stamp, name_len, f64 = _header(raw, "wrench_cmd", "WrenchStamped")
    body = 12 + name_len
    body += -body % 8
    if _ENCAPSULATION + body + 8 * 6 > len(raw):
        raise InvalidMessage(f"wrench_cmd: truncated WrenchStamped ({len(raw)} bytes)")
    values = np.frombuffer(raw, f64, 6, _ENCAPSULATION + body).astype(float)
    return stamp, finite_array(values, "wrench_cmd.wrench", max_abs=MAX_WRENCH_ABS)


def stamp_from_cdr(raw: bytes | memoryview, field: str, kind: str) -> int:
    """header.stamp [ns] of any serialized message that starts with a std_msgs/Header (`field`,
    `kind`: topic and type named in the error); raises InvalidMessage when truncated."""
    return _header(raw, field, kind)[0]


def joint_state_from_cdr(raw: bytes | memoryview, field: str = "cable_states") -> tuple[int, JointStateFields]:
    """(header.stamp [ns], (name, position, velocity, effort)) of a serialized sensor_msgs/JointState:
    names as str, the three float64[] as float arrays (copies); InvalidMessage when truncated."""
    stamp, name_len, f64 = _header(raw, field, "JointState")
    u32 = _U32[f64]
    pos = _ENCAPSULATION + 12 + name_len
    pos += -(pos - _ENCAPSULATION) % 4
    if pos + 4 > len(raw):
        raise InvalidMessage(f"{field}: truncated JointState ({len(raw)} bytes)")
    (count,) = u32.unpack_from(raw, pos)
    pos += 4
    names = []
    for _ in range(count):
        pos += -(pos - _ENCAPSULATION) % 4
        if pos + 4 > len(raw):
            raise InvalidMessage(f"{field}: truncated JointState ({len(raw)} bytes)")
        (size,) = u32.unpack_from(raw, pos)
        if size < 1 or pos + 4 + size > len(raw):
            raise InvalidMessage(f"{field}.name: truncated JointState ({len(raw)} bytes)")
        names.append(bytes(raw[pos + 4 : pos + 3 + size]).decode("utf-8", "replace"))
        pos += 4 + size
    arrays = []
    for part in ("position", "velocity", "effort"):
        values, pos = _doubles(raw, pos, f64, u32, f"{field}.{part}", "JointState")
        arrays.append(values)
    return stamp, (names, arrays[0], arrays[1], arrays[2])


def collision_fields_from_cdr(raw: bytes | memoryview, field: str = "collision") -> tuple[int, CollisionFields]:
    """(header.stamp [ns], (in_collision, cable, kind, onset [ns], end [ns], residual, wrench_residual))
    of a serialized cdpr_msgs/CollisionEvent (unvalidated values; InvalidMessage when truncated)."""
    stamp, name_len, f64 = _header(raw, field, "CollisionEvent")
    u32 = _U32[f64]
    pos = _ENCAPSULATION + 12 + name_len
    if pos + 3 > len(raw):
        raise InvalidMessage(f"{field}: truncated CollisionEvent ({len(raw)} bytes)")
    in_collision, cable, kind = bool(raw[pos]), int(raw[pos + 1]), int(raw[pos + 2])
    pos += 3
    pos += -(pos - _ENCAPSULATION) % 4
    if pos + 16 > len(raw):
        raise InvalidMessage(f"{field}: truncated CollisionEvent ({len(raw)} bytes)")
    endian = f64[0]
    onset_s, onset_n, end_s, end_n = struct.unpack_from(f"{endian}iIiI", raw, pos)
    residual, pos = _doubles(raw, pos + 16, f64, u32, f"{field}.residual", "CollisionEvent")
    pos += -(pos - _ENCAPSULATION) % 8
    if pos + 48 > len(raw):
        raise InvalidMessage(f"{field}: truncated CollisionEvent ({len(raw)} bytes)")
    wrench = np.frombuffer(raw, f64, 6, pos).astype(float)
    onset, end = onset_s * NS_PER_S + onset_n, end_s * NS_PER_S + end_n
    return stamp, (in_collision, cable, kind, onset, end, residual, wrench)


# ---- fast paths of the common layouts (little-endian, the expected sizes); None: the general decoder decides
# A layout: (struct of the whole message, getter of the unpacked values that fix the layout
# (sequence counts, cable names), what the getter must return).
_Layout = tuple[struct.Struct, Callable[[tuple], object], object]
_JOINT_LE: dict[tuple[int, int], _Layout] = {}
_COLLISION_LE: dict[tuple[int, int], _Layout] = {}


def _header_fields(name_len: int) -> tuple[tuple[str, int], ...]:
    return (("i", 1), ("I", 1), ("I", 1), ("s", name_len))


def _cached_le_unpack(
    raw: bytes | memoryview, m: int, cache: dict[tuple[int, int], _Layout], layout: Callable[[int, int], _Layout]
) -> tuple[int, int, tuple] | None:
    """The fast paths' cached little-endian layout: (stamp [ns], index of the first value after
    the header, the values of one struct unpack) of a little-endian message that starts with a
    std_msgs/Header and has the layout of layout(frame_id length incl. NUL, m) (built once per
    frame_id length and m, kept in `cache`, bounded); None for another encoding, a truncated
    message or another layout (the general decoders decide those)."""
    if raw[:2] != _LE or len(raw) < _ENCAPSULATION + 12:
        return None
    sec, nanosec, name_len = _HEAD_LE.unpack_from(raw, _ENCAPSULATION)
    key = (name_len, m)
    entry = cache.get(key)
    if entry is None:
        if name_len > len(raw) - _ENCAPSULATION - 12:  # frame_id past the end: truncated (nothing cached)
            return None
        entry = _bounded(cache)[key] = layout(name_len, m)
    packer, fixed, expected = entry
    if len(raw) < packer.size:
        return None
    v = packer.unpack_from(raw)
    if fixed(v) != expected:
        return None
    # the first value after encapsulation, stamp, frame_id length and (when not empty) its bytes
    return sec * NS_PER_S + nanosec, 5 if name_len else 4, v


def _joint_layout(name_len: int, m: int) -> _Layout:
    """JointState with the names cable_1..cable_m in order and m values in each array."""
    items, expected = _header_fields(name_len) + (("I", 1),), [m]
    for i in range(m):
        name = f"cable_{i + 1}".encode() + b"\x00"
        items += (("I", 1), ("s", len(name)))
        expected += [len(name), name]
    items += (("I", 1), ("d", m)) * 3
    i = 5 if name_len else 4
    j = i + len(expected)  # position's count
    return _packer(items), operator.itemgetter(slice(i, j), j, j + 1 + m, j + 2 + 2 * m), (tuple(expected), m, m, m)


def _collision_layout(name_len: int, m: int) -> _Layout:
    """CollisionEvent with m residuals."""
    items = _header_fields(name_len) + (("?", 1), ("B", 2), ("i", 1), ("I", 1), ("i", 1), ("I", 1))
    return _packer(items + (("I", 1), ("d", m), ("d", 6))), operator.itemgetter((5 if name_len else 4) + 7), m


def cable_values_from_cdr(
    raw: bytes | memoryview, cable_count: int
) -> tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None:
    """(header.stamp [ns], position, velocity, effort) as float tuples of a little-endian
    sensor_msgs/JointState named cable_1..cable_m in that order with m values in each array, in
    one struct unpack (unvalidated values); None for any other message (joint_state_from_cdr
    decodes those, or rejects them)."""
    m = cable_count
    fast = _cached_le_unpack(raw, m, _JOINT_LE, _joint_layout)
    if fast is None:
        return None
    stamp, i, v = fast
    j = i + 2 + 2 * m  # position's first value
    return stamp, v[j : j + m], v[j + 1 + m : j + 1 + 2 * m], v[j + 2 + 2 * m : j + 2 + 3 * m]


def collision_values_from_cdr(raw: bytes | memoryview, cable_count: int) -> tuple | None:
    """(header.stamp [ns], in_collision, cable, kind, onset [ns], end [ns], residual (m floats),
    wrench_residual (6 floats)) of a little-endian cdpr_msgs/CollisionEvent with m residuals, in
    one struct unpack (unvalidated values); None for any other message (collision_fields_from_cdr
    decodes those, or rejects them)."""
    fast = _cached_le_unpack(raw, cable_count, _COLLISION_LE, _collision_layout)
    if fast is None:
        return None
    stamp, i, v = fast
    r = i + 8  # residual's first value
    onset, end = v[i + 3] * NS_PER_S + v[i + 4], v[i + 5] * NS_PER_S + v[i + 6]
    return stamp, v[i], v[i + 1], v[i + 2], onset, end, v[r : r + cable_count], v[r + cable_count : r + cable_count + 6]


# ---- encoding: published messages as CDR bytes (rclpy's Publisher.publish(bytes) -> publish_raw) ----
# Little-endian plain CDR, as rmw_fastrtps writes; every field aligned to its size counted from the
# end of the 4-byte encapsulation header, an empty sequence adding no padding (what the decoders
# above read). Padding bytes are zero here (rclpy leaves them uninitialised: compare decoded
# values, never bytes). One struct.Struct per layout (frame_id length, sequence lengths), cached.

_ENCAPSULATION_LE = b"\x00\x01\x00\x00"
_SIZES = {"i": 4, "I": 4, "B": 1, "?": 1, "d": 8, "s": 1}


@functools.lru_cache(maxsize=512)
def _packer(items: tuple[tuple[str, int], ...]) -> struct.Struct:
    """struct.Struct of a little-endian CDR body after the encapsulation header: `items` are
    (code, count) with code in i (int32), I (uint32), B (uint8), ? (bool), d (float64), s (bytes);
    count 0 items (empty sequences) are left out, with their padding."""
    fmt, pos = ["<4s"], 0
    for code, count in items:
        if count == 0:
            continue
        size = _SIZES[code]
        pad = -pos % size
        fmt.append(f"{pad}x" if pad else "")
        fmt.append(f"{count}{code}")
        pos += pad + size * count
    return struct.Struct("".join(fmt))


def _header_items(frame: bytes) -> tuple[tuple[str, int], ...]:
    """std_msgs/Header: stamp (int32 sec, uint32 nanosec), frame_id (uint32 length incl. NUL, bytes)."""
    return (("i", 1), ("I", 1), ("I", 1), ("s", len(frame) + 1))


def _header_values(stamp_ns: int, frame: bytes) -> tuple:
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return (_ENCAPSULATION_LE, sec, nanosec, len(frame) + 1, frame)


def _sequence(values: np.ndarray) -> tuple[tuple[str, int], ...]:
    return (("I", 1), ("d", len(values)))


def _frame(frame_id: str) -> bytes:
    return frame_id.encode()


_FIXED: dict[tuple[str, str], tuple[struct.Struct, bytes]] = {}
_FIXED_TAILS = {"state": (("d", 16),), "wrench": (("d", 6),), "reference": (("d", 18),), "pose": (("d", 7),)}


def _fixed(frame_id: str, kind: str) -> tuple[struct.Struct, bytes]:
    """(struct, frame bytes) of a header with frame_id then the fixed fields of `kind`, cached."""
    entry = _FIXED.get((frame_id, kind))
    if entry is None:
        frame = _frame(frame_id)
        entry = _bounded(_FIXED)[(frame_id, kind)] = (_packer(_header_items(frame) + _FIXED_TAILS[kind]), frame)
    return entry


def state_to_cdr(state: np.ndarray, stamp_ns: int, frame_id: str = "world") -> bytes:
    """cdpr_msgs/PlatformState of x = [p, theta, v, omega] (12,) stamped stamp_ns [ns], as CDR bytes;
    decodes (rclpy's deserialize_message) to state_to_msg(state, stamp_ns, frame_id)."""
    from cdpr_model.kinematics import euler_to_quaternion

    packer, frame = _fixed(frame_id, "state")
    x = np.asarray(state, dtype=float)
    v = x.tolist()
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return packer.pack(
        _ENCAPSULATION_LE, sec, nanosec, len(frame) + 1, frame, *v[0:3], *euler_to_quaternion(x[3:6]).tolist(), *v[3:12]
    )


def wrench_stamped_to_cdr(wrench: np.ndarray, stamp_ns: int, frame_id: str = "world") -> bytes:
    """geometry_msgs/WrenchStamped [f; m] (6,) [N, N m] as CDR bytes (= wrench_stamped_to_msg)."""
    packer, frame = _fixed(frame_id, "wrench")
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return packer.pack(
        _ENCAPSULATION_LE, sec, nanosec, len(frame) + 1, frame, *np.asarray(wrench, dtype=float)[:6].tolist()
    )


def tensions_to_cdr(tensions: np.ndarray, stamp_ns: int, frame_id: str = "world") -> bytes:
    """cdpr_msgs/CableTensions [N] (m,) as CDR bytes (= messages.tensions_to_msg)."""
    frame = _frame(frame_id)
    values = np.asarray(tensions, dtype=float).ravel()
    packer = _packer(_header_items(frame) + _sequence(values))
    return packer.pack(*_header_values(stamp_ns, frame), len(values), *values.tolist())


def bounds_to_cdr(
    lower: np.ndarray,
    upper: np.ndarray,
    stamp_ns: int,
    cable: int,
    phase: int,
    schedule: float,
    limited: bool = False,
    feasible_limit: float = 0.0,
    upper_held: np.ndarray | None = None,
    frame_id: str = "world",
) -> bytes:
    """cdpr_msgs/TensionBounds as CDR bytes (= messages.bounds_to_msg with the same arguments)."""
    frame = _frame(frame_id)
    lo, up = np.asarray(lower, dtype=float).ravel(), np.asarray(upper, dtype=float).ravel()
    held = np.zeros(0) if upper_held is None else np.asarray(upper_held, dtype=float).ravel()
    items = (
        _header_items(frame)
        + _sequence(lo)
        + _sequence(up)
        + (("B", 2), ("d", 1), ("?", 1), ("d", 1))
        + _sequence(held)
    )
    return _packer(items).pack(
        *_header_values(stamp_ns, frame),
        len(lo),
        *lo.tolist(),
        len(up),
        *up.tolist(),
        int(cable),
        int(phase),
        float(schedule),
        bool(limited),
        float(feasible_limit),
        len(held),
        *held.tolist(),
    )


def reference_to_cdr(pose: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray, stamp_ns: int) -> bytes:
    """cdpr_msgs/PlatformReference (pose, velocity, acceleration: float64[6] each) as CDR bytes."""
    packer, frame = _fixed("world", "reference")
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return packer.pack(
        _ENCAPSULATION_LE,
        sec,
        nanosec,
        len(frame) + 1,
        frame,
        *np.asarray(pose, dtype=float)[:6].tolist(),
        *np.asarray(velocity, dtype=float)[:6].tolist(),
        *np.asarray(acceleration, dtype=float)[:6].tolist(),
    )


def controller_status_to_cdr(
    controller: str,
    stamp_ns: int,
    *,
    lyapunov: float = 0.0,
    lyapunov_rate: float = 0.0,
    lyapunov_bound: float = 0.0,
    slack: float = 0.0,
    error: np.ndarray | None = None,
    qp_status: int = 0,
    solve_time: float = 0.0,
    tension_proposal: np.ndarray | None = None,
    wrench: np.ndarray | None = None,
    iterations: int = 0,
) -> bytes:
    """cdpr_msgs/ControllerStatus as CDR bytes (fields as in the message; None = empty / zeros)."""
    frame = b"world"
    name = controller.encode()
    err = np.zeros(0) if error is None else np.asarray(error, dtype=float).ravel()
    prop = np.zeros(0) if tension_proposal is None else np.asarray(tension_proposal, dtype=float).ravel()
    w = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float)[:6]
    items = (
        _header_items(frame)
        + (("I", 1), ("s", len(name) + 1), ("d", 4))
        + _sequence(err)
        + (("B", 1), ("d", 1))
        + _sequence(prop)
        + (("d", 6), ("I", 1))
    )
    return _packer(items).pack(
        *_header_values(stamp_ns, frame),
        len(name) + 1,
        name,
        float(lyapunov),
        float(lyapunov_rate),
        float(lyapunov_bound),
        float(slack),
        len(err),
        *err.tolist(),
        int(qp_status),
        float(solve_time),
        len(prop),
        *prop.tolist(),
        *w.tolist(),
        int(iterations),
    )


def collision_to_cdr(
    stamp_ns: int,
    in_collision: bool,
    cable: int,
    kind: int,
    onset_ns: int,
    end_ns: int,
    residual: np.ndarray,
    wrench_residual: np.ndarray,
) -> bytes:
    """cdpr_msgs/CollisionEvent as CDR bytes (onset, end: builtin_interfaces/Time of the ns stamps)."""
    frame = b"world"
    res = np.asarray(residual, dtype=float).ravel()
    items = _header_items(frame) + (("?", 1), ("B", 2), ("i", 1), ("I", 1), ("i", 1), ("I", 1)) + _sequence(res)
    items += (("d", 6),)
    onset, end = divmod(int(onset_ns), NS_PER_S), divmod(int(end_ns), NS_PER_S)
    return _packer(items).pack(
        *_header_values(stamp_ns, frame),
        bool(in_collision),
        int(cable),
        int(kind),
        *onset,
        *end,
        len(res),
        *res.tolist(),
        *np.asarray(wrench_residual, dtype=float)[:6].tolist(),
    )


def joint_state_to_cdr(
    names: Sequence[str], position: np.ndarray, velocity: np.ndarray, effort: np.ndarray, stamp_ns: int
) -> bytes:
    """sensor_msgs/JointState (name, position, velocity, effort) in frame `world` as CDR bytes."""
    frame = b"world"
    encoded = [n.encode() for n in names]
    items = _header_items(frame) + (("I", 1),)
    values: list = [len(encoded)]
    for n in encoded:
        items += (("I", 1), ("s", len(n) + 1))
        values += [len(n) + 1, n]
    for seq in (position, velocity, effort):
        arr = np.asarray(seq, dtype=float).ravel()
        items += _sequence(arr)
        values += [len(arr), *arr.tolist()]
    return _packer(items).pack(*_header_values(stamp_ns, frame), *values)


def pose_stamped_to_cdr(pose: np.ndarray, stamp_ns: int, frame_id: str = "world") -> bytes:
    """geometry_msgs/PoseStamped of [x, y, z, ZYX angles] (6,) [m, rad] as CDR bytes (position and
    the quaternion of the angles, as state_to_msg writes the pose)."""
    from cdpr_model.kinematics import euler_to_quaternion

    packer, frame = _fixed(frame_id, "pose")
    p = np.asarray(pose, dtype=float)
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return packer.pack(
        _ENCAPSULATION_LE, sec, nanosec, len(frame) + 1, frame, *p[0:3].tolist(), *euler_to_quaternion(p[3:6]).tolist()
    )


def wrap_state_to_cdr(
    stamp_ns: int,
    wrapped: np.ndarray,
    wrapped_length: np.ndarray,
    straight_length: np.ndarray,
    point_c: np.ndarray,
    point_d: np.ndarray,
    obstacle_force: np.ndarray,
    obstacle_pose: np.ndarray | None,
) -> bytes:
    """cdpr_msgs/WrapState as CDR bytes: wrapped (m,) bool, wrapped_length / straight_length (m,) [m],
    point_c / point_d (m, 3) [m], obstacle_force (3,) [N], obstacle_pose = position + quaternion
    xyzw (7,) or None (no obstacle: obstacle_present false, identity pose)."""
    frame = b"world"
    flags = [bool(w) for w in wrapped]
    lengths = np.asarray(wrapped_length, dtype=float).ravel()
    straight = np.asarray(straight_length, dtype=float).ravel()
    c, d = (np.asarray(p, dtype=float).reshape(-1, 3) for p in (point_c, point_d))
    pose = np.array([0, 0, 0, 0, 0, 0, 1.0]) if obstacle_pose is None else np.asarray(obstacle_pose, dtype=float)
    items = _header_items(frame) + (("I", 1), ("?", len(flags))) + _sequence(lengths) + _sequence(straight)
    items += (("I", 1), ("d", c.size), ("I", 1), ("d", d.size), ("d", 3), ("d", 7), ("?", 1))
    return _packer(items).pack(
        *_header_values(stamp_ns, frame),
        len(flags),
        *flags,
        len(lengths),
        *lengths.tolist(),
        len(straight),
        *straight.tolist(),
        len(c),
        *c.ravel().tolist(),
        len(d),
        *d.ravel().tolist(),
        *np.asarray(obstacle_force, dtype=float)[:3].tolist(),
        *pose.tolist(),
        obstacle_pose is not None,
    )
