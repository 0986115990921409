"""Rigid-body dynamics of the platform (equation (3)) and the output dynamics (12).

State x = [p, theta, v, omega] in R^12 (position [m], ZYX Euler angles [rad], world velocity
[m/s], world angular velocity [rad/s]).
I_s(theta) v_dot + C(theta, omega) = W tau + w_e + w_g, I_s = blockdiag(m I3, R I_b R^T),
C = [0; omega x (R I_b R^T) omega].
"""

from __future__ import annotations

import math

import numpy as np

from .description import RobotDescription
from .kinematics import cross3, rotation_zyx, rotation_zyx_entries


def world_inertia(inertia_body: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """I_w = R I_b R^T [kg m^2]."""
    inertia_world: np.ndarray = rotation @ inertia_body @ rotation.T
    return inertia_world


def spatial_inertia(mass: float, inertia_world: np.ndarray) -> np.ndarray:
    """I_s = blockdiag(m I3, I_w) (6, 6)."""
    out = np.zeros((6, 6))
    out[0, 0] = out[1, 1] = out[2, 2] = mass
    out[3:, 3:] = inertia_world
    return out


def coriolis_wrench(inertia_world: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """C = [0; omega x I_w omega] (6,) [N, N m]."""
    return np.concatenate((np.zeros(3), cross3(omega, inertia_world @ omega)))


def platform_acceleration(
    description: RobotDescription,
    rotation: np.ndarray,
    omega: np.ndarray,
    cable_wrench: np.ndarray,
    external_wrench: np.ndarray | None = None,
) -> np.ndarray:
    """[v_dot; omega_dot] (6,) from (3) given the cable wrench W tau (6,) [N, N m], world frame."""
    total = np.array(cable_wrench, dtype=float)
    if external_wrench is not None:
        total += external_wrench
    state = np.zeros(12)
    state[9:12] = omega
    return rigid_body_derivative(description, state, rotation, total[:3], total[3:])[6:12]


def body_frame_derivative(
    description: RobotDescription, state: np.ndarray, rotation_entries: tuple[float, ...], wrench_body: np.ndarray
) -> np.ndarray:
    """x_dot = [v, T(theta) omega, v_dot, omega_dot] (12,) of (3) for the applied wrench
    [f_b; tau_b] (6,) [N, N m] about the reference point in the platform frame
    (f_b = R^T f, tau_b = R^T tau); gravity is added here; rotation_entries: the 9 entries of
    R = R(theta), row-major (kinematics.rotation_zyx_entries).

    Evaluated in the body frame with omega_b = R^T omega:
    v_dot = R f_b / m - g e_z,  omega_dot = R I_b^-1 (tau_b - omega_b x I_b omega_b),
    which equals I_w^-1 (tau - omega x I_w omega) with I_w = R I_b R^T. Scalar arithmetic: for
    one 12-state this is several times faster than a dozen small numpy calls (the plant
    evaluates it four times per RK4 step).
    """
    _, _, _, _, pitch, yaw, vx, vy, vz, wx, wy, wz = state.tolist()
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_entries
    fx, fy, fz, tx, ty, tz = wrench_body.tolist()
    i00, i01, i02, i10, i11, i12, i20, i21, i22 = description.inertia_scalars
    j00, j01, j02, j10, j11, j12, j20, j21, j22 = description.inverse_inertia_scalars
    inv_mass = 1.0 / description.mass
    # omega_b = R^T omega and h_b = I_b omega_b
    bx = r00 * wx + r10 * wy + r20 * wz
    by = r01 * wx + r11 * wy + r21 * wz
    bz = r02 * wx + r12 * wy + r22 * wz
    hx = i00 * bx + i01 * by + i02 * bz
    hy = i10 * bx + i11 * by + i12 * bz
    hz = i20 * bx + i21 * by + i22 * bz
    # tau_b - omega_b x h_b, then alpha_b = I_b^-1 (...)
    qx = tx - (by * hz - bz * hy)
    qy = ty - (bz * hx - bx * hz)
    qz = tz - (bx * hy - by * hx)
    ax = j00 * qx + j01 * qy + j02 * qz
    ay = j10 * qx + j11 * qy + j12 * qz
    az = j20 * qx + j21 * qy + j22 * qz
    # theta_dot = T(theta) omega (kinematics.omega_to_euler_rate)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    if abs(cp) < 1e-9:
        raise ValueError("Euler-angle singularity: pitch = +-90 deg")
    yaw_part = (cy * wx + sy * wy) / cp
    return np.array(
        (
            vx,
            vy,
            vz,
            yaw_part,
            cy * wy - sy * wx,
            yaw_part * sp + wz,
            (r00 * fx + r01 * fy + r02 * fz) * inv_mass,
            (r10 * fx + r11 * fy + r12 * fz) * inv_mass,
            (r20 * fx + r21 * fy + r22 * fz) * inv_mass - description.gravity,
            r00 * ax + r01 * ay + r02 * az,
            r10 * ax + r11 * ay + r12 * az,
            r20 * ax + r21 * ay + r22 * az,
        )
    )


def rigid_body_derivative(
    description: RobotDescription, state: np.ndarray, rotation: np.ndarray, force: np.ndarray, torque: np.ndarray
) -> np.ndarray:
    """x_dot = [v, T(theta) omega, v_dot, omega_dot] (12,) of (3) for the total applied force (3,)
    [N] and torque (3,) [N m] about the reference point in the world frame, gravity added here;
    R = R(theta). (body_frame_derivative with f_b = R^T f, tau_b = R^T tau.)"""
    wrench_body = np.concatenate(
        (np.asarray(force, dtype=float) @ rotation, np.asarray(torque, dtype=float) @ rotation)
    )
    return body_frame_derivative(description, state, tuple(rotation.ravel().tolist()), wrench_body)


def state_derivative(
    description: RobotDescription,
    state: np.ndarray,
    cable_wrench: np.ndarray,
    external_wrench: np.ndarray | None = None,
    rotation: np.ndarray | None = None,
) -> np.ndarray:
    """x_dot = [v, T(theta) omega, v_dot, omega_dot] (12,); rotation = R(theta) if already known."""
    if rotation is None:
        rotation = rotation_zyx(state[3:6])
    total = total_wrench(cable_wrench, external_wrench)
    return rigid_body_derivative(description, state, rotation, total[:3], total[3:])


def total_wrench(wrench: np.ndarray, external_wrench: np.ndarray | None = None) -> np.ndarray:
    """w + w_e (6,) [N, N m] as a new float array (w alone when external_wrench is None)."""
    total = np.array(wrench, dtype=float)
    if external_wrench is not None:
        total += external_wrench
    return total


def output_dynamics(
    description: RobotDescription, state: np.ndarray, wrench_matrix: np.ndarray, rotation: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Output dynamics (12): y_ddot = F_p + G_p u.

    Returns (F_p (6,), G_p (6, m), y_dot (6,)) with y = [p; theta], y_dot = [v; T omega],
    G_p = [U/m; T I_w^-1 M], F_p = [(0, 0, -g); T_dot omega - T I_w^-1 (omega x I_w omega)].
    Scalar arithmetic for T, theta_dot and T_dot omega = -T (E_dot theta_dot), one 3x3 chain
    K = T R I_b^-1 R^T for G_p and I_w omega = R I_b R^T omega as three products: the same terms as the matrix
    form (kinematics.omega_to_euler_rate, omega_to_euler_rate_derivative, world_inertia) to
    rounding, in half the time (a dozen 3x3 numpy calls cost more than the arithmetic).
    rotation: R(theta) (3, 3) of this state when the caller has it (e.g. StraightGeometry.rotation).
    """
    _, _, _, roll, pitch, yaw, vx, vy, vz, wx, wy, wz = state.tolist()
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    if abs(cp) < 1e-9:
        raise ValueError("Euler-angle singularity: pitch = +-90 deg")
    # T(theta) (kinematics.omega_to_euler_rate) and theta_dot = T omega
    t00, t01, t10, t11, t20, t21 = cy / cp, sy / cp, -sy, cy, cy * sp / cp, sy * sp / cp
    rd = t00 * wx + t01 * wy
    pd = t10 * wx + t11 * wy
    yd = t20 * wx + t21 * wy + wz
    # T_dot omega = -T E_dot T omega = -T (E_dot theta_dot)
    ex = (-sy * cp * yd - cy * sp * pd) * rd - cy * yd * pd
    ey = (cy * cp * yd - sy * sp * pd) * rd - sy * yd * pd
    ez = -cp * pd * rd
    tdx = -(t00 * ex + t01 * ey)
    tdy = -(t10 * ex + t11 * ey)
    tdz = -(t20 * ex + t21 * ey + ez)
    # K = T I_w^-1 = T R I_b^-1 R^T (3, 3) and q = omega x I_w omega with I_w omega = R I_b R^T omega
    if rotation is None:
        rotation = np.array(rotation_zyx_entries((roll, pitch, yaw))).reshape(3, 3)
    t = np.array(((t00, t01, 0.0), (t10, t11, 0.0), (t20, t21, 1.0)))
    k = (t @ rotation) @ (description.inverse_inertia @ rotation.T)
    hx, hy, hz = (rotation @ (description.inertia @ (state[9:12] @ rotation))).tolist()
    kc = k @ (wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx)
    g_p = np.empty((6, wrench_matrix.shape[1]))
    np.divide(wrench_matrix[:3], description.mass, out=g_p[:3])
    np.matmul(k, wrench_matrix[3:], out=g_p[3:])
    f_p = np.array((0.0, 0.0, -description.gravity, tdx - kc[0], tdy - kc[1], tdz - kc[2]))
    return f_p, g_p, np.array((vx, vy, vz, rd, pd, yd))


def kinetic_energy(description: RobotDescription, state: np.ndarray) -> float:
    """T = 1/2 m |v|^2 + 1/2 omega^T I_w omega [J]."""
    rotation = rotation_zyx(state[3:6])
    omega = state[9:12]
    return 0.5 * description.mass * float(state[6:9] @ state[6:9]) + 0.5 * float(
        omega @ world_inertia(description.inertia, rotation) @ omega
    )


def angular_momentum(description: RobotDescription, state: np.ndarray) -> np.ndarray:
    """World angular momentum about the centre of mass, I_w omega [kg m^2/s]."""
    rotation = rotation_zyx(state[3:6])
    momentum: np.ndarray = world_inertia(description.inertia, rotation) @ state[9:12]
    return momentum
