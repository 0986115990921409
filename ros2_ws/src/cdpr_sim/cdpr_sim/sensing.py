"""Sensor models of a real CDPR (pure numpy, no rclpy): winch encoders, tension from motor current
or load cells, and an optional motion-capture tracker (docs/design.md §3, "Sensing").

What is modelled (and what is not)
----------------------------------
* The plant's dynamics keep the cables massless and inelastic (docs/design.md §4): the simulated
  geometric path length L_i (wrapped or straight) is the length under the applied tension tau_i.
  The elastic stretch enters the *measurement* only: a winch encoder counts the cable the drum
  paid out, i.e. the unstretched length L0_i = L_i EA_i / (EA_i + tau_i)
  (cdpr_model.cables.unstretched_length; stretch ~ tau L / EA, 0.5 mm at 20 N, 2.5 m, EA 1e5 N).
  Only the free length A_i -> B_i is counted. The encoder adds seeded Gaussian noise
  (`encoder_noise_std` [m]) and quantises to `encoder_resolution` [m]. The drive's velocity
  reading is dL0/dt ~ L_dot EA/(EA + tau) (the tau_dot term is neglected) plus Gaussian noise
  (`encoder_rate_noise_std` [m/s], a filtered drive velocity).
* Tension from the motor current (`tension_source: winch`): quasi-static drum (inertia
  neglected), drum speed omega_i = dL0_i/dt / r (> 0 paying out). The cable pulls the drum with
  r tau; friction opposes the rotation; the motor balances both, so its torque is
      T_m = r tau - (T_c tanh(omega / omega_s) + c_v omega)
  and the drive reports tau_meas = T_m / r + bias_i + noise: paying out (cable lengthening) reads
  LOW, reeling in reads HIGH. T_c = `winch_coulomb_torque` [N m], c_v = `winch_viscous_coefficient`
  [N m s/rad], r = `drum_radius` [m], omega_s = `coulomb_smoothing_speed` [rad/s] (tanh instead of
  sign: Coulomb friction at rest is indeterminate), bias_i ~ N(0, `tension_bias_std`) drawn once
  per run, noise ~ N(0, `tension_noise_std`). The applied tension is the plant's (the tension loop
  of the drive is not modelled); only its measurement is corrupted.
  `tension_source: load_cell`: tau + bias + noise (no friction).
* Tracker (`tracker: true`): the true pose [p, theta] captured every 1/`tracker_rate` s at plant
  steps (the tracker rate must divide the plant rate), with Gaussian noise (`tracker_position_std`
  [m], `tracker_angle_std` [rad] per Euler angle) and delivered `tracker_latency` [s] later (at the
  first plant step at or after capture + latency: the latency is rounded up to the plant period);
  the sample keeps its capture stamp.
All random draws come from one numpy Generator seeded with `seed`.

Modes: `ideal` (no sensing model: the plant publishes the exact state, today's behaviour bit for
bit), `realistic` (encoders, winch tension, no tracker), `realistic_tracker` (plus the tracker).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from cdpr_model.cables import unstretched_length
from cdpr_model.description import DescriptionError, RobotDescription

SENSING_MODES = ("ideal", "realistic", "realistic_tracker")
TENSION_SOURCES = ("winch", "load_cell")


@dataclass(frozen=True)
class SensingConfig:
    """Sensing mode and sensor parameters (scenario section `sensing`); SI units, see module doc."""

    mode: str = "ideal"
    encoder_noise_std: float = 5.0e-5
    encoder_resolution: float = 1.0e-5
    encoder_rate_noise_std: float = 1.0e-3
    tension_source: str = "winch"
    tension_noise_std: float = 0.5
    tension_bias_std: float = 0.2
    drum_radius: float = 0.04
    winch_coulomb_torque: float = 0.02
    winch_viscous_coefficient: float = 0.002
    coulomb_smoothing_speed: float = 0.01
    tracker_rate: float = 100.0
    tracker_latency: float = 0.015
    tracker_position_std: float = 2.0e-4
    tracker_angle_std: float = math.radians(0.05)
    seed: int = 0

    @property
    def estimated(self) -> bool:
        """True when the pose is estimated (state_estimator publishes `state`, truth on `sim/state`)."""
        return self.mode != "ideal"

    @property
    def tracker(self) -> bool:
        return self.mode == "realistic_tracker"


def sensing_config_from_dict(data: Mapping[str, Any] | None, mode: str | None = None) -> SensingConfig:
    """Validate a `sensing` mapping (fields of SensingConfig); `mode` (e.g. from --sensing) overrides
    data['mode']. Errors name the field and the fix."""
    data = dict(data or {})
    if not isinstance(data, dict):
        raise DescriptionError("scenario field 'sensing': must be a mapping")
    if mode is not None:
        data["mode"] = mode
    known = {f.name: f for f in fields(SensingConfig)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise DescriptionError(f"scenario field 'sensing.{unknown[0]}': unknown; known: {', '.join(known)}")
    if data.get("mode", "ideal") not in SENSING_MODES:
        raise DescriptionError(
            f"scenario field 'sensing.mode': must be one of {', '.join(SENSING_MODES)}, got {data['mode']!r}"
        )
    if data.get("tension_source", "winch") not in TENSION_SOURCES:
        raise DescriptionError(
            f"scenario field 'sensing.tension_source': must be one of {', '.join(TENSION_SOURCES)}, "
            f"got {data['tension_source']!r}"
        )
    for key, value in data.items():
        if key in ("mode", "tension_source"):
            continue
        if key == "seed":
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise DescriptionError(f"scenario field 'sensing.seed': must be an integer >= 0, got {value!r}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise DescriptionError(f"scenario field 'sensing.{key}': must be a finite number >= 0, got {value!r}")
        data[key] = float(value)
    for key in ("drum_radius", "tracker_rate", "coulomb_smoothing_speed"):
        if key in data and data[key] <= 0:
            raise DescriptionError(f"scenario field 'sensing.{key}': must be > 0")
    return SensingConfig(**data)


@dataclass(frozen=True)
class CableReading:
    """What the drives report at one step: lengths (m,) [m], rates (m,) [m/s], tensions (m,) [N]."""

    lengths: np.ndarray
    length_rates: np.ndarray
    tensions: np.ndarray


@dataclass(frozen=True)
class TrackerSample:
    """A tracker pose [p (m), theta (rad)] (6,) captured at `stamp` [s]."""

    stamp: float
    pose: np.ndarray


def winch_measured_tension(tension: np.ndarray, drum_speed: np.ndarray, config: SensingConfig) -> np.ndarray:
    """tau_meas = tau - (T_c tanh(omega/omega_s) + c_v omega) / r [N] (before bias and noise);
    omega (m,) [rad/s] > 0 paying out. Quasi-static drum torque balance, see the module doc."""
    friction = (
        config.winch_coulomb_torque * np.tanh(drum_speed / config.coulomb_smoothing_speed)
        + config.winch_viscous_coefficient * drum_speed
    )
    return tension - friction / config.drum_radius


class SensingModel:
    """Stateful, seeded sensor models of one run (create one per plant)."""

    def __init__(self, robot: RobotDescription, config: SensingConfig, plant_rate: float) -> None:
        self.robot = robot
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        m = robot.cable_count
        self.tension_bias = self.rng.normal(0.0, config.tension_bias_std, m) if config.tension_bias_std else np.zeros(m)
        self.plant_rate = float(plant_rate)
        ratio = plant_rate / config.tracker_rate
        if config.tracker and (abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1):
            raise DescriptionError(
                f"scenario field 'sensing.tracker_rate': {config.tracker_rate} Hz must divide the "
                f"plant rate {plant_rate} Hz (plant_hz / tracker_rate an integer >= 1)"
            )
        self.tracker_decimation = max(1, int(round(ratio)))
        self._tracker_queue: deque[TrackerSample] = deque()

    def cable_reading(self, lengths: np.ndarray, length_rates: np.ndarray, tensions: np.ndarray) -> CableReading:
        """Encoder lengths/rates and measured tensions from the plant's geometric lengths (m,) [m],
        their rates [m/s] and the applied tensions [N]."""
        c, m = self.config, lengths.size
        ea = self.robot.cable_stiffness_ea
        paid_out = unstretched_length(lengths, tensions, ea)
        paid_rate = length_rates * ea / (ea + np.maximum(tensions, 0.0))
        measured = paid_out + self.rng.normal(0.0, c.encoder_noise_std, m)
        if c.encoder_resolution:
            measured = np.round(measured / c.encoder_resolution) * c.encoder_resolution
        rates = paid_rate + self.rng.normal(0.0, c.encoder_rate_noise_std, m)
        if c.tension_source == "winch":
            sensed = winch_measured_tension(tensions, paid_rate / c.drum_radius, c)
        else:
            sensed = tensions.copy()
        sensed = sensed + self.tension_bias + self.rng.normal(0.0, c.tension_noise_std, m)
        return CableReading(measured, rates, sensed)

    def tracker_samples(self, step_index: int, true_pose: np.ndarray) -> list[TrackerSample]:
        """Capture at this step (if it is a tracker tick) and return the samples due at step
        `step_index` (capture + latency <= t_k), oldest first. Call once per plant step, in order."""
        c = self.config
        if not c.tracker:
            return []
        t = step_index / self.plant_rate
        if step_index % self.tracker_decimation == 0:
            noise = np.concatenate(
                (self.rng.normal(0.0, c.tracker_position_std, 3), self.rng.normal(0.0, c.tracker_angle_std, 3))
            )
            self._tracker_queue.append(TrackerSample(t, np.asarray(true_pose, dtype=float)[:6] + noise))
        due = []
        while self._tracker_queue and self._tracker_queue[0].stamp + c.tracker_latency <= t + 1e-9:
            due.append(self._tracker_queue.popleft())
        return due


def with_mode(config: SensingConfig, mode: str | None) -> SensingConfig:
    """The config with another mode (validated), e.g. from `cdpr run --sensing`."""
    if mode is None:
        return config
    if mode not in SENSING_MODES:
        raise DescriptionError(f"--sensing: must be one of {', '.join(SENSING_MODES)}, got {mode!r}")
    return replace(config, mode=mode)
