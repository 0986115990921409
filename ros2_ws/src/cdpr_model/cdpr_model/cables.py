"""Elastic cable stretch and the cable-length Jacobian (shared by the sensing models and the
state estimator; the plant's dynamics keep the cables inelastic, docs/design.md §4).

Linear elastic cable of axial stiffness EA [N]: a cable whose unstretched (paid-out) length is
L0 has under tension tau the length L = L0 (1 + tau / EA). Hence
    L0 = L EA / (EA + tau),   stretch = L - L0 = L tau / (EA + tau)  (~ tau L / EA for tau << EA).
Only the free length between the exit point A_i and the anchor B_i is counted (the drum-to-pulley
segment is taken as inextensible or calibrated out).
"""

from __future__ import annotations

import numpy as np

from .kinematics import euler_rate_to_omega, rotation_zyx, straight_cables, wrench_matrix


def unstretched_length(length: np.ndarray, tension: np.ndarray, stiffness_ea: np.ndarray) -> np.ndarray:
    """L0 = L EA / (EA + tau) [m] of cables of geometric length L [m] under tension tau [N], (m,)."""
    unstretched: np.ndarray = length * stiffness_ea / (stiffness_ea + np.maximum(tension, 0.0))
    return unstretched


def stretched_length(unstretched: np.ndarray, tension: np.ndarray, stiffness_ea: np.ndarray) -> np.ndarray:
    """L = L0 (1 + tau / EA) [m]: the geometric length of a paid-out length L0 [m] under tau [N], (m,)."""
    stretched: np.ndarray = unstretched * (1.0 + np.maximum(tension, 0.0) / stiffness_ea)
    return stretched


def length_jacobian(exit_points: np.ndarray, anchors: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight cable lengths l(pose) (m,) [m] and J = dl/d[p, theta] (m, 6) at pose = [p, theta].

    dl_i = -u_i . dp - ((R b_i) x u_i) . delta_phi with delta_phi = E(theta) d_theta (world-frame
    small rotation), i.e. J = -W^T blockdiag(I3, E(theta)) with W the wrench matrix of (3).
    """
    rotation = rotation_zyx(pose[3:6])
    lever = anchors @ rotation.T
    lengths, units = straight_cables(exit_points, pose[0:3] + lever)
    w = wrench_matrix(units, lever)
    jac = -w.T.copy()
    jac[:, 3:] = jac[:, 3:] @ euler_rate_to_omega(pose[3:6])
    return lengths, jac


def twist_jacobian(exit_points: np.ndarray, anchors: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """J_nu = -W^T (m, 6): l_dot = J_nu [v; omega] with omega the world-frame angular velocity."""
    rotation = rotation_zyx(pose[3:6])
    lever = anchors @ rotation.T
    _, units = straight_cables(exit_points, pose[0:3] + lever)
    return -wrench_matrix(units, lever).T


def compensate_stretch(
    lengths: np.ndarray, rates: np.ndarray, tensions: np.ndarray, stiffness_ea: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(geometric lengths L = L0 (1 + tau/EA) [m], rates L0_dot (1 + tau/EA) [m/s]) of encoder
    readings L0, L0_dot (m,) under the measured tensions tau (m,) [N] (tau_dot term neglected)."""
    scale = 1.0 + np.maximum(tensions, 0.0) / stiffness_ea
    return lengths * scale, rates * scale
