"""Scenario description (docs/design.md §10): start pose, reference way-points, obstacle, push.

A scenario YAML names the robot description, the rates, the duration, the start pose, the
pick-and-place way-points, an optional cylinder obstacle (with optional motion: the "withdraw"
variant), an optional external push on the platform and an optional plant payload mass.
Bundled scenarios: reference, withdraw, push, free (cdpr_model/config/scenarios).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .description import DescriptionError, RobotDescription, bundled_config, known_keys, load_description, read_yaml
from .workspace import path_violation

BUNDLED_SCENARIOS = ("reference", "withdraw", "push", "free")
SCENARIO_KEYS = (
    "name",
    "robot",
    "rates",
    "duration",
    "start",
    "trajectory",
    "obstacle",
    "push",
    "payload_mass",
    "sensing",
)
SECTION_KEYS = {
    "rates.": ("plant_hz", "control_hz"),
    "start.": ("position", "orientation"),
    "trajectory.": ("waypoints", "segment_durations", "orientation"),
    "obstacle.": ("shape", "center", "axis", "radius", "length", "motion"),
    "obstacle.motion.": ("start_time", "speed", "direction"),
    "push.": ("start_time", "duration", "ramp", "force", "torque"),
}


def _check_keys(data: Mapping[str, Any]) -> None:
    """Unknown keys anywhere in a scenario are errors naming the key and the closest valid one."""
    known_keys(data, SCENARIO_KEYS, "scenario")
    for prefix, keys in SECTION_KEYS.items():
        section: Any = data
        for part in prefix.rstrip(".").split("."):
            section = section.get(part) if isinstance(section, Mapping) else None
        if isinstance(section, Mapping):
            known_keys(section, keys, "scenario", prefix)


def _fail(field_name: str, why: str) -> DescriptionError:
    return DescriptionError(f"scenario field '{field_name}': {why}")


def _vector(raw: Any, n: int, field_name: str) -> np.ndarray:
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise _fail(field_name, f"must be a list of {n} numbers") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise _fail(field_name, f"must be a list of {n} finite numbers, got {raw!r}")
    return arr


def _positive(raw: Any, field_name: str, allow_zero: bool = False) -> float:
    if not isinstance(raw, (int, float)) or not np.isfinite(raw) or raw < 0 or (raw == 0 and not allow_zero):
        raise _fail(field_name, f"must be a {'non-negative' if allow_zero else 'positive'} number, got {raw!r}")
    return float(raw)


@dataclass(frozen=True)
class ObstacleMotion:
    """Rigid translation of the obstacle from start_time [s] at speed [m/s] along unit direction."""

    start_time: float
    speed: float
    direction: np.ndarray


@dataclass(frozen=True)
class ObstacleSpec:
    """Obstacle of a registered shape (OBSTACLE_SHAPES; 'cylinder': centre [m], unit axis,
    radius [m], length [m]), optional motion."""

    center: np.ndarray
    axis: np.ndarray
    radius: float
    length: float
    motion: ObstacleMotion | None = None
    shape: str = "cylinder"

    def center_at(self, t: float) -> np.ndarray:
        """Centre of the cylinder at time t [s] [m]."""
        if self.motion is None or t <= self.motion.start_time:
            return self.center
        return self.center + self.motion.direction * (self.motion.speed * (t - self.motion.start_time))


@dataclass(frozen=True)
class PushSpec:
    """External wrench on the platform: constant force [N]/torque [N m] from start_time [s] for
    duration [s] (plateau included), with smooth (C1 cosine) ramps of length ramp [s] up and down."""

    start_time: float
    duration: float
    ramp: float
    force: np.ndarray
    torque: np.ndarray

    def scale(self, t: float) -> float:
        """Profile in [0, 1] at time t [s]."""
        t0, t3 = self.start_time, self.start_time + self.duration
        if t <= t0 or t >= t3:
            return 0.0
        if self.ramp <= 0.0:
            return 1.0
        x = min(t - t0, t3 - t, self.ramp) / self.ramp
        return float(0.5 - 0.5 * np.cos(np.pi * x))

    def wrench(self, t: float) -> np.ndarray:
        """External wrench [N, N m] at time t."""
        return self.scale(t) * np.concatenate((self.force, self.torque))


@dataclass(frozen=True)
class TrajectorySpec:
    """Way-points [m] after the start position, one duration [s] per segment, constant orientation [rad]."""

    waypoints: np.ndarray
    segment_durations: np.ndarray
    orientation: np.ndarray


@dataclass(frozen=True)
class Scenario:
    """A complete scenario; times in s, positions in m, angles in rad. payload_mass [kg]: the
    plant's platform mass when it differs from the description (the controllers keep the
    description's); the inertia is kept (a point payload at the reference point)."""

    name: str
    robot: RobotDescription
    plant_rate: float
    control_rate: float
    duration: float
    start_position: np.ndarray
    start_orientation: np.ndarray
    trajectory: TrajectorySpec
    obstacle: ObstacleSpec | None
    push: PushSpec | None
    payload_mass: float | None
    source: str = ""
    sensing: Mapping[str, Any] = field(default_factory=dict)  # raw `sensing` section (cdpr_sim.sensing validates)

    @property
    def plant_period(self) -> float:
        return 1.0 / self.plant_rate

    @property
    def control_decimation(self) -> int:
        """Plant steps per control tick (2 for 100 Hz / 50 Hz)."""
        return int(round(self.plant_rate / self.control_rate))

    @property
    def control_period(self) -> float:
        """Control tick period [s]: control_decimation plant periods (0.02 s for 100 Hz / 50 Hz)."""
        return self.plant_period * self.control_decimation

    @property
    def step_count(self) -> int:
        """Plant steps in the run."""
        return int(round(self.duration * self.plant_rate))


def _cylinder_fields(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Fields of a 'cylinder' obstacle: center [m], unit axis (normalised), radius [m], length [m]."""
    axis = _vector(raw.get("axis"), 3, "obstacle.axis")
    if np.linalg.norm(axis) < 1e-12:
        raise _fail("obstacle.axis", "must be a non-zero vector")
    return dict(
        center=_vector(raw.get("center"), 3, "obstacle.center"),
        axis=axis / np.linalg.norm(axis),
        radius=_positive(raw.get("radius"), "obstacle.radius"),
        length=_positive(raw.get("length"), "obstacle.length"),
    )


# Obstacle shapes: name -> parser of the shape's fields (`obstacle.shape` in the scenario YAML,
# default cylinder). A new shape adds its parser here and its contact model to the plant's
# OBSTACLE_MODELS (cdpr_sim.simulator).
OBSTACLE_SHAPES: dict[str, Callable[[Mapping[str, Any]], dict[str, Any]]] = {"cylinder": _cylinder_fields}


def _obstacle(raw: Mapping[str, Any] | None) -> ObstacleSpec | None:
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise _fail("obstacle", "must be a mapping or null")
    shape = raw.get("shape", "cylinder")
    if shape not in OBSTACLE_SHAPES:
        raise _fail("obstacle.shape", f"must be one of {', '.join(OBSTACLE_SHAPES)}, got {shape!r}")
    fields = OBSTACLE_SHAPES[shape](raw)
    motion = None
    if raw.get("motion") is not None:
        mraw = raw["motion"]
        direction = _vector(mraw.get("direction"), 3, "obstacle.motion.direction")
        if np.linalg.norm(direction) < 1e-12:
            raise _fail("obstacle.motion.direction", "must be a non-zero vector")
        motion = ObstacleMotion(
            start_time=_positive(mraw.get("start_time"), "obstacle.motion.start_time", allow_zero=True),
            speed=_positive(mraw.get("speed"), "obstacle.motion.speed", allow_zero=True),
            direction=direction / np.linalg.norm(direction),
        )
    return ObstacleSpec(**fields, motion=motion, shape=shape)


def _push(raw: Mapping[str, Any] | None) -> PushSpec | None:
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise _fail("push", "must be a mapping or null")
    duration = _positive(raw.get("duration"), "push.duration")
    ramp = _positive(raw.get("ramp", 0.0), "push.ramp", allow_zero=True)
    if 2 * ramp > duration:
        raise _fail("push.ramp", "two ramps must fit in push.duration")
    return PushSpec(
        start_time=_positive(raw.get("start_time"), "push.start_time", allow_zero=True),
        duration=duration,
        ramp=ramp,
        force=_vector(raw.get("force", [0, 0, 0]), 3, "push.force"),
        torque=_vector(raw.get("torque", [0, 0, 0]), 3, "push.torque"),
    )


def _sensing_section(raw: Any) -> dict[str, Any]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise _fail("sensing", "must be a mapping (mode: ideal|realistic|realistic_tracker, sensor parameters)")
    return dict(raw)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    """Validate a parsed scenario mapping."""
    if not isinstance(data, Mapping):
        raise _fail("<root>", "the file must contain a mapping")
    _check_keys(data)
    robot_ref = data.get("robot", "craft.yaml")
    robot_path = Path(robot_ref)
    if not robot_path.is_absolute():
        local = (base_dir / robot_path) if base_dir else robot_path
        robot_path = local if local.is_file() else bundled_config(str(robot_ref))
    robot = load_description(robot_path)
    rates = data.get("rates", {}) or {}
    plant_rate = _positive(rates.get("plant_hz", 100.0), "rates.plant_hz")
    control_rate = _positive(rates.get("control_hz", 50.0), "rates.control_hz")
    ratio = plant_rate / control_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise _fail("rates.control_hz", "plant_hz must be an integer multiple of control_hz")
    traj = data.get("trajectory")
    if not isinstance(traj, Mapping):
        raise _fail("trajectory", "is missing (way-points and segment durations)")
    waypoints = np.asarray(traj.get("waypoints"), dtype=float)
    if waypoints.ndim != 2 or waypoints.shape[1] != 3 or not np.all(np.isfinite(waypoints)):
        raise _fail("trajectory.waypoints", "must be a list of [x, y, z] way-points in metres")
    durations = np.asarray(traj.get("segment_durations"), dtype=float)
    if durations.shape != (waypoints.shape[0],) or not np.all(durations > 0):
        raise _fail(
            "trajectory.segment_durations", f"must be {waypoints.shape[0]} positive durations (one per way-point)"
        )
    start = data.get("start", {}) or {}
    payload = data.get("payload_mass")
    duration = _positive(data.get("duration", float(durations.sum())), "duration")
    scenario = Scenario(
        name=str(data.get("name", Path(source).stem)),
        robot=robot,
        plant_rate=plant_rate,
        control_rate=control_rate,
        duration=duration,
        start_position=_vector(start.get("position", robot.home_position), 3, "start.position"),
        start_orientation=_vector(start.get("orientation", [0, 0, 0]), 3, "start.orientation"),
        trajectory=TrajectorySpec(
            waypoints=waypoints,
            segment_durations=durations,
            orientation=_vector(traj.get("orientation", [0, 0, 0]), 3, "trajectory.orientation"),
        ),
        obstacle=_obstacle(data.get("obstacle")),
        push=_push(data.get("push")),
        payload_mass=None if payload is None else _positive(payload, "payload_mass"),
        source=source,
        sensing=_sensing_section(data.get("sensing")),
    )
    _check_path(scenario)
    return scenario


def _check_path(scenario: Scenario) -> None:
    """Every way-point and the sampled path inside the frame and the static wrench-feasible
    workspace with margin (cdpr_model.workspace); the first violation stops the load."""
    points = np.vstack((scenario.start_position[None, :], scenario.trajectory.waypoints))
    violation = path_violation(
        scenario.robot, points, scenario.trajectory.segment_durations, scenario.trajectory.orientation
    )
    if violation is not None:
        raise _fail("trajectory.waypoints", violation.message())


def scenario_path(name_or_path: str | Path) -> Path:
    """A bundled scenario name (reference, withdraw, push, free) or a YAML path."""
    if str(name_or_path) in BUNDLED_SCENARIOS:
        return bundled_config(f"scenarios/{name_or_path}.yaml")
    path = Path(name_or_path)
    if not path.is_file():
        raise DescriptionError(
            f"scenario '{name_or_path}': not a bundled scenario "
            f"({', '.join(BUNDLED_SCENARIOS)}) nor an existing YAML file"
        )
    return path


def load_scenario(name_or_path: str | Path = "reference") -> Scenario:
    """Load and validate a scenario by bundled name or path."""
    path = scenario_path(name_or_path)
    return scenario_from_dict(read_yaml(path, "scenario"), source=str(path), base_dir=path.parent)
