"""The in-process realtime-like loop with a controller stall, shared by tests/test_reference_clock.py
and tests/test_control_pid_stall.py.

The plant (PlantSimulator, at the scenario's plant rate) runs behind the plant's safety layer
(SafetyLayer, default SafetyConfig: watchdog 0.1 s -> SAFE_HOLD); the controller and allocator
tick at the control rate on a ReferenceClock advanced by the stamp difference since the last tick
and paused on the previous tick's position error (as the controller node does); no tick is made
for t in `stall` [s] (a stalled controller process). The caller builds the controller, the
allocator and the clock, and records what it needs per tick through `on_tick`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import Controller, TickResult, control_tick
from cdpr_control.reference_clock import ClockedPath, ReferenceClock
from cdpr_control.trajectory import Trajectory
from cdpr_model.scenario import Scenario
from cdpr_model.timebase import seconds_to_ns
from cdpr_sim.safety import SAFE_HOLD, SafetyConfig, SafetyLayer
from cdpr_sim.simulator import PlantSimulator

LIMIT = 0.008  # m, the controller node's default progress_error_limit


def stalled_loop(
    scenario: Scenario,
    controller: Controller,
    allocator: TensionAllocator,
    clock: ReferenceClock,
    duration: float,
    stall: tuple[float, float],
    on_tick: Callable[[float, TickResult, bool], None],
    limit: float = LIMIT,
) -> bool:
    """Run the loop for `duration` [s] of plant time; after each control tick call
    on_tick(t [s], tick, paused: whether the clock paused at this tick). Returns whether the
    plant's safe hold engaged at any step."""
    robot = scenario.robot
    plant = PlantSimulator(scenario)
    path = ClockedPath(Trajectory.from_scenario(scenario), clock)
    safety = SafetyLayer(robot, SafetyConfig(), plant.hold_tensions())
    period = seconds_to_ns(scenario.plant_period)
    error, last_tick = 0.0, None
    safe_hold = False
    for k in range(int(round(duration / scenario.plant_period))):
        stamp, t = k * period, k * scenario.plant_period
        state = plant.measure().state
        if k % scenario.control_decimation == 0 and not stall[0] <= t < stall[1]:
            paused = last_tick is not None and clock.advance((stamp - last_tick) * 1e-9, error, limit)
            last_tick = stamp
            tick = control_tick(
                controller, allocator, robot, path, max(0.0, clock.time), state, robot.tension_min, robot.tension_max
            )
            error = float(np.linalg.norm(tick.step.output.error[0:3]))
            safety.submit(tick.tensions, stamp)
            on_tick(t, tick, paused)
        plant.step(safety.update(stamp, state, period))
        safe_hold |= safety.state == SAFE_HOLD
    return safe_hold
