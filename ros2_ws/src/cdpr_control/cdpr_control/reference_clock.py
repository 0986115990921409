"""The realtime controller's reference clock (docs/design.md §9, "Reference clock").

A realtime controller advances its reference time tau [s] by the stamp differences of the states
it ticks on, so that the reference runs with the plant's simulated (or the drives') time. While
the platform does not follow (position error above ``error_limit`` [m]: commands not applied yet,
the plant's safe hold, a blocked platform) the clock pauses. A paused reference is a hold: the
pose of the trajectory at the paused tau with zero velocity and acceleration, so the controller
brings the platform back to that pose (keeping the paused instant's velocity as feed-forward
while the pose stood still asked the platform to move on at speed and settle about Kd/Kp x v
ahead of the frozen pose, an error that need never fall below the limit: the pause locked in).

When the error is back within the limit the clock resumes through a time scaling: its rate
sigma = dtau/dt rises from 0 to 1 over ``resume_time`` [s] as the minimum-jerk profile s(u),
u = elapsed / resume_time, so tau advances by resume_time * (I(u1) - I(u0)) over a tick with
I(u) = integral of s = 2.5 u^4 - 3 u^5 + u^6 (I(1) = 1/2). The reference of trajectory y(tau) is
then y(tau), sigma y'(tau), sigma^2 y''(tau) + sigma_dot y'(tau): the exact time derivatives of
the scaled path, so the resumed reference starts at rest (no velocity step the platform would
have to jump to) and never asks for motion the path does not have. At full rate (sigma = 1) the
reference is the trajectory's own sample, unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .trajectory import minimum_jerk_profile

RESUME_TIME = 0.5  # s, the rate's rise from 0 to 1 after a pause

Sample = tuple[np.ndarray, np.ndarray, np.ndarray]


class Path(Protocol):
    """A reference path: (y (6,), y' (6,), y'' (6,)) [m, rad; per s; per s^2] at time tau [s]
    (cdpr_control.trajectory.Trajectory, cdpr_control.goals.PoseSegment)."""

    def sample(self, t: float) -> Sample: ...


def resume_integral(u: float) -> float:
    """I(u) = integral_0^u s(v) dv of the minimum-jerk profile s (u in [0, 1]; linear beyond): the
    reference time [in units of resume_time] covered u resume times after a pause ended."""
    if u >= 1.0:
        return 0.5 + (u - 1.0)
    u = max(u, 0.0)
    u4 = u**4
    return u4 * (2.5 + u * (-3.0 + u))


def scaled_sample(sample: Sample, rate: float, rate_dot: float) -> Sample:
    """The reference of a path sample (y, y', y'') at time tau when tau advances at rate
    sigma = dtau/dt [-] with sigma_dot [1/s]: (y, sigma y', sigma^2 y'' + sigma_dot y')."""
    y, dy, ddy = sample
    if rate == 1.0 and rate_dot == 0.0:
        return y, dy, ddy
    return y, rate * dy, rate * rate * ddy + rate_dot * dy


@dataclass
class ReferenceClock:
    """Reference time ``time`` [s] of a realtime controller; see the module docstring.

    ``advance(dt, position_error, error_limit)`` once per tick (dt [s] the stamp difference to the
    previous tick, position_error [m] the previous tick's, error_limit [m], 0 = never pause), then
    ``reference(path)`` the tick's reference."""

    time: float
    resume_time: float = RESUME_TIME
    paused: bool = False
    resumed_for: float = float("inf")  # s since the last pause ended (inf: never paused, full rate)

    def __post_init__(self) -> None:
        if not self.resume_time > 0.0:
            raise ValueError(f"resume_time must be > 0 s, got {self.resume_time!r}")

    def advance(self, dt: float, position_error: float, error_limit: float) -> bool:
        """One tick dt [s] later: paused (True, time unchanged) while error_limit > 0 and
        position_error > error_limit; else tau advances at the (resuming) rate. Returns paused."""
        if error_limit > 0.0 and position_error > error_limit:
            self.paused = True
            return True
        if self.paused:
            self.paused, self.resumed_for = False, 0.0
        u0 = self.resumed_for / self.resume_time
        self.resumed_for += dt
        u1 = self.resumed_for / self.resume_time
        if u0 >= 1.0:
            self.time += dt
        else:
            self.time += self.resume_time * (resume_integral(u1) - resume_integral(u0))
        return False

    def rate(self) -> tuple[float, float]:
        """(sigma = dtau/dt [-], sigma_dot [1/s]) now: (0, 0) paused, the resume profile, (1, 0)."""
        if self.paused:
            return 0.0, 0.0
        u = self.resumed_for / self.resume_time
        if u >= 1.0:
            return 1.0, 0.0
        s, ds, _ = minimum_jerk_profile(u)
        return s, ds / self.resume_time

    def reference(self, path: Path, time: float | None = None) -> Sample:
        """(y_d, yd_dot, yd_ddot) (6,) each of `path` at `time` (default the clock's tau [s]) as the
        clock runs: a hold of the pose when paused, scaled while resuming, the sample itself at
        full rate."""
        return scaled_sample(path.sample(self.time if time is None else time), *self.rate())


@dataclass(frozen=True)
class ClockedPath:
    """`path` as `clock` runs it: sample(t) = clock.reference(path, t) (the interface of a
    Trajectory, for cdpr_control.controllers.controller_step)."""

    path: Path
    clock: ReferenceClock

    def sample(self, t: float) -> Sample:
        return self.clock.reference(self.path, t)


__all__ = ["RESUME_TIME", "ClockedPath", "Path", "ReferenceClock", "resume_integral", "scaled_sample"]
