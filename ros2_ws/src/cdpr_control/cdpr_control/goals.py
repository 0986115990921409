"""Runtime goals (cdpr_msgs/action/MoveTo): one minimum-jerk pose segment and its validation.

Pure core (numpy, no rclpy) used by the controller's MoveTo action server
(cdpr_control.move_to_server). A goal moves the reference y_d = [x, y, z, roll, pitch, yaw]
[m, rad] from where it is now to a target along the straight line in pose space with the
minimum-jerk profile s(tau) of cdpr_control.trajectory; before its start the segment holds its
start, after its end its target.

Validation here is this package's own (small) goal check: finite values, a positive and bounded
duration, and static feasibility of the poses along the segment under the current tension
bounds (cdpr_model.feasibility.can_produce of the hold wrench -w_g with the straight-cable
W(p, theta)), and the target inside the description's frame_bounds. It does not look at
cable-cable or cable-obstacle interference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdpr_model.description import RobotDescription
from cdpr_model.feasibility import can_produce, hold_wrench
from cdpr_model.kinematics import straight_wrench_matrix

from .trajectory import minimum_jerk_profile

MAX_GOAL_DURATION = 600.0  # [s]
FEASIBILITY_SAMPLES = 21  # poses checked along a segment (both ends included)


class GoalRejected(ValueError):
    """A MoveTo goal that must not be executed; str() names the field and the reason."""


@dataclass(frozen=True)
class PoseSegment:
    """Minimum-jerk segment from ``start`` (6,) to ``target`` (6,) [m, rad] over ``duration`` [s],
    starting at reference time ``t0`` [s]. Same interface as Trajectory (sample, duration)."""

    start: np.ndarray
    target: np.ndarray
    t0: float
    duration: float

    @classmethod
    def hold(cls, pose: np.ndarray, t0: float = 0.0) -> PoseSegment:
        """A segment that holds ``pose`` (6,) for ever."""
        pose = np.asarray(pose, dtype=float)
        return cls(pose, pose, float(t0), 1.0)

    @property
    def end_time(self) -> float:
        """Reference time [s] at which the target is reached."""
        return self.t0 + self.duration

    def progress(self, t: float) -> float:
        """(t - t0) / duration clipped to [0, 1]."""
        return float(min(1.0, max(0.0, (t - self.t0) / self.duration)))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_d (6,), yd_dot (6,), yd_ddot (6,)) at reference time t [s]."""
        tau = self.progress(t)
        s, ds, dds = minimum_jerk_profile(tau)
        delta = self.target - self.start
        if tau >= 1.0 or tau <= 0.0:
            ds = dds = 0.0
        return self.start + s * delta, (ds / self.duration) * delta, (dds / self.duration**2) * delta


def static_feasible(robot: RobotDescription, pose: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """Can the cables within [lower, upper] [N] hold the platform at rest at ``pose`` (6,)?"""
    w_matrix = straight_wrench_matrix(robot.exit_points, robot.anchors, pose[0:3], pose[3:6])
    return can_produce(w_matrix, hold_wrench(robot.gravity_wrench), lower, upper)


def validate_move_goal(
    robot: RobotDescription,
    start: np.ndarray,
    target: np.ndarray,
    duration: float,
    lower: np.ndarray,
    upper: np.ndarray,
    samples: int = FEASIBILITY_SAMPLES,
) -> None:
    """Raise GoalRejected naming the field and the reason when the segment start -> target (6,)
    [m, rad] over ``duration`` [s] is not executable under the bounds [lower, upper] (m,) [N]."""
    target = np.asarray(target, dtype=float)
    if target.shape != (6,) or not np.all(np.isfinite(target)):
        raise GoalRejected("position/euler_zyx: the target pose must be 6 finite numbers")
    if not (np.isfinite(duration) and 0.0 < duration <= MAX_GOAL_DURATION):
        raise GoalRejected(f"duration: must be in (0, {MAX_GOAL_DURATION:g}] s, got {duration!r}")
    if np.any(np.abs(target[3:5]) >= np.pi / 2):
        raise GoalRejected("euler_zyx: roll and pitch must be within (-90, 90) deg")
    frame = np.asarray(robot.frame_bounds, dtype=float)
    if np.any(frame):
        for axis, (value, (lo, hi)) in enumerate(zip(target[0:3], frame)):
            if not lo <= value <= hi:
                raise GoalRejected(f"position.{'xyz'[axis]}: {value:g} m is outside the frame [{lo:g}, {hi:g}] m")
    for s in np.linspace(0.0, 1.0, samples):
        pose = start + s * (target - start)
        if not static_feasible(robot, pose, lower, upper):
            where = "the target" if s == 1.0 else f"{100 * s:.0f} % of the way"
            raise GoalRejected(
                f"position/euler_zyx: pose {np.round(pose, 3).tolist()} ({where}) is outside the "
                "static-feasible workspace under the current tension bounds"
            )
