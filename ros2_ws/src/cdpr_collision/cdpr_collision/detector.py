"""Collision detection and cable identification from real sensor data (docs/design.md §8), pure numpy.

Inputs per plant step k (stamp t_k, integer ns): the measured state x = [p, theta, v, omega] (12,), the
measured cable lengths l_meas (m,) [m] (winch encoders; a wrapped cable is longer than the
straight model), their rates (m,) [m/s] and the measured (applied) tensions tau (m,) [N]. The
detector never uses the simulator's wrap ground truth.

Evidence
--------
* Length residual (per cable), r_i = l_meas,i - ||A_i - B_i(p, theta)||, B_i = p + R b_i [m].
  Zero (plus sensor noise) for a straight cable, > 0 when cable i is deflected by an obstacle.
  The residual rate r_dot_i = l_dot_meas,i + u_i . (v + omega x R b_i) [m/s] is exported for
  diagnostics only (u_i the unit vector B_i -> A_i); the decision uses the lengths.
* Wrench residual (unexplained external wrench, world frame, about the reference point), from
  the dynamics (3) rearranged:  w_res = I_s a + C - W(p, theta) tau - w_g  [N, N m], where the
  acceleration a = [v_dot; omega_dot] is the backward finite difference of the measured twist,
  a_k = (nu_k - nu_{k-1}) / (t_k - t_{k-1}), and I_s, C, W are evaluated at the mid-point state
  (x_k + x_{k-1}) / 2 (so that a_k and the tensions applied during [t_{k-1}, t_k] describe the
  same interval: the measured tension at t_k is the tension applied over the last step,
  `tension_sample_lag` = 0; set 1 when a driver reports tensions one step late). w_res is then
  low-pass filtered (first order, time constant `wrench_filter_time_constant`). Without contact
  w_res ~ 0; a human pushing the platform gives w_res ~ w_e.

Decision
--------
Cable contact (kind CABLE), per cable i with an adaptive threshold. Onset statistic (debounce
  over a window of N = `onset_samples` samples): the mean of the last N residuals, each clipped
  to 2 onset_i so that a single outlier cannot trigger,  r_bar_i = mean(min(r_i, 2 onset_i)).
  Thresholds: onset_i = max(length_onset_threshold, noise_factor sigma_i / sqrt(N)) (noise_factor
  standard deviations of the window mean), release_i = onset_i * length_release_threshold /
  length_onset_threshold, sigma_i the online noise estimate of r_i (exponential average of the
  squared second difference / 6, insensitive to slow trends; a running mean over the first
  samples, no onset during the first `warmup_samples`; frozen while the cable is in contact or
  its window mean is above half its threshold). Cable i enters contact when r_bar_i > onset_i and leaves it after
  `end_samples` consecutive samples with r_i < release_i (hysteresis + end debounce). For white
  Gaussian noise the false-onset probability per cable and step is ~1e-9 at noise_factor 6; the
  mean of N samples reacts about N/2 samples late but with sqrt(N) less noise, which beats
  N-consecutive-samples rules on a growing wrap (tested). The reported cable is the first cable to enter
  contact (ties: the largest residual, i.e. argmax r); it stays reported until its contact ends
  (the CollisionEvent names one cable; a second simultaneous cable contact is reported when the
  first ends).
Platform contact / payload change (wrench channel, only when no cable is in contact and every
  length residual is below its release threshold, i.e. "no length residual"): onset after
  `wrench_onset_samples` samples with |f| > force_onset_threshold or |m| > torque_onset_threshold
  (filtered w_res = [f; m]); end after `wrench_end_samples` samples with |f| < force_release and
  |m| < torque_release. Kind PLATFORM at onset; it becomes PAYLOAD once the residual has been a
  persistent pure vertical force for `payload_samples` consecutive samples: |f_z| >
  force_onset_threshold, |f_xy| <= payload_horizontal_ratio |f_z| and |m| <= torque_onset_threshold
  (a weight change; a human pressing straight down for that long is indistinguishable with
  wrench sensing alone). With `payload_adapt_mass` the detector then adopts the new mass,
  m <- m - f_z / g, so the residual returns to zero and the PAYLOAD event ends (later pushes are
  measured against the new weight).
Cable evidence has priority: while a cable is in contact the kind is CABLE. Only CABLE contacts
release a cable (bounds.py).

Times in the output: onset = stamp at which the reported contact was confirmed (detection time),
end = stamp at which in_collision returned to false (0 while in contact or before any contact).
Defaults (config/collision.yaml): onset 0.35 mm on the 3-sample mean (6 sigma of that mean for
0.1 mm encoder noise; raised automatically for noisier residuals), release 0.2 mm x 3 samples;
5 N / 1 N m x 5 samples for the wrench channel. The reference wrap
grows ~0.15 mm per step right after its geometric onset (1.3 mm after 100 ms), so at 100 Hz the
latency from the first wrapped sample is 80 ms noise-free in the closed loop with the plant
simulator, 70-90 ms over 20 noise seeds (tests/test_collision_core.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Protocol, TypeVar

import numpy as np

# CollisionEvent kind constants (cdpr_common.topics: pure Python, equal to cdpr_msgs/CollisionEvent).
from cdpr_common.topics import KIND_CABLE, KIND_NAMES, KIND_NONE, KIND_PAYLOAD, KIND_PLATFORM  # noqa: F401
from cdpr_model.description import DescriptionError, RobotDescription, read_yaml
from cdpr_model.dynamics import world_inertia
from cdpr_model.kinematics import anchor_velocities, cross3, rotation_zyx, straight_cables, wrench_matrix
from cdpr_model.timebase import ns_to_seconds
from cdpr_model.types import (
    StraightGeometry,
    angular_velocity,
    finite_vector,
    linear_velocity,
    orientation,
    position,
    straight_geometry,
    twist,
)

NOISE_PRIOR_WEIGHT = 5  # samples' worth of weight of the prior noise variance (the base threshold's)


class CollisionConfigError(ValueError):
    """Invalid collision.yaml field or node parameter; the message names the field and the fix."""


class InvalidInput(ValueError):
    """An input sample that must not be applied (wrong size, non-finite, stamp not increasing)."""


# ---- configuration (shared with bounds.py) ------------------------------------------------------
def _check_value(name: str, value: Any, check: str, section: str) -> Any:
    """Validate one field; `check` is 'positive', 'nonnegative', 'count' (int >= 1), 'bool',
    'ratio' (0 < x < 1), 'lag' (0 or 1)."""
    where = f"collision config field '{section}.{name}'"
    if check == "bool":
        if not isinstance(value, bool):
            raise CollisionConfigError(f"{where}: must be true or false, got {value!r}")
        return value
    if check in ("count", "lag"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise CollisionConfigError(f"{where}: must be an integer, got {value!r}")
        if check == "count" and value < 1:
            raise CollisionConfigError(f"{where}: must be an integer >= 1, got {value}")
        if check == "lag" and value not in (0, 1):
            raise CollisionConfigError(f"{where}: must be 0 or 1 (plant steps), got {value}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CollisionConfigError(f"{where}: must be a finite number, got {value!r}")
    value = float(value)
    if check == "positive" and value <= 0.0:
        raise CollisionConfigError(f"{where}: must be > 0, got {value}")
    if check == "nonnegative" and value < 0.0:
        raise CollisionConfigError(f"{where}: must be >= 0, got {value}")
    if check == "ratio" and not 0.0 < value < 1.0:
        raise CollisionConfigError(f"{where}: must be between 0 and 1 (exclusive), got {value}")
    return value


class _CheckedConfig(Protocol):
    """A config dataclass with a cross-field check (DetectorConfig, ManagerConfig)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]

    def check(self) -> None: ...


_ConfigT = TypeVar("_ConfigT", bound=_CheckedConfig)


def config_from_mapping(cls: type[_ConfigT], data: Mapping[str, Any] | None, section: str) -> _ConfigT:
    """Build the config dataclass `cls` from a mapping: unknown fields and invalid values raise
    CollisionConfigError naming '<section>.<field>'; missing fields take the defaults; then the
    class's cross-field `check()` runs."""
    data = dict(data or {})
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise CollisionConfigError(
            f"collision config field '{section}.{unknown[0]}': unknown; known fields: {', '.join(known)}"
        )
    values: dict[str, Any] = {}
    for name, spec in known.items():
        raw = data.get(name, spec.default if spec.default is not MISSING else None)
        values[name] = _check_value(name, raw, spec.metadata["check"], section)
    config = cls(**values)
    config.check()
    return config


def bundled_collision_config() -> Path:
    """Path of the package's default config/collision.yaml."""
    return Path(str(resources.files("cdpr_collision") / "config" / "collision.yaml"))


def read_config_section(path: str | Path | None, section: str) -> dict[str, Any]:
    """The mapping under `section` of a collision YAML (None or '' = the bundled file)."""
    path = bundled_collision_config() if path in (None, "") else Path(path)
    try:
        data = read_yaml(path, "collision config")
    except DescriptionError as exc:
        raise CollisionConfigError(str(exc)) from None
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise CollisionConfigError(
            f"collision config '{path}': must be a mapping with sections 'detector' and 'manager'"
        )
    unknown = sorted(set(data) - {"detector", "manager"})
    if unknown:
        raise CollisionConfigError(f"collision config field '{unknown[0]}': unknown section; known: detector, manager")
    raw = data.get(section) or {}
    if not isinstance(raw, Mapping):
        raise CollisionConfigError(f"collision config field '{section}': must be a mapping of fields")
    return dict(raw)


def _param(default: Any, check: str, doc: str) -> Any:
    return field(default=default, metadata={"check": check, "doc": doc})


@dataclass(frozen=True)
class DetectorConfig:
    """Detector parameters (section `detector` of config/collision.yaml); SI units."""

    length_onset_threshold: float = _param(
        0.00035, "positive", "Length residual onset threshold [m] (lowest value; raised by noise_factor * sigma)."
    )
    length_release_threshold: float = _param(
        0.0002, "positive", "Length residual release threshold [m] (< onset: hysteresis)."
    )
    onset_samples: int = _param(
        3,
        "count",
        "Window N: a cable contact starts when the mean of the last N (clipped) residuals exceeds the onset threshold.",
    )
    end_samples: int = _param(3, "count", "Consecutive samples below the release threshold to end a cable contact.")
    noise_factor: float = _param(
        6.0, "positive", "Adaptive threshold: onset >= noise_factor * estimated noise std / sqrt(onset_samples)."
    )
    noise_time_constant: float = _param(1.0, "positive", "Time constant [s] of the residual noise estimate.")
    warmup_samples: int = _param(
        20, "count", "No cable onset during the first N samples (noise estimate converging; running mean)."
    )
    wrench_filter_time_constant: float = _param(0.03, "positive", "Low-pass time constant [s] of the wrench residual.")
    force_onset_threshold: float = _param(5.0, "positive", "Unexplained force onset threshold [N] (platform contact).")
    force_release_threshold: float = _param(2.5, "positive", "Unexplained force release threshold [N].")
    torque_onset_threshold: float = _param(1.0, "positive", "Unexplained torque onset threshold [N m].")
    torque_release_threshold: float = _param(0.5, "positive", "Unexplained torque release threshold [N m].")
    wrench_onset_samples: int = _param(
        5, "count", "Consecutive samples above a wrench threshold to confirm a platform contact."
    )
    wrench_end_samples: int = _param(10, "count", "Consecutive samples below both release thresholds to end it.")
    payload_samples: int = _param(
        50, "count", "Consecutive samples of pure vertical force to classify a payload change."
    )
    payload_horizontal_ratio: float = _param(0.25, "ratio", "Pure vertical: |f_xy| <= ratio * |f_z|.")
    payload_adapt_mass: bool = _param(True, "bool", "Adopt the new mass after a payload change (the event then ends).")
    tension_sample_lag: int = _param(0, "lag", "0: tensions@t_k were applied over [t_(k-1), t_k]; 1: one step late.")
    max_step_gap: float = _param(
        0.05, "positive", "Largest stamp gap [s] for the twist finite difference (larger: restart)."
    )

    def check(self) -> None:
        """Cross-field constraints (release below onset)."""
        for onset, release in (
            ("length_onset_threshold", "length_release_threshold"),
            ("force_onset_threshold", "force_release_threshold"),
            ("torque_onset_threshold", "torque_release_threshold"),
        ):
            if getattr(self, release) >= getattr(self, onset):
                raise CollisionConfigError(
                    f"collision config field 'detector.{release}': must be below detector.{onset} "
                    f"({getattr(self, release)} >= {getattr(self, onset)}); lower it for hysteresis"
                )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None) -> DetectorConfig:
        return config_from_mapping(cls, data, "detector")

    @classmethod
    def load(cls, path: str | Path | None = None) -> DetectorConfig:
        """Section `detector` of a collision YAML (None = bundled defaults)."""
        return cls.from_mapping(read_config_section(path, "detector"))


# ---- output -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DetectionOutput:
    """One detector step (CollisionEvent fields plus diagnostics).

    stamp, onset, end [ns] (integer; 0 = none; `time`, `onset_time`, `end_time` in s); cable 1..m
    (0 none); kind KIND_*; residual (m,) [m];
    wrench_residual (6,) [N, N m] filtered; residual_rate (m,) [m/s]; contact_cables: numbers of
    every cable in contact (the reported one first); onset_thresholds (m,) [m] in use;
    mass_estimate [kg] used by the wrench residual.
    """

    stamp: int
    in_collision: bool
    cable: int
    kind: int
    onset: int
    end: int
    residual: np.ndarray
    wrench_residual: np.ndarray
    residual_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_cables: tuple[int, ...] = ()
    onset_thresholds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mass_estimate: float = 0.0

    @property
    def time(self) -> float:
        """stamp [s]."""
        return ns_to_seconds(self.stamp)

    @property
    def onset_time(self) -> float:
        """onset [s]."""
        return ns_to_seconds(self.onset)

    @property
    def end_time(self) -> float:
        """end [s]."""
        return ns_to_seconds(self.end)

    @staticmethod
    def none(cable_count: int, stamp: int = 0) -> DetectionOutput:
        """No contact, zero residuals, stamped `stamp` [ns]."""
        return DetectionOutput(
            int(stamp), False, 0, KIND_NONE, 0, 0, np.zeros(cable_count), np.zeros(6), np.zeros(cable_count)
        )


def validate_stamp(stamp: Any, last: int | None) -> int:
    """Integer-ns stamp after `last` (None: any), else InvalidInput."""
    if isinstance(stamp, bool) or not isinstance(stamp, (int, np.integer)):
        raise InvalidInput(f"stamp: must be integer nanoseconds, got {stamp!r}")
    if last is not None and stamp <= last:
        raise InvalidInput(f"stamp: {int(stamp)} ns is not after the last processed {last} ns")
    return int(stamp)


def validate_vector(values: Any, name: str, size: int) -> np.ndarray:
    """Finite float vector of the given size, else InvalidInput naming the input."""
    return finite_vector(values, name, size, InvalidInput)


@dataclass
class ContactInterval:
    """Onset and end [ns] of the current (end 0) or last reported contact; `active` while one is
    reported. Call update() once per decided step."""

    active: bool = False
    onset: int = 0
    end: int = 0

    def update(self, onset: int | None, stamp: int) -> bool:
        """`onset` [ns] of the contact reported at `stamp` [ns] (None: no contact): a reported
        contact sets the onset and clears the end; the first step without one ends it at `stamp`.
        Returns `active`."""
        if onset is not None:
            self.active, self.onset, self.end = True, onset, 0
        elif self.active:
            self.active, self.end = False, stamp
        return self.active


# ---- detector -----------------------------------------------------------------------------------
class CollisionDetector:
    """Stateful detector; call update() once per plant step with increasing stamps."""

    def __init__(self, robot: RobotDescription, config: DetectorConfig = DetectorConfig()) -> None:
        self.robot = robot
        self.config = config
        self.m = robot.cable_count
        self.reset()

    def reset(self) -> None:
        """Forget all history (new run)."""
        m = self.m
        self.mass = float(self.robot.mass)
        self._last_stamp: int | None = None
        self._dt_last: float | None = None
        self._prev_state: np.ndarray | None = None
        self._prev_tensions: np.ndarray | None = None
        self._residual_history: list[np.ndarray] = []
        self._noise_var = np.full(
            m, self.config.onset_samples * (self.config.length_onset_threshold / self.config.noise_factor) ** 2
        )
        self._noise_count = np.zeros(m)
        self._samples = 0
        self._wrench_filtered = np.zeros(6)
        self._wrench_primed = False
        # cable channel
        self._active = np.zeros(m, dtype=bool)
        self._window: list[np.ndarray] = []  # last N clipped residuals
        self._window_mean = np.zeros(m)  # mean of the window [m], updated by _update_cables
        self._below = np.zeros(m, dtype=int)
        self._cable_onset = np.zeros(m, dtype=np.int64)  # [ns]
        self._primary = -1
        # wrench channel
        self._wrench_active = False
        self._wrench_kind = KIND_NONE
        self._wrench_onset = 0  # [ns]
        self._wrench_over = 0
        self._wrench_under = 0
        self._vertical_run = 0
        self._mass_adapted = False
        # output memory
        self._contact = ContactInterval()
        self._reported = (KIND_NONE, 0)

    # ---- evidence ---------------------------------------------------------------------------
    def length_residual(
        self, state: np.ndarray, lengths: np.ndarray, length_rates: np.ndarray, geometry: StraightGeometry | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(r (m,) [m], r_dot (m,) [m/s]) against the straight-cable model at the measured pose
        (`geometry`: that model at the pose of `state`, when the caller computed it already)."""
        geometry = straight_geometry(self.robot, state) if geometry is None else geometry
        anchor_velocity = anchor_velocities(linear_velocity(state), angular_velocity(state), geometry.lever_arms)
        straight_rate = -np.einsum("ij,ij->i", geometry.units, anchor_velocity)
        return lengths - geometry.lengths, length_rates - straight_rate

    def wrench_residual(self, state: np.ndarray, previous: np.ndarray, dt: float, tensions: np.ndarray) -> np.ndarray:
        """Raw unexplained wrench w_res = I_s a + C - W tau - w_g (6,) [N, N m] over the last step,
        a = (nu_k - nu_{k-1}) / dt, I_s, C, W at the mid-point state, w_g with the mass estimate."""
        mid = 0.5 * (state + previous)
        rotation = rotation_zyx(orientation(mid))
        lever = self.robot.anchors @ rotation.T
        _, units = straight_cables(self.robot.exit_points, position(mid) + lever)
        inertia_w = world_inertia(self.robot.inertia, rotation)
        accel = (twist(state) - twist(previous)) / dt
        omega = angular_velocity(mid)
        # [m a_v; I_w a_w + omega x I_w omega] - W tau - w_g, w_g = (0, 0, -m g, 0, 0, 0): the terms of
        # I_s a + C - W tau - w_g without the zero entries (the same values)
        residual = np.empty(6)
        np.multiply(self.mass, accel[:3], out=residual[:3])
        residual[3:] = inertia_w @ accel[3:] + cross3(omega, inertia_w @ omega)
        residual -= wrench_matrix(units, lever) @ tensions
        residual[2] += self.mass * self.robot.gravity
        return residual

    def _update_noise(self, residual: np.ndarray, thresholds: np.ndarray) -> None:
        """sigma_i^2 <- EWMA of (second difference of r_i)^2 / 6 while cable i is quiet (not in
        contact, window mean below half its onset threshold)."""
        history = self._residual_history
        history.append(residual)
        if len(history) > 3:
            history.pop(0)
        if len(history) < 3:
            return
        second = history[2] - 2.0 * history[1] + history[0]
        quiet = ~self._active & (self._window_mean < 0.5 * thresholds)  # the window of _update_cables
        self._noise_count = np.where(quiet, self._noise_count + 1, self._noise_count)
        ewma = self._dt_nominal / (self.config.noise_time_constant + self._dt_nominal)
        alpha = np.maximum(ewma, 1.0 / (NOISE_PRIOR_WEIGHT + self._noise_count))  # running mean first
        self._noise_var = np.where(
            quiet, self._noise_var + alpha * (second**2 / 6.0 - self._noise_var), self._noise_var
        )

    def thresholds(self) -> tuple[np.ndarray, np.ndarray]:
        """(onset (m,), release (m,)) length thresholds [m] currently in use."""
        c = self.config
        sigma_mean = np.sqrt(self._noise_var / c.onset_samples)
        scale = np.maximum(1.0, c.noise_factor * sigma_mean / c.length_onset_threshold)
        return c.length_onset_threshold * scale, c.length_release_threshold * scale

    # ---- decision ---------------------------------------------------------------------------
    def _update_cables(self, stamp: int, residual: np.ndarray, onset: np.ndarray, release: np.ndarray) -> None:
        c = self.config
        self._window.append(np.minimum(residual, 2.0 * onset))
        if len(self._window) > c.onset_samples:
            self._window.pop(0)
        self._below = np.where(residual < release, self._below + 1, 0)
        self._samples += 1
        ready = len(self._window) == c.onset_samples and self._samples > c.warmup_samples
        # the window mean (also read by _update_noise in the same step): np.mean's sum and division without
        # its Python-level argument handling
        self._window_mean = np.add.reduce(np.array(self._window), axis=0) / len(self._window)
        started = ~self._active & ready & (self._window_mean > onset)
        ended = self._active & (self._below >= c.end_samples)
        self._cable_onset[started] = stamp
        self._active = (self._active | started) & ~ended
        if self._primary >= 0 and not self._active[self._primary]:
            self._primary = -1
        if self._primary < 0 and self._active.any():
            candidates = np.flatnonzero(self._active)
            first = candidates[self._cable_onset[candidates] == self._cable_onset[candidates].min()]
            self._primary = int(first[np.argmax(residual[first])])

    def _update_wrench(self, stamp: int, wrench: np.ndarray, residual: np.ndarray, release: np.ndarray) -> None:
        c = self.config
        # |f|, |tau|: sqrt of the dot product, what np.linalg.norm computes for a vector, without its overhead
        f, t = wrench[:3], wrench[3:]
        force, torque = math.sqrt(float(f @ f)), math.sqrt(float(t @ t))
        no_length = not self._active.any() and bool((residual < release).all())
        over = force > c.force_onset_threshold or torque > c.torque_onset_threshold
        under = force < c.force_release_threshold and torque < c.torque_release_threshold
        vertical = (
            abs(wrench[2]) > c.force_onset_threshold
            and math.hypot(wrench[0], wrench[1]) <= c.payload_horizontal_ratio * abs(wrench[2])
            and torque <= c.torque_onset_threshold
        )
        self._vertical_run = self._vertical_run + 1 if vertical else 0
        if not self._wrench_active:
            self._wrench_over = self._wrench_over + 1 if (over and no_length) else 0
            if self._wrench_over >= c.wrench_onset_samples:
                self._wrench_active, self._wrench_kind, self._wrench_onset = True, KIND_PLATFORM, stamp
                self._wrench_under, self._mass_adapted = 0, False
            return
        self._wrench_under = self._wrench_under + 1 if under else 0
        if self._wrench_under >= c.wrench_end_samples:
            self._wrench_active, self._wrench_kind, self._wrench_over = False, KIND_NONE, 0
            return
        if self._vertical_run >= c.payload_samples and self._wrench_kind != KIND_PAYLOAD:
            self._wrench_kind = KIND_PAYLOAD
        if self._wrench_kind == KIND_PAYLOAD and c.payload_adapt_mass and not self._mass_adapted and vertical:
            self._adopt_mass(wrench)

    def _adopt_mass(self, wrench: np.ndarray) -> None:
        """New mass from the steady vertical residual: w_res,z = -dm g (at rest) -> m += -f_z / g."""
        self.mass = max(0.1 * self.robot.mass, self.mass - wrench[2] / self.robot.gravity)
        self._wrench_filtered = self._wrench_filtered - np.array([0.0, 0.0, wrench[2], 0.0, 0.0, 0.0])
        self._mass_adapted = True

    def _compose(self, stamp: int) -> tuple[bool, int, int]:
        if self._primary >= 0:
            report = (KIND_CABLE, self._primary + 1)
            onset = int(self._cable_onset[self._primary])
        elif self._wrench_active:
            report = (self._wrench_kind, 0)
            onset = self._wrench_onset
        else:
            report = (KIND_NONE, 0)
            onset = None
        in_collision = self._contact.update(onset, stamp)  # onset is None exactly for KIND_NONE
        self._reported = report
        return in_collision, report[1], report[0]

    # ---- step ---------------------------------------------------------------------------------
    @property
    def _dt_nominal(self) -> float:
        """Last step length [s] (0.01 before the second sample)."""
        return 0.01 if self._dt_last is None else self._dt_last

    def validate(self, stamp: Any, state: Any, lengths: Any, length_rates: Any, tensions: Any) -> tuple[Any, ...]:
        """(stamp, state, lengths, rates, tensions) validated, or InvalidInput (the detector state
        is then unchanged)."""
        return (
            validate_stamp(stamp, self._last_stamp),
            validate_vector(state, "state", 12),
            validate_vector(lengths, "lengths", self.m),
            validate_vector(length_rates, "length_rates", self.m),
            validate_vector(tensions, "tensions", self.m),
        )

    def update(
        self,
        stamp: int,
        state: Any,
        lengths: Any,
        length_rates: Any,
        tensions: Any,
        geometry: StraightGeometry | None = None,
    ) -> DetectionOutput:
        """Process step `stamp` [ns]: x (12,), lengths (m,) [m], rates (m,) [m/s], tensions (m,) [N]
        (geometry: the straight-cable model at the pose of x, when the caller has it).

        Raises InvalidInput (state unchanged) for a malformed sample or a non-increasing stamp.
        """
        stamp, state, lengths, length_rates, tensions = self.validate(stamp, state, lengths, length_rates, tensions)
        residual, residual_rate = self.length_residual(state, lengths, length_rates, geometry)
        onset_thr, release_thr = self.thresholds()
        paired = tensions if self.config.tension_sample_lag == 0 else self._prev_tensions
        dt = None if self._last_stamp is None else ns_to_seconds(stamp - self._last_stamp)  # [s]
        if dt is not None and dt <= self.config.max_step_gap and paired is not None and self._prev_state is not None:
            raw = self.wrench_residual(state, self._prev_state, dt, paired)
            if self._wrench_primed:
                alpha = dt / (self.config.wrench_filter_time_constant + dt)
                self._wrench_filtered = self._wrench_filtered + alpha * (raw - self._wrench_filtered)
            else:
                self._wrench_filtered, self._wrench_primed = raw, True
            self._dt_last = dt
        else:
            self._wrench_primed = False  # first sample or a gap: restart the finite difference
        self._update_cables(stamp, residual, onset_thr, release_thr)
        self._update_noise(residual, onset_thr)
        if self._wrench_primed:
            self._update_wrench(stamp, self._wrench_filtered, residual, release_thr)
        in_collision, cable, kind = self._compose(stamp)
        self._last_stamp, self._prev_state, self._prev_tensions = stamp, state, tensions
        contacts = ([self._primary + 1] if self._primary >= 0 else []) + [
            int(i) + 1 for i in np.flatnonzero(self._active) if i != self._primary
        ]
        return DetectionOutput(
            stamp=stamp,
            in_collision=in_collision,
            cable=cable,
            kind=kind,
            onset=self._contact.onset,
            end=self._contact.end,
            residual=residual,
            wrench_residual=self._wrench_filtered.copy(),
            residual_rate=residual_rate,
            contact_cables=tuple(contacts),
            onset_thresholds=onset_thr,
            mass_estimate=self.mass,
        )

    @property
    def wrench_contact(self) -> tuple[bool, int, int]:
        """(active, kind, onset [ns]) of the wrench channel (platform contact / payload)."""
        return self._wrench_active, self._wrench_kind, self._wrench_onset

    def hold(self, stamp: int) -> DetectionOutput | None:
        """The last decision re-stamped (for a step whose inputs were rejected); None before any step."""
        if self._last_stamp is None:
            return None
        kind, cable = self._reported
        return DetectionOutput(
            stamp=int(stamp),
            in_collision=self._contact.active,
            cable=cable,
            kind=kind,
            onset=self._contact.onset,
            end=self._contact.end,
            residual=self._residual_history[-1].copy(),
            wrench_residual=self._wrench_filtered.copy(),
            residual_rate=np.zeros(self.m),
            contact_cables=tuple(int(i) + 1 for i in np.flatnonzero(self._active)),
            onset_thresholds=self.thresholds()[0],
            mass_estimate=self.mass,
        )
