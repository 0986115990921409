"""Visualisation geometry for the plant's MarkerArray (pure numpy, no rclpy).

Frame outline, each cable as a polyline (its wrapped path) coloured by tension, platform box,
obstacle cylinder. Colours go from green (tau_min) to red (tau_max).
"""

from __future__ import annotations

import numpy as np


def frame_edges(bounds: np.ndarray) -> np.ndarray:
    """(24, 3) endpoints of the 12 edges of the axis-aligned frame box bounds (3, 2) [m]."""
    corners = np.array([[bounds[0, i], bounds[1, j], bounds[2, k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.array([corners[i] for pair in pairs for i in pair])


def tension_colour(tension: float, tension_min: float, tension_max: float) -> tuple[float, float, float]:
    """RGB in [0, 1]: green at tension_min, red at tension_max (clipped)."""
    x = float(np.clip((tension - tension_min) / max(tension_max - tension_min, 1e-9), 0.0, 1.0))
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
