"""Workspace validation of goals and paths (issue 17): inside the frame and statically feasible.

A pose is *admissible* when its reference point lies inside the frame (the bounding box of the
exit points A_i in x and y; in z from the description's frame floor, or 0, up to the highest
exit point), shrunk by `frame_margin` [m], and the static hold wrench -w_g is producible with
tensions inside the shrunk box [tau_min + delta, tau_max - delta], delta = tension_margin *
(tau_max - tau_min) (the static wrench-feasible workspace with margin; cdpr_model.feasibility).
Pure functions (numpy, no rclpy), used at scenario load for every way-point and the sampled
minimum-jerk path between them, and reusable for runtime goals (e.g. a MoveTo action).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .description import RobotDescription
from .feasibility import can_produce, hold_wrench
from .kinematics import straight_wrench_matrix

FRAME_MARGIN = 0.05  # m, default clearance of the reference point from the frame's box
TENSION_MARGIN = 0.05  # fraction of tau_max - tau_min kept free at both tension bounds
PATH_SAMPLE_PERIOD = 0.05  # s, spacing of the path samples checked between way-points


@dataclass(frozen=True)
class PathViolation:
    """The first inadmissible point of a path: way-point index (1-based; 0 = the start pose, k =
    the segment towards way-point k), time [s] from the start of the path, position [m], reason."""

    waypoint: int
    time: float
    position: np.ndarray
    reason: str
    target: np.ndarray | None = None

    def message(self) -> str:
        p = ", ".join(f"{v:.3f}" for v in self.position)
        if self.waypoint == 0:
            return f"the start pose ({p}) m: {self.reason}"
        target = "" if self.target is None else " (" + ", ".join(f"{v:.3f}" for v in self.target) + ") m"
        return (
            f"segment to way-point W{self.waypoint}{target}: at t = "
            f"{self.time:.2f} s the path is at ({p}) m, {self.reason}"
        )


def frame_box(robot: RobotDescription) -> np.ndarray:
    """(3, 2) [min, max] per axis [m]: exit-point bounding box in x, y; z from the frame floor up
    to the highest exit point."""
    exits = robot.exit_points
    box = np.column_stack((exits.min(axis=0), exits.max(axis=0)))
    floor = robot.frame_bounds[2, 0] if np.any(robot.frame_bounds) else 0.0
    box[2] = (floor, exits[:, 2].max())
    return box


def pose_violation(
    robot: RobotDescription,
    position: np.ndarray,
    orientation: np.ndarray,
    frame_margin: float = FRAME_MARGIN,
    tension_margin: float = TENSION_MARGIN,
) -> str | None:
    """None if the pose (position [m], ZYX angles [rad]) is admissible, else the reason."""
    box = frame_box(robot)
    low, high = box[:, 0] + frame_margin, box[:, 1] - frame_margin
    for axis, name in enumerate("xyz"):
        if not low[axis] <= position[axis] <= high[axis]:
            return (
                f"outside the frame: {name} = {position[axis]:.3f} m not in [{low[axis]:.3f}, {high[axis]:.3f}] m "
                f"(exit-point box with a {frame_margin:g} m margin)"
            )
    delta = tension_margin * (robot.tension_max - robot.tension_min)
    wrench = straight_wrench_matrix(
        robot.exit_points, robot.anchors, np.asarray(position, float), np.asarray(orientation, float)
    )
    if not can_produce(wrench, hold_wrench(robot.gravity_wrench), robot.tension_min + delta, robot.tension_max - delta):
        return (
            f"outside the static wrench-feasible workspace: no tensions in [tau_min + {delta[0]:.3g}, "
            f"tau_max - {delta[0]:.3g}] N hold the platform there"
        )
    return None


def minimum_jerk_position(tau: np.ndarray) -> np.ndarray:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 for tau in [0, 1] (vectorised)."""
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def path_violation(
    robot: RobotDescription,
    points: np.ndarray,
    durations: np.ndarray,
    orientation: np.ndarray,
    sample_period: float = PATH_SAMPLE_PERIOD,
    frame_margin: float = FRAME_MARGIN,
    tension_margin: float = TENSION_MARGIN,
) -> PathViolation | None:
    """First inadmissible point of the piecewise minimum-jerk path through `points` (k+1, 3) [m]
    (points[0] = start) with `durations` (k,) [s], checking every way-point and samples at most
    `sample_period` s apart, in time order; None if the whole path is admissible."""
    check = dict(frame_margin=frame_margin, tension_margin=tension_margin)
    reason = pose_violation(robot, points[0], orientation, **check)
    if reason:
        return PathViolation(0, 0.0, np.asarray(points[0], float), reason)
    start = 0.0
    for k, duration in enumerate(durations):
        count = max(2, int(np.ceil(duration / sample_period)))
        tau = np.linspace(0.0, 1.0, count + 1)[1:]
        samples = points[k] + minimum_jerk_position(tau)[:, None] * (points[k + 1] - points[k])
        samples[-1] = points[k + 1]  # the way-point itself, exactly
        for t, p in zip(start + tau * duration, samples):  # in time order: the first violation is reported
            reason = pose_violation(robot, p, orientation, **check)
            if reason:
                return PathViolation(k + 1, float(t), np.asarray(p, float), reason, np.asarray(points[k + 1], float))
        start += float(duration)
    return None


_LEVEL = np.zeros(3)  # default orientation of goal_violation [rad] (read only)


def goal_violation(
    robot: RobotDescription,
    start: np.ndarray,
    goal: np.ndarray,
    duration: float,
    orientation: np.ndarray = _LEVEL,
    **margins: float,
) -> PathViolation | None:
    """A runtime goal (e.g. MoveTo): the minimum-jerk move from `start` to `goal` [m] in `duration` s."""
    return path_violation(
        robot, np.vstack((start, goal)).astype(float), np.array([float(duration)]), orientation, **margins
    )
