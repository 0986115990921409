"""State estimation of a CDPR platform from winch encoders, measured tensions and an optional
motion-capture tracker (pure numpy, no rclpy, no simulator: a real robot runs the same code).

Per cable sample at stamp t_k (lengths l0 (m,) [m] = paid-out unstretched lengths, rates (m,)
[m/s], tensions tau (m,) [N]):
1. Stretch compensation: geometric length l_i = l0_i (1 + tau_i / EA_i) (cdpr_model.cables), rate
   l_dot_i = l0_dot_i (1 + tau_i / EA_i).
2. Forward kinematics by Levenberg-Marquardt on x = [p, theta]: minimise ||l(x) - l||^2 with
   l(x) = ||A_i - p - R(theta) b_i|| and J = dl/dx (cdpr_model.cables.length_jacobian), warm
   started at the previous FK pose; step (J^T J + mu diag(J^T J)) dx = -J^T r, mu adapted (x0.3 on
   success, x10 on failure), stop at |dx| < `step_tolerance` or `max_iterations`.
   The FK residual r = l - l(x_fk) (m,) [m] is what no pose can explain: with m = 8 > 6 it lies
   in the 2-D null space of J^T (r = (I - J J^+) (l - l(x_true)) to first order), and its RMS is
   the fit quality.
3. Twist by least squares from the rates: nu = [v; omega] = J_nu^+ l_dot, J_nu = -W^T.
4. Tracker fusion (optional): a complementary filter on the FK pose bias, with the tracker's
   latency handled by stamp (a delayed-measurement correction). The FK poses of the last
   `history_seconds` are kept by stamp; a tracker sample captured at s (received later) is
   compared with the FK pose *of stamp s*: e = y_tracker(s) - x_fk(s) (angles wrapped to
   (-pi, pi]); a sample ahead of the latest cable sample waits until that stamp's FK pose
   exists; the bias b (6,) follows b <- b + g (e - b) with g = 1 - exp(-dt_trk / T_b),
   T_b = `tracker_time_constant` [s]. The published pose at t_k is x_fk(t_k) + b: the encoders
   give the fast motion, the tracker removes their slow error (e.g. the pose shift a wrapped
   cable causes). A sample whose stamp is not in the history (too old, or ahead) is rejected and
   counted. The raw error e (tracker minus FK at the same stamp, not minus the bias) is exported
   as `tracker_innovation` for the detector (the bias would learn a persistent contact away).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cdpr_model.cables import compensate_stretch, length_jacobian, twist_jacobian
from cdpr_model.description import RobotDescription
from cdpr_model.types import finite_vector


class EstimatorInputError(ValueError):
    """A malformed or non-finite estimator input (rejected, counted, never applied)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """max_iterations: LM iterations per sample; step_tolerance [m, rad]; initial_damping mu [-];
    tracker_time_constant T_b [s]; history_seconds: FK pose history for the tracker [s];
    compensate_stretch: use the measured tensions to undo the elastic stretch."""

    max_iterations: int = 20
    step_tolerance: float = 1e-12
    initial_damping: float = 1e-3
    tracker_time_constant: float = 0.1
    history_seconds: float = 1.0
    compensate_stretch: bool = True


@dataclass(frozen=True)
class Estimate:
    """One estimator output at `stamp` [s].

    state (12,): [p, theta, v, omega] published on `state`; fk_pose (6,): the FK pose alone;
    residual (m,) [m]: FK residual l - l(x_fk); fit_rms [m]; iterations; converged;
    tracker_innovation (6,) [m, rad]: e = y(s) - x_fk(s) of the latest tracker sample (zeros before any);
    tracker_stamp [s] of that sample (nan if none); bias (6,) the tracker-estimated FK bias.
    """

    stamp: float
    state: np.ndarray
    fk_pose: np.ndarray
    residual: np.ndarray
    fit_rms: float
    iterations: int
    converged: bool
    tracker_innovation: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tracker_stamp: float = math.nan
    bias: np.ndarray = field(default_factory=lambda: np.zeros(6))


def wrap_angles(angles: np.ndarray) -> np.ndarray:
    """Angles mapped to (-pi, pi] [rad]."""
    return -np.remainder(-angles + math.pi, 2.0 * math.pi) + math.pi


def forward_kinematics(
    robot: RobotDescription,
    lengths: np.ndarray,
    initial_pose: np.ndarray,
    max_iterations: int = 20,
    step_tolerance: float = 1e-12,
    damping: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Levenberg-Marquardt FK: the pose [p, theta] (6,) whose straight cable lengths best fit
    `lengths` (m,) [m], from `initial_pose` (6,). Returns (pose, residual l - l(pose) (m,),
    iterations, converged)."""
    x = np.array(initial_pose, dtype=float)
    model, jac = length_jacobian(robot.exit_points, robot.anchors, x)
    residual = lengths - model
    cost = float(residual @ residual)
    mu = damping
    for iteration in range(1, max_iterations + 1):
        normal = jac.T @ jac
        gradient = jac.T @ residual
        step = np.linalg.solve(normal + mu * np.diag(np.diag(normal)), gradient)
        trial = x + step
        trial_model, trial_jac = length_jacobian(robot.exit_points, robot.anchors, trial)
        trial_residual = lengths - trial_model
        trial_cost = float(trial_residual @ trial_residual)
        if trial_cost <= cost:
            x, jac, residual, cost = trial, trial_jac, trial_residual, trial_cost
            mu = max(mu * 0.3, 1e-12)
            if float(np.max(np.abs(step))) < step_tolerance:
                return x, residual, iteration, True
        else:
            mu *= 10.0
            if mu > 1e8:
                return x, residual, iteration, float(np.max(np.abs(step))) < 1e-6
    converged = float(np.max(np.abs(jac.T @ residual))) < 1e-10
    return x, residual, max_iterations, converged


class StateEstimator:
    """FK + twist + tracker fusion; call update() once per cable sample with increasing stamps and
    add_tracker() for each tracker sample (any order relative to update, stamps by capture)."""

    def __init__(
        self, robot: RobotDescription, initial_pose: np.ndarray, config: EstimatorConfig = EstimatorConfig()
    ) -> None:
        self.robot = robot
        self.config = config
        self.m = robot.cable_count
        self.pose = np.array(initial_pose, dtype=float)[:6]
        self.bias = np.zeros(6)
        self.innovation = np.zeros(6)
        self.tracker_stamp = math.nan
        self.history: OrderedDict[int, np.ndarray] = OrderedDict()  # stamp [ns] -> FK pose
        self.rejected_inputs = 0
        self.rejected_tracker = 0
        self.last_stamp: float | None = None
        self._last_tracker_stamp: float | None = None
        self._pending: list[tuple[float, np.ndarray]] = []  # tracker samples ahead of the FK history

    def compensated(
        self, lengths: np.ndarray, rates: np.ndarray, tensions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(geometric lengths (m,) [m], their rates (m,) [m/s]) from encoder readings and tensions."""
        if not self.config.compensate_stretch:
            return lengths, rates
        return compensate_stretch(lengths, rates, tensions, self.robot.cable_stiffness_ea)

    def update(self, stamp: float, lengths: Any, rates: Any, tensions: Any) -> Estimate:
        """Estimate at `stamp` [s] from encoder lengths [m], rates [m/s] and tensions [N] (m,) each.
        Raises EstimatorInputError (nothing changed) for a malformed sample or a non-increasing stamp."""
        if not (isinstance(stamp, (int, float)) and math.isfinite(stamp)):
            raise EstimatorInputError(f"stamp: must be finite seconds, got {stamp!r}")
        if self.last_stamp is not None and stamp <= self.last_stamp:
            raise EstimatorInputError(f"stamp: {stamp:.9f} s is not after the last {self.last_stamp:.9f} s")
        lengths = finite_vector(lengths, "lengths", self.m, EstimatorInputError)
        rates = finite_vector(rates, "length_rates", self.m, EstimatorInputError)
        tensions = finite_vector(tensions, "tensions", self.m, EstimatorInputError)
        geometric, geometric_rates = self.compensated(lengths, rates, tensions)
        c = self.config
        pose, residual, iterations, converged = forward_kinematics(
            self.robot, geometric, self.pose, c.max_iterations, c.step_tolerance, c.initial_damping
        )
        if not converged or not np.all(np.isfinite(pose)):
            pose = pose if np.all(np.isfinite(pose)) else self.pose
        self.pose = pose
        self.last_stamp = float(stamp)
        self._remember(stamp, pose)
        due = [sample for sample in self._pending if sample[0] <= stamp + 1e-6]
        self._pending = [sample for sample in self._pending if sample[0] > stamp + 1e-6]
        for sample_stamp, sample_pose in due:
            self.add_tracker(sample_stamp, sample_pose)
        twist = np.linalg.lstsq(
            twist_jacobian(self.robot.exit_points, self.robot.anchors, pose), geometric_rates, rcond=None
        )[0]
        fused = pose + self.bias
        return Estimate(
            stamp=float(stamp),
            state=np.concatenate((fused, twist)),
            fk_pose=pose.copy(),
            residual=residual,
            fit_rms=float(np.sqrt(np.mean(residual**2))),
            iterations=iterations,
            converged=converged,
            tracker_innovation=self.innovation.copy(),
            tracker_stamp=self.tracker_stamp,
            bias=self.bias.copy(),
        )

    def _remember(self, stamp: float, pose: np.ndarray) -> None:
        key = int(round(stamp * 1e9))
        self.history[key] = pose
        horizon = key - int(self.config.history_seconds * 1e9)
        while self.history and next(iter(self.history)) < horizon:
            self.history.popitem(last=False)

    def fk_pose_at(self, stamp: float) -> np.ndarray | None:
        """The FK pose of cable sample `stamp` [s] (within 1 microsecond), or None."""
        key = int(round(stamp * 1e9))
        pose = self.history.get(key)
        if pose is not None:
            return pose
        near = [k for k in self.history if abs(k - key) <= 1000]
        return self.history[near[0]] if near else None

    def add_tracker(self, stamp: float, pose: Any) -> bool:
        """Fuse a tracker pose [p, theta] (6,) captured at `stamp` [s]. Returns False (counted in
        rejected_tracker) when the stamp has no FK pose in the history or the pose is malformed; a
        stamp ahead of the latest cable sample is kept until update() reaches it."""
        try:
            pose = finite_vector(pose, "tracker pose", 6, EstimatorInputError)
        except EstimatorInputError:
            self.rejected_tracker += 1
            return False
        if self.last_stamp is None or stamp > self.last_stamp + 1e-6:
            if len(self._pending) < 100:
                self._pending.append((float(stamp), pose))
                return True
            self.rejected_tracker += 1
            return False
        reference = self.fk_pose_at(stamp)
        if reference is None or (self._last_tracker_stamp is not None and stamp <= self._last_tracker_stamp):
            self.rejected_tracker += 1
            return False
        error = pose - reference
        error[3:] = wrap_angles(error[3:])
        dt = 0.01 if self._last_tracker_stamp is None else stamp - self._last_tracker_stamp
        gain = 1.0 - math.exp(-dt / self.config.tracker_time_constant)
        self.innovation = error
        self.bias = self.bias + gain * (error - self.bias)
        self._last_tracker_stamp = float(stamp)
        self.tracker_stamp = float(stamp)
        return True
