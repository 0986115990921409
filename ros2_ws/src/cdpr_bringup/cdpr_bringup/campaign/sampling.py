"""One scenario per sample id, drawn deterministically from (campaign seed, sample id).

The generator of sample k is ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(k,)))``, so a
sample's parameters depend on nothing else (not on the worker, the order or the worker count).

Obstacle placement (a contact sample): draw cable i, a time t_h and a fraction u; on the nominal
path (platform at p_d(t_h), orientation theta_d) the cable segment runs from A_i to B_i; the
cylinder axis is perpendicular to the segment and to the segment's sweep direction n at the point
P = A_i + u (B_i - A_i), and its centre is C = P + r n: the cable touches the cylinder at about t_h.
The wrap geometry of cdpr_sim.wrapping is then stepped along the nominal path: the sample is kept
only if cable i, and no other cable, is the first to wrap (after 0.1 s) and the cylinder keeps
clear of the platform; otherwise the placement is redrawn from the same generator. A miss sample
places the cylinder beside a cable and keeps it only if its radius inflated by the miss margin
touches no cable along the path. A trajectory whose static hold is infeasible anywhere (straight-
cable W, cdpr_model.feasibility) is reported as status 'infeasible_trajectory', not redrawn.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cdpr_control.trajectory import Trajectory
from cdpr_model.description import bundled_config, load_description, read_yaml
from cdpr_model.feasibility import hold_wrench, wrench_feasibility
from cdpr_model.kinematics import anchors_world, rotation_zyx, straight_wrench_matrix
from cdpr_model.scenario import Scenario, scenario_from_dict, scenario_path
from cdpr_sim.wrapping import Cylinder, WrapMemory, advance_wrap

from .spec import CampaignSpec

STATUS_OK, STATUS_INFEASIBLE, STATUS_PLACEMENT, STATUS_ERROR = (
    "ok",
    "infeasible_trajectory",
    "placement_failed",
    "error",
)
EARLIEST_CONTACT_S = 0.1  # a placement touching a cable before this is redrawn [s]
PLATFORM_CLEARANCE_M = 0.25  # platform half-diagonal (0.28 x 0.28 x 0.20 box ~ 0.245 m) [m]
FEASIBILITY_SAMPLES = 40  # points along the path checked for a feasible static hold
CHECK_DECIMATION = 2  # placement checks every 2nd plant step (20 ms at 100 Hz)


@dataclass
class Sample:
    """A drawn sample: its scenario mapping (YAML-ready), controller settings and flat parameters."""

    sample: int
    seed: int  # per-sample seed (also the sensor-noise seed) [-]
    status: str
    scenario: dict  # scenario mapping (cdpr_model.scenario format)
    controller: str
    management: bool
    sensing_mode: str
    sensing: dict  # the scenario's `sensing` section (cdpr_sim.sensing.SensingConfig fields, seed = seed)
    params: dict = field(default_factory=dict)  # flat sampled parameters (Parquet columns)
    note: str = ""


def sample_rng(campaign_seed: int, sample: int) -> tuple[np.random.Generator, int]:
    """Generator of one sample and its 32-bit seed (independent of any other sample)."""
    seq = np.random.SeedSequence(campaign_seed, spawn_key=(sample,))
    return np.random.default_rng(seq), int(seq.generate_state(1, np.uint32)[0])


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1])) if bounds[1] > bounds[0] else float(bounds[0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _perpendicular(d: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector perpendicular to the unit vector d."""
    while True:
        v = rng.normal(size=3)
        v -= (v @ d) * d
        if np.linalg.norm(v) > 1e-6:
            return _unit(v)


class NominalPath:
    """Cable segments along the nominal path p_d(t), theta_d at the plant rate."""

    def __init__(self, scenario: Scenario) -> None:
        robot = scenario.robot
        self.robot = robot
        self.times = np.arange(0, scenario.step_count + 1, CHECK_DECIMATION) * scenario.plant_period
        traj = Trajectory.from_scenario(scenario)
        self.poses = np.array([traj.sample(t)[0] for t in self.times])
        self.anchors = np.array([anchors_world(y[0:3], rotation_zyx(y[3:6]), robot.anchors) for y in self.poses])

    def segment(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(A (m,3), B (m,3)) at the path sample nearest t [m]."""
        k = int(np.clip(np.rint(t / self.times[1]), 0, self.times.size - 1))
        return self.robot.exit_points, self.anchors[k]

    def first_wrap(self, cylinder: Cylinder) -> tuple[float | None, np.ndarray]:
        """Time [s] and wrapped flags (m,) of the first step where a cable wraps (None, zeros if never)."""
        memory = WrapMemory.unwrapped(self.robot.cable_count)
        for k, t in enumerate(self.times):
            memory, geometry = advance_wrap(self.robot.exit_points, self.anchors[k], cylinder, memory)
            if geometry.wrapped.any():
                return float(t), geometry.wrapped.copy()
        return None, np.zeros(self.robot.cable_count, bool)

    def touches_any(self, cylinder: Cylinder) -> bool:
        """True when some cable segment meets the cylinder at some path sample."""
        fresh = WrapMemory.unwrapped(self.robot.cable_count)
        return any(advance_wrap(self.robot.exit_points, b, cylinder, fresh)[0].side.any() for b in self.anchors)

    def platform_clearance(self, center: np.ndarray, axis: np.ndarray, length: float) -> float:
        """Smallest distance [m] from the platform reference point to the cylinder's axis segment."""
        rel = self.poses[:, 0:3] - center
        s = np.clip(rel @ axis, -length / 2, length / 2)
        return float(np.min(np.linalg.norm(rel - s[:, None] * axis, axis=1)))


def _placement(
    rng: np.random.Generator, path: NominalPath, cable: int, t_hit: float, u: float, radius: float, offset: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre, axis, sweep direction n) of a cylinder at distance `offset` [m] from cable `cable`
    (1..m) at the point u along the segment at time t_hit, on the side the segment sweeps toward."""
    A, B = path.segment(t_hit)
    A_i = A[cable - 1]
    _, B_next = path.segment(t_hit + 0.05)
    B_i, Bn = B[cable - 1], B_next[cable - 1]
    d = _unit(B_i - A_i)
    point = A_i + u * (B_i - A_i)
    sweep = u * (Bn - B_i)
    sweep -= (sweep @ d) * d
    n = _unit(sweep) if np.linalg.norm(sweep) > 1e-6 else _perpendicular(d, rng)
    axis = _unit(np.cross(d, n))
    return point + offset * n, axis, n


def _place_obstacle(
    spec: CampaignSpec, rng: np.random.Generator, path: NominalPath, contact: bool, duration: float
) -> tuple[dict | None, dict]:
    """Obstacle mapping (or None when placement failed) and the flat placement parameters."""
    dist = spec.obstacle
    params: dict[str, Any] = {}
    for attempt in range(dist.attempts):
        cable = int(rng.choice(dist.cables))
        t_hit = _uniform(rng, (dist.hit_time[0], min(dist.hit_time[1], 0.9 * duration)))
        u = _uniform(rng, dist.along_cable)
        radius = _uniform(rng, dist.radius)
        length = _uniform(rng, dist.length)
        gap = radius + dist.miss_margin + _uniform(rng, (0.02, 0.15))
        center, axis, n = _placement(rng, path, cable, t_hit, u, radius, radius if contact else -gap)
        if path.platform_clearance(center, axis, length) < radius + PLATFORM_CLEARANCE_M:
            continue
        cyl = Cylinder(center=center, axis=axis, radius=radius, length=length)
        params = {
            "target_cable": cable if contact else 0,
            "hit_time_s": t_hit,
            "along_cable": u,
            "obstacle_radius_m": radius,
            "obstacle_length_m": length,
            "placement_attempts": attempt + 1,
            "obstacle_center_x": center[0],
            "obstacle_center_y": center[1],
            "obstacle_center_z": center[2],
        }
        if contact:
            t_first, wrapped = path.first_wrap(cyl)
            if t_first is None or t_first < EARLIEST_CONTACT_S or np.flatnonzero(wrapped).tolist() != [cable - 1]:
                continue
            params["nominal_contact_s"] = t_first
        else:
            inflated = Cylinder(
                center=center, axis=axis, radius=radius + dist.miss_margin, length=length + 2 * dist.miss_margin
            )
            if path.touches_any(inflated):
                continue
            params["nominal_contact_s"] = float("nan")
        obstacle: dict[str, Any] = {
            "center": center.tolist(),
            "axis": axis.tolist(),
            "radius": radius,
            "length": length,
        }
        withdraw = contact and rng.uniform() < dist.withdraw_probability
        params["withdraw"] = bool(withdraw)
        params["contact_duration_s"] = float("nan")
        params["withdraw_speed_mps"] = float("nan")
        if withdraw:
            hold = _uniform(rng, dist.contact_duration)
            speed = _uniform(rng, dist.withdraw_speed)
            obstacle["motion"] = {
                "start_time": params["nominal_contact_s"] + hold,
                "speed": speed,
                "direction": n.tolist(),
            }
            params.update(contact_duration_s=hold, withdraw_speed_mps=speed)
        return obstacle, params
    params.update(target_cable=0, placement_attempts=dist.attempts)
    return None, params


def _push(spec: CampaignSpec, rng: np.random.Generator) -> tuple[dict | None, dict]:
    dist = spec.push
    if not rng.uniform() < dist.probability:
        return None, {
            "push_force_n": 0.0,
            "push_start_s": float("nan"),
            "push_duration_s": float("nan"),
            "push_dir_x": 0.0,
            "push_dir_y": 0.0,
            "push_dir_z": 0.0,
        }
    direction = _unit(rng.normal(size=3))
    magnitude, start, duration = _uniform(rng, dist.force), _uniform(rng, dist.start_time), _uniform(rng, dist.duration)
    push = {
        "start_time": start,
        "duration": duration,
        "ramp": 0.2 * duration,
        "force": (magnitude * direction).tolist(),
        "torque": [0.0, 0.0, 0.0],
    }
    return push, {
        "push_force_n": magnitude,
        "push_start_s": start,
        "push_duration_s": duration,
        "push_dir_x": direction[0],
        "push_dir_y": direction[1],
        "push_dir_z": direction[2],
    }


def statically_feasible(scenario: Scenario) -> bool:
    """The static hold -(w_g) of the plant's mass is feasible within [tau_min, tau_max] at
    FEASIBILITY_SAMPLES points of the nominal path (straight cables; cdpr_model.feasibility)."""
    robot = scenario.robot
    mass = robot.mass if scenario.payload_mass is None else scenario.payload_mass
    wrench = hold_wrench(robot.with_mass(mass).gravity_wrench)
    traj = Trajectory.from_scenario(scenario)
    for t in np.linspace(0.0, scenario.duration, FEASIBILITY_SAMPLES):
        y = traj.sample(float(t))[0]
        w = straight_wrench_matrix(robot.exit_points, robot.anchors, y[0:3], y[3:6])
        if not wrench_feasibility(w, wrench, robot.tension_min, robot.tension_max).feasible:
            return False
    return True


def base_scenario_dict(spec: CampaignSpec) -> tuple[dict, str]:
    """The base scenario's YAML mapping (a copy) and its directory (for relative robot paths)."""
    data, base_dir = _base_scenario(spec.base_scenario)
    return copy.deepcopy(data), base_dir


@functools.lru_cache(maxsize=8)
def _base_scenario(name: str) -> tuple[dict, str]:
    """Read once per worker process (every sample of a campaign starts from it)."""
    path = scenario_path(name)
    return dict(read_yaml(path, "scenario")), str(path.parent)


@functools.lru_cache(maxsize=8)
def robot_mass(robot: str) -> float:
    """Nominal platform mass [kg] of a robot description (file path or bundled name), read once per process."""
    path = Path(robot)
    return load_description(path if path.is_file() else bundled_config(robot)).mass


def draw_sample(spec: CampaignSpec, sample: int) -> Sample:
    """Sample `sample` of the campaign (see the module docstring); never raises for bad luck:
    an infeasible trajectory or a failed placement is a status."""
    from pathlib import Path

    rng, seed = sample_rng(spec.seed, sample)
    base, base_dir = base_scenario_dict(spec)
    data = copy.deepcopy(base)
    data["name"] = f"{spec.name}_{sample:06d}"
    data["robot"] = (
        str(Path(base_dir) / data.get("robot", "craft.yaml"))
        if (Path(base_dir) / data.get("robot", "craft.yaml")).is_file()
        else data.get("robot", "craft.yaml")
    )
    controller = str(rng.choice(spec.controllers))
    management = bool(spec.management[int(rng.integers(len(spec.management)))])
    modes = sorted(spec.sensing)
    mode = modes[int(rng.integers(len(modes)))]
    sensing = {**spec.sensing[mode], "mode": mode, "seed": seed}
    data["sensing"] = sensing
    waypoints = np.asarray(data["trajectory"]["waypoints"], float)
    waypoints = (
        waypoints + rng.uniform(-spec.waypoint_jitter, spec.waypoint_jitter, waypoints.shape)
        if spec.waypoint_jitter
        else waypoints
    )
    scale = _uniform(rng, spec.speed_scale)
    durations = np.asarray(data["trajectory"]["segment_durations"], float) / scale
    data["trajectory"] = {
        **data["trajectory"],
        "waypoints": waypoints.tolist(),
        "segment_durations": durations.tolist(),
    }
    duration = spec.duration if spec.duration is not None else float(durations.sum())
    data["duration"] = duration
    payload_rel = _uniform(rng, spec.payload)
    data["payload_mass"] = robot_mass(data["robot"]) * (1.0 + payload_rel)
    contact = bool(rng.uniform() < spec.obstacle.contact_probability)
    push, push_params = _push(spec, rng)
    data["push"] = push
    params: dict[str, Any] = {
        "speed_scale": scale,
        "payload_rel": payload_rel,
        "payload_mass_kg": data["payload_mass"],
        "duration_s": duration,
        "contact_planned": contact,
        **push_params,
    }
    for j, w in enumerate(waypoints):
        params.update({f"waypoint{j + 1}_x": w[0], f"waypoint{j + 1}_y": w[1], f"waypoint{j + 1}_z": w[2]})
    out = Sample(sample, seed, STATUS_OK, data, controller, management, mode, sensing, params)
    scenario = scenario_from_dict(data, source=data["name"], base_dir=Path(base_dir))
    if not statically_feasible(scenario):
        data["obstacle"] = None
        out.status, out.note = STATUS_INFEASIBLE, "static hold infeasible on the nominal path"
        params.update(target_cable=0)
        return out
    obstacle, ob_params = _place_obstacle(spec, rng, NominalPath(scenario), contact, duration)
    params.update(ob_params)
    data["obstacle"] = obstacle
    if obstacle is None:
        out.status = STATUS_PLACEMENT
        out.note = f"no {'hitting' if contact else 'missing'} placement in {spec.obstacle.attempts} attempts"
    return out
