"""Reference trajectory of the pick-and-place task (docs/design.md §6 and §10).

Minimum-jerk (quintic) segments from the scenario's start position through the way-points, with
zero velocity and acceleration at every way-point, and a constant orientation theta_d. Before
t = 0 the start position is held, after the last segment the last way-point is held.

Output y_d = [x, y, z, roll, pitch, yaw] [m, rad] and its first two time derivatives
[m/s, rad/s] and [m/s^2, rad/s^2] (Euler-angle rates, as the controllers' output y).
"""

from __future__ import annotations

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
    # derived in __post_init__: start time of each segment and the end time, (k+1,) [s]
    _starts: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.points.shape[0] < 2:
            raise ValueError("trajectory points: need at least a start and one way-point, shape (k+1, 3)")
        if self.durations.shape != (self.points.shape[0] - 1,) or not np.all(self.durations > 0):
            raise ValueError("trajectory durations: need one positive duration [s] per segment")
        object.__setattr__(self, "_starts", np.concatenate(([0.0], np.cumsum(self.durations))))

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
        y_d = np.concatenate((self.points[-1], self.orientation))
        velocity = np.zeros(6)
        acceleration = np.zeros(6)
        if t <= 0.0:
            y_d[:3] = self.points[0]
        elif t < self._starts[-1]:
            k = int(np.searchsorted(self._starts, t, side="right")) - 1
            k = min(max(k, 0), self.durations.size - 1)
            period = self.durations[k]
            s, ds, dds = minimum_jerk_profile((t - self._starts[k]) / period)
            delta = self.points[k + 1] - self.points[k]
            y_d[:3] = self.points[k] + s * delta
            velocity[:3] = (ds / period) * delta
            acceleration[:3] = (dds / period**2) * delta
        return y_d, velocity, acceleration
