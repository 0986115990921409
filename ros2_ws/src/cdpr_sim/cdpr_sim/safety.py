"""Safety layer between the tension commands and every plant backend (pure core, no rclpy).

Every plant step the layer turns the latest valid tension command into the tensions that are
written to the backend (simulator or drives):

- validation: a command of the wrong size or with a non-finite value is rejected and counted,
  never applied;
- clamp: an accepted command is clipped to [tau_min, tau_max] of the robot description (counted
  when it had to be clipped);
- rate limit: the written tensions move by at most ``max_tension_rate * dt`` [N] per plant step
  (counted per limited step). When the limit is not active the command passes through bit for bit
  (lockstep runs stay identical to the unguarded simulator);
- watchdog (realtime only): no valid command for ``watchdog_timeout_ns`` [ns] -> SAFE_HOLD;
- SAFE_HOLD: a local hold of the pose measured when the last valid command was accepted. The
  cables produce w = -w_g - M(theta) (omega_n^2 e + 2 zeta omega_n nu) (static hold of eq. (3)
  at rest plus a spatial-inertia-scaled PD on the pose error e and the twist nu), allocated
  within [tau_min, tau_max] with the straight-cable W(p, theta) at the measured pose: one box QP
  per step (cdpr_model.qp), regularised towards the static hold tensions of the held pose
  (cdpr_model.distribution.static_hold_tensions, computed once per hold); the closest feasible
  wrench if w is not feasible. A valid command leaves SAFE_HOLD (the rate limit smooths the
  transition);
- ESTOP: latched SAFE_HOLD of the pose at engagement; commands are validated but not applied;
  `release` returns to SAFE_HOLD until the next valid command arrives.

States: NORMAL, SAFE_HOLD, ESTOP. Times are integer nanoseconds (cdpr_model.timebase) of any
monotonic clock chosen by the caller (wall clock in realtime, sim time in lockstep where the
watchdog is off); seconds appear only in the rate limit's step (max_tension_rate x dt).
"""

from __future__ import annotations

import hmac
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cdpr_model.description import RobotDescription
from cdpr_model.distribution import distribute_tensions, static_hold_wrench
from cdpr_model.distribution import static_hold_tensions as _static_hold_tensions
from cdpr_model.dynamics import spatial_inertia, world_inertia
from cdpr_model.kinematics import rotation_zyx, straight_wrench_matrix
from cdpr_model.limits import MAX_TENSION_ABS
from cdpr_model.timebase import ns_to_seconds
from cdpr_model.types import orientation, pose, position, twist

NORMAL = "NORMAL"
SAFE_HOLD = "SAFE_HOLD"
ESTOP = "ESTOP"
STATES = (NORMAL, SAFE_HOLD, ESTOP)
HOLD_REGULARISATION = 1e-6  # weight of ||tau - tau_static||^2 in the hold allocation [1]


@dataclass(frozen=True)
class SafetyConfig:
    """max_tension_rate [N/s] (inf = no limit); watchdog_timeout_ns [ns] (None = off, lockstep);
    hold_frequency [Hz] and hold_damping_ratio [-] of the SAFE_HOLD PD."""

    max_tension_rate: float = 500.0
    watchdog_timeout_ns: int | None = 100_000_000
    hold_frequency: float = 2.5
    hold_damping_ratio: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_tension_rate", "hold_frequency", "hold_damping_ratio"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and not math.isnan(value)):
                raise ValueError(
                    f"safety config '{name}': must be a positive number (inf = off where allowed), got {value!r}"
                )
        if math.isinf(self.hold_frequency) or math.isinf(self.hold_damping_ratio):
            raise ValueError("safety config: hold_frequency and hold_damping_ratio must be finite")
        timeout = self.watchdog_timeout_ns
        if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, int) or timeout <= 0):
            raise ValueError(
                f"safety config 'watchdog_timeout_ns': must be a positive integer [ns] or None (off), got {timeout!r}"
            )


@dataclass(frozen=True)
class Transition:
    """A change of safety state at `time_ns` [ns] with its reason."""

    time_ns: int
    previous: str
    state: str
    reason: str


def orientation_error(theta: np.ndarray, theta_ref: np.ndarray) -> np.ndarray:
    """World-frame rotation error of R(theta) relative to R(theta_ref): vee(Q - Q^T)/2 with
    Q = R R_ref^T, i.e. sin(angle) * axis [rad] (the rotation vector for small angles)."""
    q = rotation_zyx(theta) @ rotation_zyx(theta_ref).T
    return 0.5 * np.array([q[2, 1] - q[1, 2], q[0, 2] - q[2, 0], q[1, 0] - q[0, 1]])


def pose_error(state: np.ndarray, hold_pose: np.ndarray) -> np.ndarray:
    """e (6,) = [p - p_hold [m], rotation error [rad]] of state x (12,) from hold_pose (6,)."""
    return np.concatenate(
        (position(state) - position(hold_pose), orientation_error(orientation(state), orientation(hold_pose)))
    )


def safe_hold_wrench(
    robot: RobotDescription, state: np.ndarray, hold_pose: np.ndarray, config: SafetyConfig
) -> np.ndarray:
    """w = -w_g - I_s(theta) (omega_n^2 e + 2 zeta omega_n nu) [N, N m] (world frame, about the
    platform reference point); nu = [v, omega] world frame; I_s as in eq. (3)."""
    omega_n = 2.0 * math.pi * config.hold_frequency
    inertia = spatial_inertia(robot.mass, world_inertia(robot.inertia, rotation_zyx(orientation(state))))
    correction = omega_n**2 * pose_error(state, hold_pose) + 2.0 * config.hold_damping_ratio * omega_n * twist(state)
    return static_hold_wrench(robot.gravity_wrench) - inertia @ correction


def static_hold_tensions(robot: RobotDescription, pose: np.ndarray) -> np.ndarray:
    """Minimum-norm tensions [N] within [tau_min, tau_max] holding the platform at rest at pose
    (6,) (cdpr_model.distribution.static_hold_tensions)."""
    return _static_hold_tensions(robot, position(pose), orientation(pose))


def allocate_wrench(
    w_matrix: np.ndarray,
    wrench: np.ndarray,
    preferred: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    weight: float = HOLD_REGULARISATION,
) -> np.ndarray:
    """Tensions in [lower, upper] minimising ||W tau - w||^2 + weight ||tau - preferred||^2: the
    least-squares stage of cdpr_model.distribution.distribute_tensions (one box QP): the wrench
    exactly when feasible, else the closest one; `preferred` if the solver fails."""
    return distribute_tensions(
        w_matrix, wrench, lower, upper, preferred=preferred, regularization=weight, exact=False
    ).tensions


def safe_hold_tensions(
    robot: RobotDescription,
    state: np.ndarray,
    hold_pose: np.ndarray,
    config: SafetyConfig,
    static: np.ndarray | None = None,
) -> np.ndarray:
    """Tensions [N] within [tau_min, tau_max] producing safe_hold_wrench (or the closest wrench
    the bounds allow) with the straight-cable W at the measured pose, kept near the static hold
    tensions of the held pose (computed when not given)."""
    static = static_hold_tensions(robot, hold_pose) if static is None else static
    w_matrix = straight_wrench_matrix(robot.exit_points, robot.anchors, position(state), orientation(state))
    wrench = safe_hold_wrench(robot, state, hold_pose, config)
    return allocate_wrench(w_matrix, wrench, static, robot.tension_min, robot.tension_max)


def rate_limit(previous: np.ndarray, target: np.ndarray, max_step: float) -> tuple[np.ndarray, bool]:
    """Move from `previous` towards `target` by at most max_step [N] per cable. Entries within
    reach take the target value exactly (no rounding); returns (tensions, limited)."""
    delta = target - previous
    over = np.abs(delta) > max_step
    if not np.any(over):
        return target.copy(), False
    return np.where(over, previous + np.clip(delta, -max_step, max_step), target), True


def release_authorised(token: bytes, offered: str) -> bool:
    """Deliberate e-stop release: the offered operator token equals the configured one (constant
    time); with no configured token nothing releases the e-stop."""
    return bool(token) and hmac.compare_digest(token, offered.encode())


class SafetyLayer:
    """State machine NORMAL / SAFE_HOLD / ESTOP in front of a plant backend.

    Call validate() on arrival of a command, submit() when a validated command becomes current,
    update() once per plant step (returns the tensions to write), emergency_stop() for the e-stop.
    The layer starts in SAFE_HOLD (holding the first measured pose) until the first command.
    """

    def __init__(self, robot: RobotDescription, config: SafetyConfig, initial_tensions: np.ndarray) -> None:
        self.robot = robot
        self.config = config
        self.m = robot.cable_count
        self.state = SAFE_HOLD
        self.reason = "waiting for the first command"
        self.command: np.ndarray | None = None
        self.output = np.clip(np.asarray(initial_tensions, dtype=float), robot.tension_min, robot.tension_max)
        self.last_command_ns: int | None = None  # when the last valid command became current [ns]
        self.command_pose: np.ndarray | None = None  # measured pose when the last valid command arrived
        self.hold_pose: np.ndarray | None = None  # pose held in SAFE_HOLD / ESTOP
        self.measured_pose: np.ndarray | None = None  # latest measured pose
        self.engaged_at_ns: int | None = None
        self._static_pose: np.ndarray | None = None  # pose of the cached static hold tensions
        self._static: np.ndarray | None = None
        self.command_age_at_engage_ns: int | None = None
        self.counts: Counter[str] = Counter()
        self.events: list[Transition] = []

    # ---- commands -----------------------------------------------------------------------
    def validate(self, values: Sequence[float]) -> tuple[np.ndarray | None, str]:
        """(tensions, "") for a well-formed command, else (None, reason); rejections are counted."""
        try:
            tensions = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            tensions = None
        reason = ""
        if tensions is None or tensions.shape != (self.m,):
            reason = (
                f"tension command: expected {self.m} values, got "
                f"{np.size(values) if tensions is not None else 'non-numeric'}"
            )
        elif not np.all(np.isfinite(tensions)):
            reason = "tension command: non-finite value"
        elif float(np.max(np.abs(tensions))) > MAX_TENSION_ABS:
            reason = (
                "tension command: implausible magnitude "
                f"{float(np.max(np.abs(tensions))):.3g} N (limit {MAX_TENSION_ABS:g})"
            )
        if reason:
            self.counts["rejected_commands"] += 1
            return None, reason
        return tensions, ""

    def submit(self, tensions: np.ndarray, now_ns: int) -> None:
        """Make a validated command current: clamp it to the bounds (counted), record the time and
        the measured pose, leave SAFE_HOLD (not ESTOP)."""
        clamped = tensions.clip(self.robot.tension_min, self.robot.tension_max)  # (np.clip's ufunc, no wrapper)
        if not np.array_equal(clamped, tensions):
            self.counts["clamped_commands"] += 1
        self.command = clamped
        self.counts["commands"] += 1
        self.last_command_ns = now_ns
        self.command_pose = None if self.measured_pose is None else self.measured_pose.copy()
        if self.state == SAFE_HOLD:
            self._transition(now_ns, NORMAL, "valid command received")

    # ---- e-stop -------------------------------------------------------------------------
    def emergency_stop(self, engage: bool, now_ns: int) -> bool:
        """Engage (latched) or release the e-stop; returns True if the state changed."""
        if engage:
            if self.state == ESTOP:
                return False
            if self.state == NORMAL or self.hold_pose is None:
                self.hold_pose = None if self.measured_pose is None else self.measured_pose.copy()
            self.counts["estops"] += 1
            self._transition(now_ns, ESTOP, "emergency stop engaged")
            return True
        if self.state != ESTOP:
            return False
        self._transition(now_ns, SAFE_HOLD, "emergency stop released; holding until the next valid command")
        return True

    # ---- per plant step -----------------------------------------------------------------
    def update(self, now_ns: int, state: np.ndarray, dt_ns: int) -> np.ndarray:
        """Tensions [N] to write for the next plant step of dt_ns [ns] at now_ns [ns], given the
        measured state x (12,)."""
        self.measured_pose = np.asarray(pose(state), dtype=float).copy()
        timeout = self.config.watchdog_timeout_ns
        if self.state == NORMAL and self.last_command_ns is not None and timeout is not None:
            age = now_ns - self.last_command_ns
            if age > timeout:
                self.counts["watchdog_trips"] += 1
                self.hold_pose = self.command_pose if self.command_pose is not None else self.measured_pose.copy()
                self.command_age_at_engage_ns = age
                self._transition(now_ns, SAFE_HOLD, f"watchdog: no valid command for {ns_to_seconds(age):.3f} s")
        if self.state == NORMAL and self.command is not None:
            target = self.command
        else:
            if self.hold_pose is None:
                self.hold_pose = self.measured_pose.copy()
            if self._static_pose is None or not np.array_equal(self._static_pose, self.hold_pose):
                self._static_pose = self.hold_pose.copy()
                self._static = static_hold_tensions(self.robot, self.hold_pose)
            target = safe_hold_tensions(
                self.robot, np.asarray(state, dtype=float), self.hold_pose, self.config, self._static
            )
            self.counts["hold_steps"] += 1
        out, limited = rate_limit(self.output, target, self.config.max_tension_rate * ns_to_seconds(dt_ns))
        if limited:
            self.counts["rate_limited_steps"] += 1
        clipped: np.ndarray = out.clip(self.robot.tension_min, self.robot.tension_max)
        self.output = clipped
        return clipped

    # ---- reporting ----------------------------------------------------------------------
    def _transition(self, now_ns: int, state: str, reason: str) -> None:
        self.events.append(Transition(now_ns, self.state, state, reason))
        if state in (SAFE_HOLD, ESTOP) and self.state == NORMAL:
            self.engaged_at_ns = now_ns
        if state == NORMAL:
            self.hold_pose = None
        self.state, self.reason = state, reason

    def take_events(self) -> list[Transition]:
        """Transitions since the last call (oldest first)."""
        events, self.events = self.events, []
        return events

    def command_age_ns(self, now_ns: int) -> int | None:
        """Nanoseconds since the last valid command (None before the first)."""
        return None if self.last_command_ns is None else now_ns - self.last_command_ns
