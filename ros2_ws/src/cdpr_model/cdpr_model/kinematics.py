"""Kinematics of a CDPR platform with ZYX Euler angles and world-frame angular velocity.

Conventions (docs/design.md §2): theta = (roll phi, pitch vartheta, yaw psi),
R = Rz(psi) Ry(vartheta) Rx(phi); omega = E(theta) theta_dot with
E = [[c_psi c_th, -s_psi, 0], [s_psi c_th, c_psi, 0], [-s_th, 0, 1]] and T = E^-1.
Anchor of cable i in the world: B_i = p + R b_i.
"""

from __future__ import annotations

import math

import numpy as np


def rotation_zyx_entries(theta: np.ndarray | tuple[float, float, float]) -> tuple[float, ...]:
    """The 9 entries of R = Rz(yaw) Ry(pitch) Rx(roll), row-major, as floats (theta = (roll,
    pitch, yaw) [rad]); for scalar hot paths that also need R as an array (rotation_zyx)."""
    roll, pitch, yaw = theta.tolist() if isinstance(theta, np.ndarray) else theta
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


def rotation_zyx(theta: np.ndarray) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) for theta = (roll, pitch, yaw) [rad]."""
    return np.array(rotation_zyx_entries(theta)).reshape(3, 3)


def euler_rate_to_omega(theta: np.ndarray) -> np.ndarray:
    """E(theta) with omega = E theta_dot (world-frame angular velocity) [-]."""
    cp, sp = math.cos(theta[1]), math.sin(theta[1])
    cy, sy = math.cos(theta[2]), math.sin(theta[2])
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def omega_to_euler_rate(theta: np.ndarray) -> np.ndarray:
    """T(theta) = E(theta)^-1 with theta_dot = T omega; singular at pitch = +-pi/2."""
    cp, sp = math.cos(theta[1]), math.sin(theta[1])
    cy, sy = math.cos(theta[2]), math.sin(theta[2])
    if abs(cp) < 1e-9:
        raise ValueError("Euler-angle singularity: pitch = +-90 deg")
    return np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * sp / cp, sy * sp / cp, 1.0]])


def omega_to_euler_rate_derivative(theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
    """T_dot = dT/dt = -T E_dot T for the Euler rates theta_dot [rad/s]."""
    cp, sp = math.cos(theta[1]), math.sin(theta[1])
    cy, sy = math.cos(theta[2]), math.sin(theta[2])
    dp, dy = theta_dot[1], theta_dot[2]
    e_dot = np.array(
        [
            [-sy * cp * dy - cy * sp * dp, -cy * dy, 0.0],
            [cy * cp * dy - sy * sp * dp, -sy * dy, 0.0],
            [-cp * dp, 0.0, 0.0],
        ]
    )
    t = omega_to_euler_rate(theta)
    rate: np.ndarray = -t @ e_dot @ t
    return rate


def anchors_world(position: np.ndarray, rotation: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """B_i = p + R b_i for all cables, (m, 3) [m]."""
    points: np.ndarray = position + anchors @ rotation.T
    return points


_ONES3 = np.ones(3)


def row_norms(vectors: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows of an (m, 3) array (row sums by a product: for m = 8 faster
    than np.linalg.norm or einsum)."""
    norms: np.ndarray = np.sqrt((vectors * vectors) @ _ONES3)
    return norms


def straight_cables(exit_points: np.ndarray, anchor_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight cable lengths ||A_i - B_i|| [m] (m,) and unit vectors from B_i towards A_i (m, 3)."""
    vectors = exit_points - anchor_points
    lengths = row_norms(vectors)
    return lengths, vectors / lengths[:, None]


_NEXT = np.array((1, 2, 0))  # column k -> k + 1 (mod 3)
_AFTER_NEXT = np.array((2, 0, 1))  # column k -> k + 2 (mod 3)


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (m, 3) arrays, transposed: (3, m) (a view; faster than np.cross).

    (a x b)_k = a_{k+1} b_{k+2} - a_{k+2} b_{k+1} (indices mod 3) for all rows and columns at once:
    4 column permutations, 2 products and a difference (the products and differences of the
    componentwise formula, the same values)."""
    a_next, a_after = a.take(_NEXT, axis=1), a.take(_AFTER_NEXT, axis=1)
    cross: np.ndarray = a_next * b.take(_AFTER_NEXT, axis=1) - a_after * b.take(_NEXT, axis=1)
    return cross.T


def stacked_wrench_map(lever_arms: np.ndarray) -> np.ndarray:
    """M (6, 3m) with M @ F.ravel() = [sum_i f_i; sum_i r_i x f_i] for forces F (m, 3) applied at
    lever arms r_i (m, 3) [m]: blocks [I3; [r_i]x] side by side. One product gives the resultant
    force and moment of all cables (the plant's Runge-Kutta stages use it with body-frame b_i)."""
    m = lever_arms.shape[0]
    out = np.zeros((6, 3 * m))
    for i, (x, y, z) in enumerate(np.asarray(lever_arms, dtype=float).tolist()):
        out[0:3, 3 * i : 3 * i + 3] = np.eye(3)
        out[3:6, 3 * i : 3 * i + 3] = ((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0))
    return out


def anchor_velocities(velocity: np.ndarray, omega: np.ndarray, lever_arms: np.ndarray) -> np.ndarray:
    """B_i_dot = v + omega x (R b_i) for all anchors (m, 3) [m/s] (one 3x3 product)."""
    wx, wy, wz = omega
    skew_t = np.array(((0.0, wz, -wy), (-wz, 0.0, wx), (wy, -wx, 0.0)))  # [omega]x^T
    velocities: np.ndarray = velocity + lever_arms @ skew_t
    return velocities


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (scalar arithmetic on Python floats, the same IEEE products and
    differences as on numpy scalars; faster than np.cross, or than indexing, for one pair)."""
    ax, ay, az = a.tolist() if isinstance(a, np.ndarray) else a
    bx, by, bz = b.tolist() if isinstance(b, np.ndarray) else b
    return np.array((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx))


def wrench_matrix(units: np.ndarray, lever_arms: np.ndarray) -> np.ndarray:
    """W (6, m), column i = [u_i; (R b_i) x u_i] (equation (3)); lever_arms = R b_i (m, 3)."""
    out = np.empty((6, units.shape[0]))
    out[:3] = units.T
    out[3:] = cross_rows(lever_arms, units)
    return out


def straight_wrench_matrix(
    exit_points: np.ndarray, anchors: np.ndarray, position: np.ndarray, theta: np.ndarray
) -> np.ndarray:
    """W(p, theta) of the straight-cable model (what controllers and the allocator use)."""
    rotation = rotation_zyx(theta)
    lever = anchors @ rotation.T
    _, units = straight_cables(exit_points, position + lever)
    return wrench_matrix(units, lever)


def euler_to_quaternion(theta: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    hr, hp, hy = 0.5 * theta[0], 0.5 * theta[1], 0.5 * theta[2]
    cr, sr, cp, sp, cy, sy = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp), math.cos(hy), math.sin(hy)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def quaternion_to_euler(quaternion: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) [rad] of a quaternion (x, y, z, w)."""
    x, y, z, w = (float(q) for q in quaternion)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])
