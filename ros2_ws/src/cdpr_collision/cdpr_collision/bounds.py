"""Time-varying tension bounds of the collided cable and the feasibility supervisor (docs/design.md §7).

Schedule. For a cable in contact the upper bound follows
    u_i(t) = tau_max,i - s(t) (tau_max,i - tau_min,i),   S(t) = s(t) S_i  (allocator (1)),
with s = sigma(phi), sigma the quintic smoothstep sigma(x) = 10 x^3 - 15 x^4 + 6 x^5 on [0, 1]
(C2: zero slope and zero curvature at both ends, sigma(1 - x) = 1 - sigma(x)) and phi a ramp
phase that moves at 1 / ramp_time per second. For an isolated contact detected at t_d:
    s(t) = sigma((t - t_d) / T_r)                      (REDUCING, then REDUCED at s = 1)
and after the end of the contact is detected at t_e (held for hold_time T_h):
    s(t) = s(t_e)                       for t_e <= t < t_e + T_h           (REDUCED, held)
    s(t) = sigma(phi_e - (t - t_e - T_h) / T_r)     (RESTORING until 0, then NOMINAL)
with phi_e the phase reached at t_e (1 for a completed reduction, so s = 1 - sigma((t - t_e -
T_h) / T_r)). A new contact on the same cable while it is held or restoring ramps down again
from the current phase: s is continuous (no jump; its slope changes sign there).

Several cables. Each cable has its own schedule; the detector names one cable at a time, so a
contact on another cable (reported when the first contact ends) is managed in parallel while the
first cable holds and restores; both upper bounds are lowered, each continuous. The message's
single `cable`/`phase`/`schedule` fields describe the managed cable whose reduction started last.

Feasibility supervisor. Before and during every release (each step while a cable is not
NOMINAL) the manager solves, with W from the measured pose and the static hold wrench
w = hold_wrench(w_g [, w_e]), the LP  l_i = min tau_i  s.t.  W tau = w, tau_min <= tau <= upper
(cdpr_model.feasibility.lowest_feasible_upper_bound; cable i's own upper bound at tau_max, the
other cables at their managed bounds, managed cables in order of their reduction start). The
bound of cable i never goes below the limit
    L_i = l_i + min(margin, l_i - tau_min,i)   (clamped to tau_max,i),
i.e. l_i + margin when the release is constrained by at least the margin (the normal case of a
limited release), tau_min when a full release is feasible, and continuous in between (no jump of
the bound when l_i crosses tau_min as the platform moves). When the schedule asks for less than
L_i the bound stays at L_i: limited_by_feasibility = True, feasible_limit = L_i, phase REDUCED.
If the platform cannot be held even with tau_max (LP infeasible) the cable keeps tau_max and is
flagged (hold_infeasible). Because later cables are checked with the earlier cables' final
bounds and earlier ones with looser (scheduled) bounds of the later ones, the final box holds the
platform. The published schedule is the effective one, (tau_max - upper) / (tau_max - tau_min),
so upper = tau_max - schedule (tau_max - tau_min) always holds.

Held-interval bound (hold_horizon h > 0, the control period). A command computed at a control
tick t_k is applied until t_k + h, while the bound may keep falling. The schedule is known ahead,
so the manager also returns upper_held: the lowest bound over [t, t + h] given what is known at
t. Within the interval the phase of each cable is linear in t (monotone), the smoothstep is
increasing, so the lowest scheduled bound is tau_max - sigma(max(phi(t), phi(t + h))) span
(phi(t + h) continued along the current direction: reducing gives the bound at t + h, holding and
restoring give the bound at t), raised to the feasibility limit of t as the bound itself is:
    upper_held = min(upper, max(tau_max - sigma(max(phi(t), phi(t + h))) span, L)).
A reduction that starts between two ticks cannot be foreseen by the command of the earlier tick,
so with h > 0 a new reduction's ramp starts at the next multiple of h at or after the detection
(its phase held until then; a delay below one control period): the command of every tick then
sees every ramp it will be held through. Not foreseen: a change of the feasibility limit L
between ticks (the platform moves), only active when limited_by_feasibility.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize  # noqa: F401 -- the linear programmes' HiGHS, loaded with the manager, not at its first LP

from cdpr_common.topics import KIND_CABLE, NOMINAL, PHASE_NAMES, REDUCED, REDUCING, RESTORING
from cdpr_model.description import RobotDescription
from cdpr_model.feasibility import hold_wrench, lowest_feasible_upper_bound
from cdpr_model.timebase import ns_to_seconds, seconds_to_ns
from cdpr_model.types import StraightGeometry, straight_geometry

from .detector import (
    CollisionConfigError,
    DetectionOutput,
    InvalidInput,
    _param,
    config_from_mapping,
    read_config_section,
    validate_stamp,
    validate_vector,
)


def smoothstep(x: float | np.ndarray) -> float | np.ndarray:
    """Quintic smoothstep sigma(x) = 10 x^3 - 15 x^4 + 6 x^5, x clipped to [0, 1] (C2 ramp)."""
    x = np.minimum(np.maximum(x, 0.0), 1.0)  # np.clip's values without its wrapper
    sigma: float | np.ndarray = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
    return sigma


@dataclass(frozen=True)
class ManagerConfig:
    """Tension-manager parameters (section `manager` of config/collision.yaml); SI units."""

    ramp_time: float = _param(1.0, "positive", "Duration T_r [s] of the reduction and of the restoring ramp.")
    hold_time: float = _param(1.0, "nonnegative", "Wait [s] after the end of a contact before restoring.")
    feasibility_margin: float = _param(
        2.0, "nonnegative", "Margin [N] above the lowest feasible bound where a limited release stops."
    )
    feasibility_check: bool = _param(True, "bool", "Run the static feasibility supervisor (false: schedule only).")
    include_external_wrench: bool = _param(
        False, "bool", "Add the detector's wrench residual (estimated w_e) to the hold wrench."
    )
    management: bool = _param(
        True, "bool", "false: always nominal bounds (unmanaged baseline); the schedule state is still kept."
    )

    def check(self) -> None:
        """No cross-field constraints."""

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None) -> ManagerConfig:
        return config_from_mapping(cls, data, "manager")

    @classmethod
    def load(cls, path: str | Path | None = None) -> ManagerConfig:
        """Section `manager` of a collision YAML (None = bundled defaults)."""
        return cls.from_mapping(read_config_section(path, "manager"))


@dataclass(frozen=True)
class BoundsOutput:
    """One manager step (TensionBounds fields plus per-cable detail).

    lower, upper (m,) [N]; cable 1..m (0 none), phase, schedule, limited_by_feasibility,
    feasible_limit [N] of that cable (0 when none); phases (m,) int; schedules (m,) effective s;
    limits (m,) [N] feasibility limit per managed cable (tau_min when unmanaged);
    hold_infeasible: the static hold was infeasible even with tau_max for some managed cable;
    stamp [ns] (`time` in s).
    """

    stamp: int
    lower: np.ndarray
    upper: np.ndarray
    cable: int
    phase: int
    schedule: float
    limited_by_feasibility: bool
    feasible_limit: float
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    schedules: np.ndarray = field(default_factory=lambda: np.zeros(0))
    limits: np.ndarray = field(default_factory=lambda: np.zeros(0))
    limited: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    hold_infeasible: bool = False
    upper_held: np.ndarray = field(default_factory=lambda: np.zeros(0))  # lowest upper over the hold interval [N]

    @property
    def time(self) -> float:
        """stamp [s]."""
        return ns_to_seconds(self.stamp)


@dataclass
class CableSchedule:
    """Ramp phase of one cable: phi(t) = clip(phi_a + direction (t - t_a) / T_r, 0, 1).

    direction +1 while in contact (reducing), 0 while holding (after the contact end) or idle,
    -1 while restoring. Times are integer ns: anchor_time t_a; end_time: detected end of the
    contact (None when not holding); started: start of the last reduction (orders the managed
    cables)."""

    anchor_time: int = 0
    anchor_phase: float = 0.0
    direction: int = 0
    end_time: int | None = None
    started: int = 0

    def phase_at(self, t: int, ramp_ns: int) -> float:
        """phi(t) in [0, 1] at stamp t [ns] for the ramp time T_r = ramp_ns [ns] (exact
        integer differences: a ramp ends exactly at t_a + T_r). A reduction anchored in the
        future (held-interval alignment) keeps its anchor phase until its anchor time."""
        elapsed = t - self.anchor_time
        if self.direction == 1 and elapsed < 0:
            elapsed = 0
        phase = self.anchor_phase + self.direction * elapsed / ramp_ns
        return min(max(float(phase), 0.0), 1.0)

    def restart(self, t: int, phase: float, direction: int) -> None:
        self.anchor_time, self.anchor_phase, self.direction = t, phase, direction

    @property
    def idle(self) -> bool:
        return self.direction == 0 and self.end_time is None and self.anchor_phase <= 0.0


class TensionBoundManager:
    """Per-step manager of the upper tension bounds; call update() once per plant step."""

    def __init__(
        self, robot: RobotDescription, config: ManagerConfig = ManagerConfig(), hold_horizon: float = 0.0
    ) -> None:
        """hold_horizon [s]: interval a command is held (the control period; 0 = upper_held is upper)."""
        if not (np.isfinite(hold_horizon) and hold_horizon >= 0.0):
            raise CollisionConfigError(
                f"hold_horizon: must be a number >= 0 s (the control period), got {hold_horizon!r}"
            )
        self.robot = robot
        self.config = config
        self.hold_horizon_ns = seconds_to_ns(hold_horizon)
        self.m = robot.cable_count
        self.ramp_ns = seconds_to_ns(config.ramp_time)
        self.hold_ns = seconds_to_ns(config.hold_time)
        # the quiet step's arrays (every cable resting: phases 0), computed once by the expressions of
        # update() and held_upper() with those phases, copied out per step (the same values, bit for bit)
        zeros = np.zeros(self.m)
        quiet_upper = robot.tension_max - smoothstep(zeros) * (robot.tension_max - robot.tension_min)
        self._quiet = (
            quiet_upper,
            (robot.tension_max - quiet_upper) / (robot.tension_max - robot.tension_min),
            self._held(zeros, zeros, quiet_upper, robot.tension_min.copy()),
        )
        self.reset()

    def reset(self) -> None:
        """All cables nominal."""
        self.schedules = [CableSchedule() for _ in range(self.m)]
        self._last_stamp: int | None = None

    # ---- schedule -----------------------------------------------------------------------------
    def _advance(self, i: int, t: int, contact: bool) -> float:
        """Update cable i's schedule for step t [ns]; returns its phase phi(t)."""
        sch = self.schedules[i]
        phase = sch.phase_at(t, self.ramp_ns)
        if contact:
            if sch.direction != 1:  # new contact (from nominal, hold or restoring): ramp down from phi
                sch.restart(self._next_tick(t), phase, 1)
                sch.end_time = None
                sch.started = t
            return phase
        if sch.direction == 1:  # contact ended at this step: freeze and hold
            sch.restart(t, phase, 0)
            sch.end_time = t
        if sch.direction == 0 and sch.end_time is not None and t >= sch.end_time + self.hold_ns:
            sch.restart(sch.end_time + self.hold_ns, sch.anchor_phase, -1)
            sch.end_time = None
            phase = sch.phase_at(t, self.ramp_ns)
        if sch.direction == -1 and phase <= 0.0:
            sch.restart(t, 0.0, 0)
        return phase

    def _next_tick(self, t: int) -> int:
        """First multiple of hold_horizon at or after stamp t [ns] (t itself when hold_horizon is 0)."""
        h = self.hold_horizon_ns
        if h <= 0:
            return t
        return -(-t // h) * h

    def held_upper(
        self,
        stamp: int,
        phases: np.ndarray,
        upper: np.ndarray,
        limits: np.ndarray,
        resting: Sequence[bool] | None = None,
    ) -> np.ndarray:
        """Lowest bound over [stamp, stamp + hold_horizon] (module docstring), (m,) [N]; resting (m,):
        the cables whose schedule is idle (their phase ahead is 0), None: none known."""
        if self.hold_horizon_ns <= 0:
            return upper.copy()
        ahead_stamp = stamp + self.hold_horizon_ns
        if resting is not None and all(resting):
            ahead = np.zeros(self.m)
        else:
            ahead = np.array(
                [
                    0.0 if resting is not None and resting[i] else s.phase_at(ahead_stamp, self.ramp_ns)
                    for i, s in enumerate(self.schedules)
                ]
            )
        return self._held(phases, ahead, upper, limits)

    def _held(self, phases: np.ndarray, ahead: np.ndarray, upper: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """held_upper's bound (m,) [N] from the phases now and at the end of the hold interval."""
        robot = self.robot
        if self.hold_horizon_ns <= 0:
            return upper.copy()
        lowest = robot.tension_max - smoothstep(np.maximum(phases, ahead)) * (robot.tension_max - robot.tension_min)
        clipped: np.ndarray = np.minimum(upper, np.maximum(lowest, limits))
        return clipped

    def _phase_name(self, i: int, phase: float, limited: bool) -> int:
        sch = self.schedules[i]
        if sch.idle:
            return NOMINAL
        if sch.direction == -1:
            return RESTORING
        if sch.direction == 1 and phase < 1.0 and not limited:
            return REDUCING
        return REDUCED

    # ---- feasibility ----------------------------------------------------------------------------
    def _supervise(
        self, w_mat: np.ndarray, upper: np.ndarray, managed: list[int], external_wrench: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Raise the managed bounds to their feasibility limits (in place); returns (limits,
        limited flags, hold_infeasible)."""
        robot, margin = self.robot, self.config.feasibility_margin
        limits = robot.tension_min.copy()
        limited = np.zeros(self.m, dtype=bool)
        infeasible = False
        wrench = hold_wrench(robot.gravity_wrench, external_wrench)
        for i in managed:
            trial = upper.copy()
            trial[i] = robot.tension_max[i]
            lowest = lowest_feasible_upper_bound(w_mat, wrench, robot.tension_min, trial, i)
            if lowest is None:
                limits[i], infeasible = robot.tension_max[i], True
            else:
                limits[i] = min(lowest + min(margin, max(0.0, lowest - robot.tension_min[i])), robot.tension_max[i])
            if upper[i] < limits[i] - 1e-9:
                upper[i], limited[i] = limits[i], True
        return limits, limited, infeasible

    # ---- step -----------------------------------------------------------------------------------
    def update(
        self,
        stamp: int,
        detection: DetectionOutput,
        state: Any,
        external_wrench: Any | None = None,
        geometry: StraightGeometry | None = None,
    ) -> BoundsOutput:
        """Bounds for step `stamp` [ns] from the detector output of that step and the measured
        state x (12,). external_wrench (6,) [N, N m]: estimated w_e for the hold wrench (None: the
        detector's wrench residual if include_external_wrench, else none); geometry: the
        straight-cable model at the pose of `state` when the caller has it.

        Raises InvalidInput (detector module) for a malformed state or cable number.
        """
        state = validate_vector(state, "state", 12)
        if not 0 <= int(detection.cable) <= self.m:
            raise InvalidInput(f"detection.cable: must be 0..{self.m}, got {detection.cable}")
        stamp = validate_stamp(stamp, self._last_stamp)
        if external_wrench is None and self.config.include_external_wrench:
            external_wrench = detection.wrench_residual
        if external_wrench is not None:
            external_wrench = validate_vector(external_wrench, "external_wrench", 6)
        robot = self.robot
        contact_cable = (
            detection.cable - 1
            if (detection.in_collision and detection.kind == KIND_CABLE and detection.cable > 0)
            else -1
        )
        # a resting cable (nominal and not in contact): _advance changes nothing and returns phase 0, its
        # phase name is NOMINAL and its phase ahead 0; the per-cable work is skipped for it (the same
        # results), for all cables at once when every cable rests (quiet, the common case)
        resting = [i != contact_cable and sch.idle for i, sch in enumerate(self.schedules)]
        quiet = all(resting)
        if quiet and self.config.management:  # the arrays computed once in __init__ (the same values)
            self._last_stamp = stamp
            quiet_upper, quiet_schedules, quiet_held = self._quiet
            return BoundsOutput(
                stamp=stamp,
                lower=robot.tension_min.copy(),
                upper=quiet_upper.copy(),
                cable=0,
                phase=NOMINAL,
                schedule=0.0,
                limited_by_feasibility=False,
                feasible_limit=0.0,
                phases=np.full(self.m, NOMINAL, dtype=int),
                schedules=quiet_schedules.copy(),
                limits=robot.tension_min.copy(),
                limited=np.zeros(self.m, dtype=bool),
                hold_infeasible=False,
                upper_held=quiet_held.copy(),
            )
        if quiet:
            phases = np.zeros(self.m)
        else:
            phases = np.array(
                [0.0 if resting[i] else self._advance(i, stamp, i == contact_cable) for i in range(self.m)]
            )
        span = robot.tension_max - robot.tension_min
        upper = robot.tension_max - smoothstep(phases) * span
        managed = (
            []
            if quiet
            else sorted(
                (i for i in range(self.m) if not self.schedules[i].idle), key=lambda i: self.schedules[i].started
            )
        )
        limits, limited, infeasible = robot.tension_min.copy(), np.zeros(self.m, dtype=bool), False
        if managed and self.config.feasibility_check and self.config.management:
            geometry = straight_geometry(robot, state) if geometry is None else geometry
            limits, limited, infeasible = self._supervise(geometry.wrench_matrix, upper, managed, external_wrench)
        self._last_stamp = stamp
        if not self.config.management:
            return BoundsOutput(
                stamp=stamp,
                lower=robot.tension_min.copy(),
                upper=robot.tension_max.copy(),
                cable=0,
                phase=NOMINAL,
                schedule=0.0,
                limited_by_feasibility=False,
                feasible_limit=0.0,
                phases=np.zeros(self.m, dtype=int),
                schedules=np.zeros(self.m),
                limits=robot.tension_min.copy(),
                limited=np.zeros(self.m, dtype=bool),
                upper_held=robot.tension_max.copy(),
            )
        effective = (robot.tension_max - upper) / span
        names = np.array(  # (not quiet: a quiet managed step returned above)
            [NOMINAL if resting[i] else self._phase_name(i, phases[i], limited[i]) for i in range(self.m)],
            dtype=int,
        )
        if managed:
            k = managed[-1]
            cable, phase, schedule, flag, limit = (
                k + 1,
                int(names[k]),
                float(effective[k]),
                bool(limited[k]),
                float(limits[k]),
            )
        else:
            cable, phase, schedule, flag, limit = 0, NOMINAL, 0.0, False, 0.0
        return BoundsOutput(
            stamp=stamp,
            lower=robot.tension_min.copy(),
            upper=upper,
            cable=cable,
            phase=phase,
            schedule=schedule,
            limited_by_feasibility=flag,
            feasible_limit=limit,
            phases=names,
            schedules=effective,
            limits=limits,
            limited=limited,
            hold_infeasible=infeasible,
            upper_held=self.held_upper(stamp, phases, upper, limits, resting),
        )


__all__ = [
    "NOMINAL",
    "PHASE_NAMES",
    "REDUCED",
    "REDUCING",
    "RESTORING",
    "BoundsOutput",
    "CableSchedule",
    "CollisionConfigError",
    "ManagerConfig",
    "TensionBoundManager",
    "smoothstep",
]
