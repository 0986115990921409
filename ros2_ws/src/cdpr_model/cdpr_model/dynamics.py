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
from .kinematics import cross3, omega_to_euler_rate, omega_to_euler_rate_derivative, rotation_zyx


def euler_rates(theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """theta_dot = T(theta) omega [rad/s] (scalar form of kinematics.omega_to_euler_rate)."""
    cp, sp = math.cos(theta[1]), math.sin(theta[1])
    cy, sy = math.cos(theta[2]), math.sin(theta[2])
    if abs(cp) < 1e-9:
        raise ValueError("Euler-angle singularity: pitch = +-90 deg")
    wx, wy, wz = omega
    yaw_part = (cy * wx + sy * wy) / cp
    return np.array((yaw_part, cy * wy - sy * wx, yaw_part * sp + wz))


def world_inertia(inertia_body: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """I_w = R I_b R^T [kg m^2]."""
    return rotation @ inertia_body @ rotation.T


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
    """[v_dot; omega_dot] (6,) from (3) given the cable wrench W tau (6,) [N, N m]."""
    total = np.array(cable_wrench, dtype=float)
    if external_wrench is not None:
        total += external_wrench
    out = np.empty(6)
    _accelerations(description, rotation, omega, total[:3], total[3:], out)
    return out


def _accelerations(description: RobotDescription, rotation: np.ndarray, omega: np.ndarray,
                   force: np.ndarray, torque: np.ndarray, out: np.ndarray) -> None:
    """Write [v_dot; omega_dot] of (3) into out (6,). Evaluated in the body frame: with
    omega_b = R^T omega, omega_dot = R I_b^-1 (R^T tau - omega_b x I_b omega_b), which equals
    I_w^-1 (tau - omega x I_w omega) with I_w = R I_b R^T."""
    out[0:3] = force / description.mass
    out[2] -= description.gravity
    omega_body = omega @ rotation
    h = description.inertia @ omega_body
    wb0, wb1, wb2 = omega_body
    torque_body = torque @ rotation
    torque_body[0] -= wb1 * h[2] - wb2 * h[1]
    torque_body[1] -= wb2 * h[0] - wb0 * h[2]
    torque_body[2] -= wb0 * h[1] - wb1 * h[0]
    out[3:6] = rotation @ (description.inverse_inertia @ torque_body)


def rigid_body_derivative(description: RobotDescription, state: np.ndarray, rotation: np.ndarray,
                          force: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """x_dot = [v, T(theta) omega, v_dot, omega_dot] (12,) of (3) for the total applied force (3,)
    [N] and torque (3,) [N m] about the reference point, gravity added here; R = R(theta)."""
    out = np.empty(12)
    out[0:3] = state[6:9]
    out[3:6] = euler_rates(state[3:6], state[9:12])
    _accelerations(description, rotation, state[9:12], force, torque, out[6:12])
    return out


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
    total = np.array(cable_wrench, dtype=float)
    if external_wrench is not None:
        total += external_wrench
    return rigid_body_derivative(description, state, rotation, total[:3], total[3:])


def output_dynamics(
    description: RobotDescription, state: np.ndarray, wrench_matrix: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Output dynamics (12): y_ddot = F_p + G_p u.

    Returns (F_p (6,), G_p (6, m), y_dot (6,)) with y = [p; theta], y_dot = [v; T omega],
    G_p = [U/m; T I_w^-1 M], F_p = [(0, 0, -g); T_dot omega - T I_w^-1 (omega x I_w omega)].
    """
    theta, omega = state[3:6], state[9:12]
    rotation = rotation_zyx(theta)
    inertia_w = world_inertia(description.inertia, rotation)
    inv_inertia_w = rotation @ description.inverse_inertia @ rotation.T
    t = omega_to_euler_rate(theta)
    theta_dot = t @ omega
    t_dot = omega_to_euler_rate_derivative(theta, theta_dot)
    t_inv_i = t @ inv_inertia_w
    g_p = np.vstack((wrench_matrix[:3] / description.mass, t_inv_i @ wrench_matrix[3:]))
    f_p = np.concatenate(
        (
            [0.0, 0.0, -description.gravity],
            t_dot @ omega - t_inv_i @ cross3(omega, inertia_w @ omega),
        )
    )
    return f_p, g_p, np.concatenate((state[6:9], theta_dot))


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
    return world_inertia(description.inertia, rotation) @ state[9:12]
