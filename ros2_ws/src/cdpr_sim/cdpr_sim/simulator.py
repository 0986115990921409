"""Plant simulator core (no rclpy): rigid platform (3) driven by cables that may wrap on a
cylinder (docs/design.md §4, §5), integrated with classic RK4 at the plant rate.

Per plant step of length dt (10 ms at 100 Hz), split into `substeps` RK4 steps:
- the commanded tensions are made physical: a negative command slackens the cable (applied 0,
  counted); with a winch time constant T > 0 the applied tension follows
  tau(s) = tau_cmd + (tau_0 - tau_cmd) exp(-s / T) (exact first-order lag);
- each RK4 stage builds the cable geometry with the wrap memory of the step start (the set of
  wrapped cables changes only between steps: onset and unwrap are detected at step ends) and
  the obstacle pose at the stage time, sums the cable forces along the first free segment at
  each anchor and evaluates x_dot with cdpr_model.dynamics.body_frame_derivative and the
  injected external wrench;
- at the step end the wrap memory is updated (onset, side, unwrap).
Measurements (as sensors would give them): pose/twist, true wrapped cable lengths and rates
(encoders), applied tensions; optional seeded Gaussian noise, quantisation and latency.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from cdpr_model.description import DescriptionError, RobotDescription
from cdpr_model.distribution import static_hold_tensions
from cdpr_model.dynamics import body_frame_derivative
from cdpr_model.kinematics import (
    anchor_velocities,
    anchors_world,
    rotation_zyx,
    rotation_zyx_entries,
    row_norms,
    stacked_wrench_map,
)
from cdpr_model.scenario import ObstacleSpec, Scenario
from cdpr_model.types import angular_velocity, linear_velocity, orientation, position

from .wrapping import (
    CableGeometry,
    Cylinder,
    Projected,
    WrapMemory,
    advance_wrap,
    advance_wrap_points,
    anchor_unit,
    cable_geometry,
    obstacle_force,
)

# (cable index i, wrap side, arc [rad], exit point A_i [m], anchor b_i [m]) of a cable wrapped on the obstacle
WrappedCable = tuple[int, int, float, list[float], list[float]]


@dataclass(frozen=True)
class SensorModel:
    """Sensor imperfections, all off by default. Standard deviations: position [m], angle [rad],
    linear velocity [m/s], angular velocity [rad/s], cable length [m], length rate [m/s],
    tension [N]; quanta (0 = none): length [m], tension [N]; latency in plant steps; RNG seed."""

    position_std: float = 0.0
    angle_std: float = 0.0
    velocity_std: float = 0.0
    angular_velocity_std: float = 0.0
    length_std: float = 0.0
    length_rate_std: float = 0.0
    tension_std: float = 0.0
    length_quantum: float = 0.0
    tension_quantum: float = 0.0
    latency_steps: int = 0
    seed: int = 0


@dataclass(frozen=True)
class PlantConfig:
    """substeps: RK4 steps per plant step; winch_time_constant [s] (0 = ideal tension source)."""

    substeps: int = 1
    winch_time_constant: float = 0.0
    sensors: SensorModel = field(default_factory=SensorModel)


def plant_config_from_dict(data: Mapping[str, Any] | None) -> PlantConfig:
    """Validate the `plant` section of a params/scenario mapping; errors name the field."""
    data = dict(data or {})
    sensors = dict(data.pop("sensors", {}) or {})
    substeps = data.pop("substeps", 1)
    lag = data.pop("winch_time_constant", 0.0)
    if data:
        raise DescriptionError(
            f"plant config: unknown field(s) {sorted(data)}; known: substeps, winch_time_constant, sensors"
        )
    if not isinstance(substeps, int) or substeps < 1:
        raise DescriptionError(f"plant config field 'substeps': must be an integer >= 1, got {substeps!r}")
    if not isinstance(lag, (int, float)) or not math.isfinite(lag) or lag < 0:
        raise DescriptionError(f"plant config field 'winch_time_constant': must be >= 0 s, got {lag!r}")
    known = SensorModel.__dataclass_fields__
    for key, value in sensors.items():
        if key not in known:
            raise DescriptionError(f"plant config field 'sensors.{key}': unknown; known: {', '.join(known)}")
        if key in ("latency_steps", "seed"):
            if not isinstance(value, int) or value < 0:
                raise DescriptionError(f"plant config field 'sensors.{key}': must be an integer >= 0, got {value!r}")
        elif not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise DescriptionError(f"plant config field 'sensors.{key}': must be a number >= 0, got {value!r}")
    return PlantConfig(substeps=substeps, winch_time_constant=float(lag), sensors=SensorModel(**sensors))


@dataclass(frozen=True)
class Measurement:
    """What the sensors report at time t [s]: state x (12,), cable lengths [m], rates [m/s],
    tensions [N] (applied, as load cells read them)."""

    time: float
    state: np.ndarray
    lengths: np.ndarray
    length_rates: np.ndarray
    tensions: np.ndarray


@dataclass(frozen=True)
class WrapSnapshot:
    """Ground truth of the wrapping at time t (for sim/wrap)."""

    time: float
    geometry: CableGeometry
    obstacle: Cylinder | None
    obstacle_force: np.ndarray


def initial_state(scenario: Scenario) -> np.ndarray:
    """x_0: the scenario's start pose at rest."""
    return np.concatenate((scenario.start_position, scenario.start_orientation, np.zeros(6)))


# Contact models of the obstacle shapes of cdpr_model.scenario.OBSTACLE_SHAPES: name ->
# (spec, centre [m]) -> the wrapping model's obstacle (cdpr_sim.wrapping).
OBSTACLE_MODELS: dict[str, Callable[[ObstacleSpec, np.ndarray], Cylinder]] = {
    "cylinder": lambda spec, center: Cylinder(center=center, axis=spec.axis, radius=spec.radius, length=spec.length),
}


class PlantSimulator:
    """Fixed-step simulator of the platform with wrapping cables; deterministic for a seed."""

    def __init__(
        self, scenario: Scenario, config: PlantConfig = PlantConfig(), state: np.ndarray | None = None
    ) -> None:
        self.scenario = scenario
        self.config = config
        robot = scenario.robot
        self.model: RobotDescription = (
            robot if scenario.payload_mass is None else robot.with_mass(scenario.payload_mass)
        )
        self.dt = scenario.plant_period
        self.step_index = 0
        self.state = initial_state(scenario) if state is None else np.array(state, dtype=float)
        m = robot.cable_count
        self.applied_tensions = np.zeros(m)
        self.slack_count = 0
        self.memory = WrapMemory.unwrapped(m)
        self._rng = np.random.default_rng(config.sensors.seed)
        self._ideal_sensors = replace(config.sensors, seed=0) == SensorModel()  # no noise, quanta, latency
        self._delay: deque[Measurement] = deque()
        self._static_obstacle: Cylinder | None = None
        self._has_push = scenario.push is not None
        self._wrench_map = stacked_wrench_map(self.model.anchors)
        self._exit_point_list = self.model.exit_points.tolist()
        self._anchor_list = self.model.anchors.tolist()
        self._wrapped_cables: list[WrappedCable] = []
        self._wrapped_for: WrapMemory | None = None  # the memory _wrapped_cables belongs to
        # (cylinder, its projection of the exit points) while a step's obstacle is static, else None
        self._step_obstacle: tuple[Cylinder, list[Projected]] | None = None
        self._geometry = self._geometry_at(self.state, 0.0, self.memory)
        self._geometry_state = self.state.tobytes()  # the bytes of the state self._geometry belongs to
        self._lever_arms: np.ndarray | None = None  # R b_i (m, 3) [m] at _geometry_state (set by step)

    # ---- geometry ---------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulation time [s] (exact multiple of dt)."""
        return self.step_index * self.dt

    def obstacle_at(self, t: float) -> Cylinder | None:
        """The obstacle at time t (the static cylinder is built once)."""
        spec = self.scenario.obstacle
        if spec is None:
            return None
        model = OBSTACLE_MODELS[spec.shape]
        if spec.motion is None or t <= spec.motion.start_time:
            if self._static_obstacle is None:
                self._static_obstacle = model(spec, spec.center)
            return self._static_obstacle
        return model(spec, spec.center_at(t))

    def _geometry_at(self, state: np.ndarray, t: float, memory: WrapMemory) -> CableGeometry:
        return cable_geometry(self.model.exit_points, self.anchors_world(state), self.obstacle_at(t), memory)

    def external_wrench(self, t: float) -> np.ndarray:
        """Injected wrench on the platform [N, N m] (the "push" variant), world frame."""
        push = self.scenario.push
        return np.zeros(6) if push is None else push.wrench(t)

    # ---- dynamics ---------------------------------------------------------------------
    def _derivative(
        self, state: np.ndarray, t: float, tensions: np.ndarray, geometry: CableGeometry | None = None
    ) -> np.ndarray:
        """x_dot of (3) with the wrapped cable directions (the equations of
        cdpr_model.dynamics.state_derivative), evaluated in the platform frame.

        With c_i = R^T (A_i - p) the exit points seen from the platform, a straight cable pulls
        along d_i = c_i - b_i with weight tau_i / |d_i|; a wrapped cable along R^T u_i (u_i the
        unit vector from B_i towards D_i) with weight tau_i. f_b = sum w_i d_i and
        tau_b = sum b_i x (w_i d_i) (one product with kinematics.stacked_wrench_map) go to
        body_frame_derivative (no lever arms in the world). `geometry`: the cable geometry at this
        state, time and wrap memory when the caller has it (the end of the previous step): then
        d_i / |d_i| = R^T unit_at_anchor_i for every cable (the same directions to rounding)."""
        model = self.model
        entries = rotation_zyx_entries(state[3:6])
        rotation = np.array(entries).reshape(3, 3)
        if geometry is not None:
            directions, weights = geometry.unit_at_anchor @ rotation, tensions
        else:
            directions, weights = self._body_directions(state, t, tensions, entries, rotation)
        wrench = self._wrench_map @ (directions * weights[:, None]).ravel()
        if self._has_push:
            push = self.external_wrench(t)
            wrench[:3] += push[:3] @ rotation
            wrench[3:] += push[3:] @ rotation
        return body_frame_derivative(model, state, entries, wrench)

    def _body_directions(
        self, state: np.ndarray, t: float, tensions: np.ndarray, entries: tuple[float, ...], rotation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(cable directions d_i (m, 3) in the platform frame, weights (m,) [N/m or N]) of _derivative."""
        model = self.model
        directions = (model.exit_points - state[:3]) @ rotation - model.anchors
        weights = tensions / row_norms(directions)
        if self._wrapped_cables:  # scalar code: usually one cable, cheaper than numpy glue
            if self._step_obstacle is not None:  # the obstacle does not move during this step
                cylinder, exit_projected = self._step_obstacle
            else:
                moving = self.obstacle_at(t)
                assert moving is not None  # (narrowing: cables wrap only with an obstacle)
                cylinder, exit_projected = moving, moving.projected(model.exit_points)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = entries
            px, py, pz = state[:3].tolist()
            for i, side, arc, a_pt, (bx, by, bz) in self._wrapped_cables:
                b_pt = (
                    px + r00 * bx + r01 * by + r02 * bz,
                    py + r10 * bx + r11 * by + r12 * bz,
                    pz + r20 * bx + r21 * by + r22 * bz,
                )
                unit = anchor_unit(a_pt, b_pt, cylinder, side, arc, exit_projected[i])
                if unit is not None:
                    ux, uy, uz = unit
                    directions[i] = (
                        r00 * ux + r10 * uy + r20 * uz,
                        r01 * ux + r11 * uy + r21 * uz,
                        r02 * ux + r12 * uy + r22 * uz,
                    )
                    weights[i] = tensions[i]
        return directions, weights

    def _wrapped_cable_list(self) -> list[WrappedCable]:
        """(i, side, arc, A_i, b_i) as plain floats for the cables the memory holds wrapped."""
        if self.scenario.obstacle is None:
            return []
        memory = self.memory
        if self._wrapped_for is memory:  # (a WrapMemory is immutable; advance_wrap makes a new one)
            return self._wrapped_cables
        exit_points, anchors = self._exit_point_list, self._anchor_list
        self._wrapped_for = memory
        return [
            (i, side, arc, exit_points[i], anchors[i])
            for i, (side, arc) in enumerate(zip(memory.side.tolist(), memory.arc.tolist()))
            if side
        ]

    def _tension_at(self, start: np.ndarray, command: np.ndarray, elapsed: float) -> np.ndarray:
        lag = self.config.winch_time_constant
        if lag <= 0.0:
            return command
        tensions: np.ndarray = command + (start - command) * math.exp(-elapsed / lag)
        return tensions

    def step(self, tension_command: np.ndarray) -> None:
        """Advance one plant period with the commanded tensions [N] held (zero-order hold)."""
        command = np.array(tension_command, dtype=float)  # a copy: applied_tensions may alias it
        values = command.tolist() if command.shape == self.applied_tensions.shape else None
        if values is None or not all(map(math.isfinite, values)):
            raise ValueError(f"tension command must be {self.applied_tensions.size} finite values")
        if min(values) < 0.0:  # (plain floats: the same tests as the elementwise ones, fewer numpy calls)
            slack = command < 0.0
            self.slack_count += int(np.count_nonzero(slack))
            command[slack] = 0.0
        self._wrapped_cables = self._wrapped_cable_list()
        h = self.dt / self.config.substeps
        t0 = self.time
        self._step_obstacle = None
        if self._wrapped_cables:
            spec = self.scenario.obstacle
            assert spec is not None  # (narrowing: cables wrap only with an obstacle)
            t_end = t0 + (self.config.substeps - 1) * h + h  # the last stage's time, as the loop computes it
            if spec.motion is None or t_end <= spec.motion.start_time:  # obstacle_at: the static one at every stage
                cylinder = self.obstacle_at(t0)
                assert cylinder is not None
                self._step_obstacle = (cylinder, cylinder.projected(self.model.exit_points))
        tau0 = self.applied_tensions
        x = self.state
        for i in range(self.config.substeps):
            ts = t0 + i * h
            e0 = i * h
            tau_a = self._tension_at(tau0, command, e0)
            tau_m = self._tension_at(tau0, command, e0 + 0.5 * h)
            tau_b = self._tension_at(tau0, command, e0 + h)
            k1 = self._derivative(x, ts, tau_a, self._geometry if i == 0 and self._geometry_is_current() else None)
            k2 = self._derivative(x + 0.5 * h * k1, ts + 0.5 * h, tau_m)
            k3 = self._derivative(x + 0.5 * h * k2, ts + 0.5 * h, tau_m)
            k4 = self._derivative(x + h * k3, ts + h, tau_b)
            # x + h/6 (k1 + 2 k2 + 2 k3 + k4), in place on the stage results
            k2 += k3
            k2 *= 2.0
            k2 += k1
            k2 += k4
            k2 *= h / 6.0
            k2 += x
            x = k2
        self.state = x
        self._step_obstacle = None
        self.applied_tensions = self._tension_at(tau0, command, self.dt)
        self.step_index += 1
        t1 = self.time
        lever = self.model.anchors @ rotation_zyx(x[3:6]).T  # anchors_world(x) = p + lever, kept
        anchors = x[:3] + lever
        cylinder = self.obstacle_at(t1)
        if cylinder is None:
            self.memory, self._geometry = advance_wrap(self.model.exit_points, anchors, None, self.memory)
        else:  # advance_wrap without re-checking the plant's own arrays
            self.memory, self._geometry = advance_wrap_points(
                self.model.exit_points, self._exit_point_list, anchors, cylinder, self.memory
            )
        self._geometry_state = x.tobytes()
        self._lever_arms = lever

    def _geometry_is_current(self) -> bool:
        """True when self._geometry was computed at the current state (it is, unless the state was
        assigned or changed since the last step): the next step's first stage can reuse it."""
        # (bytes: equal bytes are equal values; cheaper than an elementwise comparison)
        return self.state.tobytes() == self._geometry_state

    def _current_lever_arms(self) -> np.ndarray:
        """R b_i (m, 3) [m] at the current state (the last step's when the state is still its end state)."""
        if self._lever_arms is not None and self._geometry_is_current():
            return self._lever_arms
        lever: np.ndarray = self.model.anchors @ rotation_zyx(orientation(self.state)).T
        return lever

    # ---- outputs ----------------------------------------------------------------------
    def length_rates(self) -> np.ndarray:
        """Cable length rates [m/s]: -u_B.(B_dot - V) + u_A.V with V the obstacle velocity."""
        x = self.state
        anchor_velocity = anchor_velocities(linear_velocity(x), angular_velocity(x), self._current_lever_arms())
        geometry = self._geometry
        rates: np.ndarray = -np.einsum("ij,ij->i", geometry.unit_at_anchor, anchor_velocity)
        spec = self.scenario.obstacle
        if (
            spec is not None
            and spec.motion is not None
            and self.time > spec.motion.start_time
            and np.any(geometry.wrapped)
        ):
            velocity = spec.motion.direction * spec.motion.speed
            wrapped = geometry.wrapped
            rates[wrapped] += (geometry.unit_at_anchor[wrapped] + geometry.unit_at_exit[wrapped]) @ velocity
        return rates

    def true_measurement(self) -> Measurement:
        """Noise-free measurement at the current time."""
        return Measurement(
            self.time,
            self.state.copy(),
            self._geometry.length.copy(),
            self.length_rates(),
            self.applied_tensions.copy(),
        )

    def measure(self) -> Measurement:
        """Measurement with the configured sensor model (noise, quantisation, latency)."""
        s = self.config.sensors
        if self._ideal_sensors:  # the values of the general path below (x + 0.0: new arrays, -0.0 -> 0.0)
            return Measurement(
                self.time,
                self.state.copy(),
                self._geometry.length + 0.0,
                self.length_rates() + 0.0,
                self.applied_tensions + 0.0,
            )
        meas = self.true_measurement()
        if s.position_std or s.angle_std or s.velocity_std or s.angular_velocity_std:
            std = np.repeat([s.position_std, s.angle_std, s.velocity_std, s.angular_velocity_std], 3)
            meas = replace(meas, state=meas.state + self._rng.normal(0.0, 1.0, 12) * std)
        m = meas.lengths.size
        lengths = meas.lengths + (self._rng.normal(0.0, s.length_std, m) if s.length_std else 0.0)
        rates = meas.length_rates + (self._rng.normal(0.0, s.length_rate_std, m) if s.length_rate_std else 0.0)
        tensions = meas.tensions + (self._rng.normal(0.0, s.tension_std, m) if s.tension_std else 0.0)
        if s.length_quantum:
            lengths = np.round(lengths / s.length_quantum) * s.length_quantum
        if s.tension_quantum:
            tensions = np.round(tensions / s.tension_quantum) * s.tension_quantum
        meas = replace(meas, lengths=lengths, length_rates=rates, tensions=tensions)
        if s.latency_steps == 0:
            return meas
        self._delay.append(meas)
        delayed = self._delay[0] if len(self._delay) > s.latency_steps else self._delay[-1]
        if len(self._delay) > s.latency_steps:
            self._delay.popleft()
        return replace(delayed, time=meas.time)

    def wrap_snapshot(self) -> WrapSnapshot:
        """Ground truth of the wrap and the cables' force on the obstacle at the current time."""
        return WrapSnapshot(self.time, self._geometry, self.obstacle_at(self.time), self.obstacle_force())

    def obstacle_force(self) -> np.ndarray:
        """The cables' force on the obstacle at the current time (3,) [N], world (wrap_snapshot's)."""
        geometry = self._geometry
        wrapped = geometry.wrapped.tolist()
        if wrapped.count(True) == 1:  # one wrapped cable (the usual case): wrapping.obstacle_force in scalars
            i = wrapped.index(True)
            ax, ay, az = self._exit_point_list[i]
            bx, by, bz = (self.state[:3] + self._current_lever_arms()[i]).tolist()  # anchors_world()[i]
            cx, cy, cz = geometry.point_c[i].tolist()
            dx, dy, dz = geometry.point_d[i].tolist()
            tau = float(self.applied_tensions[i])
            ax, ay, az, bx, by, bz = ax - cx, ay - cy, az - cz, bx - dx, by - dy, bz - dz
            na = math.sqrt(ax * ax + ay * ay + az * az)
            nb = math.sqrt(bx * bx + by * by + bz * bz)
            # tau @ u of one row: one product; + 0.0 as the product's sum from 0 gives (-0.0 -> 0.0)
            return np.array(
                (
                    tau * (ax / na + bx / nb) + 0.0,
                    tau * (ay / na + by / nb) + 0.0,
                    tau * (az / na + bz / nb) + 0.0,
                )
            )
        if True in wrapped:
            anchors = position(self.state) + self._current_lever_arms()  # anchors_world()
            return obstacle_force(geometry, self.model.exit_points, anchors, self.applied_tensions)
        return np.zeros(3)  # what obstacle_force returns without a wrapped cable, without computing the anchors

    def hold_tensions(self) -> np.ndarray:
        """Minimum-norm tensions holding the current pose statically (straight-cable model) [N]."""
        return static_hold_tensions(self.model, position(self.state), orientation(self.state))

    def anchors_world(self, state: np.ndarray | None = None) -> np.ndarray:
        """B_i = p + R b_i in the world [m] at `state` (default: the current state)."""
        x = self.state if state is None else state
        return anchors_world(position(x), rotation_zyx(orientation(x)), self.model.anchors)
