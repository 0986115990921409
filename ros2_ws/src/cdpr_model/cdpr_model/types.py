"""Typed values the cores exchange: platform state parts, stamped values, the straight-cable geometry.

The platform state stays a float64 vector x (12,) = [p (3) m, theta (3) rad ZYX roll/pitch/yaw,
v (3) m/s world, omega (3) rad/s world] inside the math (vectorised, exact through messages);
where it crosses a module boundary its parts are read with the accessors below instead of raw
slices. Stamps are integer nanoseconds (cdpr_model.timebase).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .description import RobotDescription
from .kinematics import anchors_world, rotation_zyx, straight_cables, wrench_matrix

STATE_SIZE = 12
POSITION = slice(0, 3)  # p [m]
ORIENTATION = slice(3, 6)  # theta [rad], ZYX Euler angles (roll, pitch, yaw)
LINEAR_VELOCITY = slice(6, 9)  # v [m/s], world frame
ANGULAR_VELOCITY = slice(9, 12)  # omega [rad/s], world frame
POSE = slice(0, 6)  # [p, theta]
TWIST = slice(6, 12)  # nu = [v, omega]


def position(state: np.ndarray) -> np.ndarray:
    """p (3,) [m] of x (12,) (a view)."""
    return state[POSITION]


def orientation(state: np.ndarray) -> np.ndarray:
    """theta (3,) [rad] ZYX of x (12,) (a view)."""
    return state[ORIENTATION]


def linear_velocity(state: np.ndarray) -> np.ndarray:
    """v (3,) [m/s] world of x (12,) (a view)."""
    return state[LINEAR_VELOCITY]


def angular_velocity(state: np.ndarray) -> np.ndarray:
    """omega (3,) [rad/s] world of x (12,) (a view)."""
    return state[ANGULAR_VELOCITY]


def pose(state: np.ndarray) -> np.ndarray:
    """[p, theta] (6,) of x (12,) (a view)."""
    return state[POSE]


def twist(state: np.ndarray) -> np.ndarray:
    """nu = [v, omega] (6,) of x (12,) (a view)."""
    return state[TWIST]


def finite_vector(values: Any, name: str, size: int, error: type[Exception] = ValueError) -> np.ndarray:
    """`values` as a finite float64 vector of shape (size,) (units as given).

    Raises `error` naming `name` when the shape differs or a value is NaN/inf.
    """
    arr = np.asarray(values, dtype=float)
    if arr.shape != (size,):
        raise error(f"{name}: expected {size} values, got shape {arr.shape}")
    if not np.isfinite(arr).all():  # (the ndarray method: ~1 µs cheaper than np.all per call)
        raise error(f"{name}: non-finite value")
    return arr


def make_state(
    position: np.ndarray,
    orientation: np.ndarray,
    linear_velocity: np.ndarray | None = None,
    angular_velocity: np.ndarray | None = None,
) -> np.ndarray:
    """x (12,) from its parts (velocities default to 0)."""
    zero = np.zeros(3)
    return np.concatenate(
        (
            position,
            orientation,
            zero if linear_velocity is None else linear_velocity,
            zero if angular_velocity is None else angular_velocity,
        )
    ).astype(float)


@dataclass(frozen=True)
class StampedState:
    """A platform state x (12,) measured at stamp [ns]."""

    stamp: int
    state: np.ndarray

    @property
    def position(self) -> np.ndarray:
        return position(self.state)

    @property
    def orientation(self) -> np.ndarray:
        return orientation(self.state)

    @property
    def twist(self) -> np.ndarray:
        return twist(self.state)


@dataclass(frozen=True)
class StampedBounds:
    """Tension bounds lower, upper (m,) [N] in force from stamp [ns] (lower <= upper)."""

    stamp: int
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        if np.shape(self.lower) != np.shape(self.upper) or np.any(np.asarray(self.lower) > np.asarray(self.upper)):
            raise ValueError("StampedBounds: lower and upper must have one shape and lower <= upper")


@dataclass(frozen=True)
class StraightGeometry:
    """Straight-cable model at one pose, computed once per tick and shared by its users.

    rotation (3, 3) R(theta); lever_arms (m, 3) R b_i [m]; lengths (m,) ||A_i - B_i|| [m];
    units (m, 3) unit vectors B_i -> A_i; wrench_matrix W (6, m) (w = W tau, about p)."""

    rotation: np.ndarray
    lever_arms: np.ndarray
    lengths: np.ndarray
    units: np.ndarray
    wrench_matrix: np.ndarray


def straight_geometry(description: RobotDescription, state: np.ndarray) -> StraightGeometry:
    """StraightGeometry at the pose of x (12,) (the same numbers as
    kinematics.straight_wrench_matrix and the detector's straight lengths)."""
    rotation = rotation_zyx(orientation(state))
    lever = description.anchors @ rotation.T
    lengths, units = straight_cables(description.exit_points, position(state) + lever)
    return StraightGeometry(rotation, lever, lengths, units, wrench_matrix(units, lever))


__all__ = [
    "ANGULAR_VELOCITY",
    "LINEAR_VELOCITY",
    "ORIENTATION",
    "POSE",
    "POSITION",
    "STATE_SIZE",
    "TWIST",
    "StampedBounds",
    "StampedState",
    "StraightGeometry",
    "anchors_world",
    "angular_velocity",
    "linear_velocity",
    "make_state",
    "orientation",
    "pose",
    "position",
    "straight_geometry",
    "twist",
]
