"""Visualisation geometry for the plant's MarkerArray (pure numpy, no rclpy).

Frame outline, each cable as a polyline (its wrapped path) coloured by tension, platform box,
obstacle cylinder. Colours go from green (tau_min) to red (tau_max).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np


def frame_edges(bounds: np.ndarray) -> np.ndarray:
    """(24, 3) endpoints of the 12 edges of the axis-aligned frame box bounds (3, 2) [m]."""
    corners = np.array([[bounds[0, i], bounds[1, j], bounds[2, k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.array([corners[i] for pair in pairs for i in pair])


def tension_colour(tension: float, tension_min: float, tension_max: float) -> tuple[float, float, float]:
    """RGB in [0, 1]: green at tension_min, red at tension_max (clipped)."""
    x = (float(tension) - tension_min) / max(tension_max - tension_min, 1e-9)
    x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x  # np.clip's values (scalar: no numpy call)
    return (x, 1.0 - x, 0.0)


def quaternion_z_to(axis: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) rotating the local z axis onto the unit vector `axis`."""
    z = np.array([0.0, 0.0, 1.0])
    a = axis / np.linalg.norm(axis)
    d = float(z @ a)
    if d < -1.0 + 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    q = np.concatenate((np.cross(z, a), [1.0 + d]))
    return q / np.linalg.norm(q)


_QUATERNIONS: dict[bytes, np.ndarray] = {}  # quaternion_z_to by the axis' bytes (an obstacle keeps its axis)


def quaternion_z_to_cached(axis: np.ndarray) -> np.ndarray:
    """quaternion_z_to(axis), memoised on the bytes of `axis` (the same values; at most 64 kept).
    The result is read-only (shared)."""
    key = np.asarray(axis, dtype=float).tobytes()
    q = _QUATERNIONS.get(key)
    if q is None:
        if len(_QUATERNIONS) >= 64:
            _QUATERNIONS.clear()
        q = quaternion_z_to(np.asarray(axis, dtype=float))
        q.flags.writeable = False
        _QUATERNIONS[key] = q
    return q


# ---- visualization_msgs/MarkerArray as CDR bytes -------------------------------------------------
# (XCDR1 little endian, what rclpy's serialize_message writes; alignment counted from the end of the
# 4-byte encapsulation header.) Marker (ROS 2 Jazzy): header, ns, id, type, action, pose (7 doubles),
# scale (3 doubles), color (4 float32), lifetime (int32 sec, uint32 nanosec), frame_locked, points
# (Point[]: 3 doubles each), colors (ColorRGBA[]), texture_resource, texture (CompressedImage:
# header, format, uint8[] data), uv_coordinates (UVCoordinate[]), text, mesh_resource, mesh_file
# (MeshFile: filename, uint8[] data), mesh_use_embedded_materials.

_ENCAPSULATION_LE = b"\x00\x01\x00\x00"
_I = struct.Struct("<I")


class _CdrWriter:
    """Appends CDR primitives to a bytearray with their alignment (after the encapsulation header)."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(_ENCAPSULATION_LE)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf += bytes(pad)

    def pack(self, size: int, fmt: struct.Struct, *values: object) -> None:
        """Values of one struct whose first item needs `size`-byte alignment (and none inside more)."""
        self.align(size)
        self.buf += fmt.pack(*values)

    def string(self, text: bytes) -> None:
        self.align(4)
        self.buf += _I.pack(len(text) + 1)
        self.buf += text
        self.buf += b"\x00"


_STAMP = struct.Struct("<iI")
_INT3 = struct.Struct("<iii")
_POSE_SCALE = struct.Struct("<10d")
_COLOR_LIFETIME = struct.Struct("<4fiI?")
_EMPTY_TAIL_COUNT = struct.Struct("<I")


def _marker_cdr(
    w: _CdrWriter,
    stamp: tuple[int, int],
    frame_id: bytes,
    ns: bytes,
    mid: int,
    mtype: int,
    pose: tuple[float, ...],
    scale: tuple[float, float, float],
    colour: tuple[float, float, float, float],
    points: list[float],
) -> None:
    """One visualization_msgs/Marker (action ADD, lifetime 0, not frame locked, no per-point
    colours, texture, text or mesh); points: flattened x, y, z of each point [m]."""
    w.pack(4, _STAMP, *stamp)
    w.string(frame_id)
    w.string(ns)
    w.pack(4, _INT3, mid, mtype, 0)  # action ADD = 0
    w.pack(8, _POSE_SCALE, *pose, *scale)
    w.pack(4, _COLOR_LIFETIME, *colour, 0, 0, False)
    w.align(4)
    w.buf += _I.pack(len(points) // 3)
    if points:
        w.align(8)
        w.buf += struct.pack(f"<{len(points)}d", *points)
    w.pack(4, _I, 0)  # colors
    w.string(b"")  # texture_resource
    w.pack(4, _STAMP, 0, 0)  # texture.header.stamp
    w.string(b"")  # texture.header.frame_id
    w.string(b"")  # texture.format
    w.pack(4, _I, 0)  # texture.data
    w.pack(4, _I, 0)  # uv_coordinates
    w.string(b"")  # text
    w.string(b"")  # mesh_resource
    w.string(b"")  # mesh_file.filename
    w.pack(4, _I, 0)  # mesh_file.data
    w.buf += b"\x00"  # mesh_use_embedded_materials


# Marker.type values (visualization_msgs/Marker constants)
CUBE, CYLINDER, LINE_STRIP, LINE_LIST = 1, 3, 4, 5
IDENTITY_POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class MarkerSpec:
    """One marker of the plant's MarkerArray: namespace, id, type, pose (x, y, z, qx, qy, qz, qw),
    scale, colour (r, g, b, a) and points (flattened x, y, z [m]), as plain floats."""

    ns: str
    id: int
    type: int
    pose: tuple[float, ...]
    scale: tuple[float, float, float]
    colour: tuple[float, float, float, float]
    points: list[float]


def marker_array_cdr(markers: list[MarkerSpec], stamp_ns: int, frame_id: str = "world") -> bytes:
    """visualization_msgs/MarkerArray of `markers`, every header stamped stamp_ns [ns] in frame_id, as
    CDR bytes (what serialize_message writes for the same MarkerArray message object)."""
    stamp = divmod(int(stamp_ns), 1_000_000_000)
    frame = frame_id.encode()
    w = _CdrWriter()
    w.buf += _I.pack(len(markers))
    for mk in markers:
        _marker_cdr(w, stamp, frame, mk.ns.encode(), mk.id, mk.type, mk.pose, mk.scale, mk.colour, mk.points)
    return bytes(w.buf)
