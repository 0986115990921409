"""In-process closed loop (no ROS): plant + collision detector + tension manager + controller +
allocator, stepped exactly like the lockstep ROS run, for tests and benchmarks.

Per plant step k (t_k = k * period, computed from integer nanoseconds as the nodes do):
measurement -> detector -> manager (bounds of t_k) -> on control ticks: controller + allocator
against the lowest bound over the hold interval [t_k, t_k + T_c] (upper_held; tension command of t_k)
-> plant step with the held command. The ROS lockstep run computes the
same functions on the same (float64-exact) message contents, so both give the same numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cdpr_collision.bounds import BoundsOutput, ManagerConfig, TensionBoundManager
from cdpr_collision.detector import CollisionDetector, DetectorConfig
from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import control_tick, load_control_config, make_controller
from cdpr_control.trajectory import Trajectory
from cdpr_model.scenario import Scenario
from cdpr_model.timebase import ns_to_seconds, seconds_to_ns
from cdpr_model.types import StraightGeometry, straight_geometry
from cdpr_sim.sensing import SensingConfig, sensing_config_from_dict
from cdpr_sim.simulator import PlantConfig, PlantSimulator

from .sensed_loop import SensedFrontEnd


@dataclass
class LoopRecord:
    """Time series of one closed-loop run (rows = plant steps k = 0..N, or control ticks)."""

    time: list = field(default_factory=list)  # t_k [s]
    state: list = field(default_factory=list)  # measured x (12,)
    true_state: list = field(default_factory=list)  # plant state (12,)
    lengths: list = field(default_factory=list)  # measured cable lengths [m]
    applied: list = field(default_factory=list)  # applied tensions [N]
    wrapped: list = field(default_factory=list)  # ground-truth wrap flags
    upper: list = field(default_factory=list)  # managed upper bounds [N]
    in_collision: list = field(default_factory=list)
    collision_cable: list = field(default_factory=list)
    collision_kind: list = field(default_factory=list)
    obstacle_force: list = field(default_factory=list)  # force of the cables on the obstacle [N] (3,)
    tick_time: list = field(default_factory=list)  # control tick times [s]
    command: list = field(default_factory=list)  # tension commands [N]
    wrench: list = field(default_factory=list)  # commanded wrench [N, N m]
    reference: list = field(default_factory=list)  # y_d (6,)
    error: list = field(default_factory=list)  # eta (12,)
    lyapunov: list = field(default_factory=list)
    lyapunov_rate: list = field(default_factory=list)
    lyapunov_bound: list = field(default_factory=list)
    slack: list = field(default_factory=list)
    proposal: list = field(default_factory=list)  # controller QP tensions (CLF) [N]
    qp_status: list = field(default_factory=list)
    tick_seconds: list = field(default_factory=list)  # wall time of each control tick [s]
    step_seconds: list = field(default_factory=list)  # wall time of each plant step [s]

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


class ClosedLoop:
    """The stack in one process; `run()` returns a LoopRecord."""

    def __init__(
        self,
        scenario: Scenario,
        controller: str = "res_iss_clf_qp",
        management: bool = True,
        plant_config: PlantConfig = PlantConfig(),
        control_config=None,
        detector_config: DetectorConfig | None = None,
        manager_config: ManagerConfig | None = None,
        sensing: SensingConfig | None = None,
    ) -> None:
        self.scenario = scenario
        robot = scenario.robot
        self.plant = PlantSimulator(scenario, plant_config)
        config = control_config if control_config is not None else load_control_config(None)
        self.controller = make_controller(controller, robot, config, scenario.control_period)
        self.allocator = TensionAllocator.for_robot(robot, config.allocator)
        self.trajectory = Trajectory.from_scenario(scenario)
        self.detector = CollisionDetector(robot, detector_config or DetectorConfig.load(None))
        self.control_period = scenario.control_period
        self.manager = TensionBoundManager(robot, manager_config or ManagerConfig.load(None), self.control_period)
        self.management = management
        self.period_ns = seconds_to_ns(scenario.plant_period)
        self.command = self.plant.hold_tensions()
        self.sensing = sensing if sensing is not None else sensing_config_from_dict(scenario.sensing)
        self.front_end = (
            SensedFrontEnd(scenario, self.sensing, detector_config or DetectorConfig.load(None))
            if self.sensing.estimated
            else None
        )
        self.observer = None  # optional: on_step(t, meas, detection, bounds, lower, upper, plant), on_tick(t, tick)
        self.last_bounds: BoundsOutput | None = None

    def bounds(
        self, stamp: int, detection, state: np.ndarray, geometry: StraightGeometry | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lower, upper, upper_held) at stamp [ns]: the bound of this step and the lowest bound over the
        interval a command computed now is held (what the controller and allocator command against)."""
        out: BoundsOutput = self.manager.update(stamp, detection, state, geometry=geometry)
        self.last_bounds = out
        if not self.management:
            robot = self.scenario.robot
            return robot.tension_min.copy(), robot.tension_max.copy(), robot.tension_max.copy()
        return out.lower, out.upper, out.upper_held

    def run(self, steps: int | None = None, record: bool = True) -> LoopRecord:
        """Step the loop `steps` plant steps (None = the scenario's); record=False keeps only the wall
        times in the LoopRecord (an observer records what it needs, e.g. inprocess.TopicRecorder)."""
        rec = LoopRecord()
        steps = self.scenario.step_count if steps is None else steps
        dec = self.scenario.control_decimation
        for k in range(steps + 1):
            stamp = k * self.period_ns
            t = ns_to_seconds(stamp)
            if self.front_end is None:
                meas = self.plant.measure()
                geometry = straight_geometry(self.scenario.robot, meas.state)  # W once per step, shared
                detection = self.detector.update(
                    stamp, meas.state, meas.lengths, meas.length_rates, meas.tensions, geometry
                )
            else:  # estimated pose: sensor models -> state estimator -> detection on the estimate
                meas, detection = self.front_end.step(k, t, self.plant)
                geometry = straight_geometry(self.scenario.robot, meas.state)
            lower, upper, upper_held = self.bounds(stamp, detection, meas.state, geometry)
            if record:
                self._record_step(rec, t, meas, detection, upper)
            if self.observer is not None:
                self.observer.on_step(t, meas, detection, self.last_bounds, lower, upper, self.plant)
            if k % dec == 0:
                start = time.perf_counter()
                tick = control_tick(
                    self.controller,
                    self.allocator,
                    self.scenario.robot,
                    self.trajectory,
                    t,
                    meas.state,
                    lower,
                    upper_held,
                    geometry,
                )
                rec.tick_seconds.append(time.perf_counter() - start)
                self.command = tick.tensions
                if self.observer is not None:
                    self.observer.on_tick(t, tick)
                if record:
                    self._record_tick(rec, t, tick)
            if k == steps:
                break
            start = time.perf_counter()
            self.plant.step(self.command)
            rec.step_seconds.append(time.perf_counter() - start)
        return rec

    def _record_step(self, rec: LoopRecord, t: float, meas, detection, upper: np.ndarray) -> None:
        rec.time.append(t)
        rec.state.append(meas.state)
        rec.true_state.append(self.plant.state.copy())
        rec.lengths.append(meas.lengths)
        rec.applied.append(self.plant.applied_tensions.copy())
        rec.wrapped.append(self.plant.memory.side != 0)
        rec.upper.append(upper)
        rec.in_collision.append(detection.in_collision)
        rec.collision_cable.append(detection.cable)
        rec.collision_kind.append(detection.kind)
        rec.obstacle_force.append(self.plant.obstacle_force())  # (wrap_snapshot's force, without the snapshot)

    @staticmethod
    def _record_tick(rec: LoopRecord, t: float, tick) -> None:
        out = tick.step.output
        rec.tick_time.append(t)
        rec.command.append(tick.tensions)
        rec.wrench.append(out.wrench)
        rec.reference.append(tick.step.y_d)
        rec.error.append(out.error)
        rec.lyapunov.append(out.lyapunov)
        rec.lyapunov_rate.append(out.lyapunov_rate)
        rec.lyapunov_bound.append(out.lyapunov_bound)
        rec.slack.append(out.slack)
        rec.proposal.append(out.tensions_proposal)
        rec.qp_status.append(out.qp_status)
