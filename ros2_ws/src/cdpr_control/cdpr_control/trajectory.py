"""Reference trajectory of the pick-and-place task (docs/design.md §6 and §10).

Minimum-jerk (quintic) segments from the scenario's start position through the way-points, with
zero velocity and acceleration at every way-point, and a constant orientation theta_d. Before
t = 0 the start position is held, after the last segment the last way-point is held.

Output y_d = [x, y, z, roll, pitch, yaw] [m, rad] and its first two time derivatives
[m/s, rad/s] and [m/s^2, rad/s^2] (Euler-angle rates, as the controllers' output y).
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

from cdpr_model.scenario import Scenario


def minimum_jerk_profile(tau: float) -> tuple[float, float, float]:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and ds/dtau, d2s/dtau2 for tau in [0, 1]."""
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


@dataclass(frozen=True)
class Trajectory:
    """Piecewise minimum-jerk path through `points` (k+1, 3) [m] with `durations` (k,) [s].

    points[0] is the start position; orientation (3,) [rad] is constant along the path.
    """

    points: np.ndarray
    durations: np.ndarray
    orientation: np.ndarray
    # derived in __post_init__: start time of each segment and the end time, (k+1,) [s], the same as a
    # list and the durations as a list (bisect and float arithmetic per sample), the segment
    # displacements (k, 3) [m] and the held poses before the start and after the end (6,)
    _starts: np.ndarray = field(init=False, repr=False, compare=False)
    _start_list: list[float] = field(init=False, repr=False, compare=False)
    _duration_list: list[float] = field(init=False, repr=False, compare=False)
    _deltas: np.ndarray = field(init=False, repr=False, compare=False)
    _first_pose: np.ndarray = field(init=False, repr=False, compare=False)
    _last_pose: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.points.shape[0] < 2:
            raise ValueError("trajectory points: need at least a start and one way-point, shape (k+1, 3)")
        if self.durations.shape != (self.points.shape[0] - 1,) or not np.all(self.durations > 0):
            raise ValueError("trajectory durations: need one positive duration [s] per segment")
        starts = np.concatenate(([0.0], np.cumsum(self.durations)))
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_start_list", starts.tolist())
        object.__setattr__(self, "_duration_list", self.durations.tolist())
        object.__setattr__(self, "_deltas", np.diff(self.points, axis=0))
        object.__setattr__(self, "_first_pose", np.concatenate((self.points[0], self.orientation)))
        object.__setattr__(self, "_last_pose", np.concatenate((self.points[-1], self.orientation)))

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Trajectory:
        """Start position -> trajectory.waypoints with trajectory.segment_durations."""
        spec = scenario.trajectory
        points = np.vstack((scenario.start_position[None, :], spec.waypoints)).astype(float)
        return cls(points, np.asarray(spec.segment_durations, dtype=float), np.asarray(spec.orientation, dtype=float))

    @property
    def duration(self) -> float:
        """Total duration of the path [s]."""
        return float(self._starts[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_d (6,), yd_dot (6,), yd_ddot (6,)) at time t [s]."""
        velocity = np.zeros(6)
        acceleration = np.zeros(6)
        starts = self._start_list
        if t <= 0.0:
            y_d = self._first_pose.copy()
        elif t < starts[-1]:
            k = min(max(bisect_right(starts, t) - 1, 0), len(self._duration_list) - 1)
            period = self._duration_list[k]
            s, ds, dds = minimum_jerk_profile((t - starts[k]) / period)
            delta = self._deltas[k]
            y_d = self._last_pose.copy()
            y_d[:3] = self.points[k] + s * delta
            velocity[:3] = (ds / period) * delta
            acceleration[:3] = (dds / period**2) * delta
        else:
            y_d = self._last_pose.copy()
        return y_d, velocity, acceleration
