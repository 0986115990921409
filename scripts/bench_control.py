#!/usr/bin/env python3
"""Timing of one control tick in-process (model terms + controller QP + allocator QP), per controller.

Runs the obstacle-free reference in a local closed loop (RK4 plant at 100 Hz, straight cables,
controller + allocator at 50 Hz through cdpr_control.controllers.control_tick) and times every
tick with time.perf_counter. Prints median / p99 of the whole tick and of its parts; the bar is
median <= 0.3 ms and p99 <= 0.5 ms. Usage: scripts/bench_control.py [--repeat N] [--scenario free]
"""
from __future__ import annotations

import argparse
import gc
import os
import time
from dataclasses import replace

import numpy as np

from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import CONTROLLER_NAMES, control_tick, load_control_config, make_controller
from cdpr_control.trajectory import Trajectory
from cdpr_model.dynamics import output_dynamics, state_derivative
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.scenario import load_scenario

BAR_MEDIAN_MS, BAR_P99_MS = 0.3, 0.5


def closed_loop_ticks(name: str, scenario_name: str, polish: bool = True):
    """States seen by the controller at every tick of a closed-loop run (and the config used)."""
    scenario = load_scenario(scenario_name)
    robot = scenario.robot
    config = load_control_config()
    if not polish:
        qp = replace(config.qp, polish=False)
        config = replace(config, qp=qp, allocator=replace(config.allocator, qp=qp))
    controller, allocator = make_controller(name, robot, config), TensionAllocator(config.allocator)
    traj = Trajectory.from_scenario(scenario)
    x = np.concatenate((scenario.start_position, scenario.start_orientation, np.zeros(6)))
    h = scenario.plant_period
    lower, upper = robot.tension_min, robot.tension_max
    inputs, tensions = [], None

    def f(state, tau):
        W = straight_wrench_matrix(robot.exit_points, robot.anchors, state[0:3], state[3:6])
        return state_derivative(robot, state, W @ tau)

    for k in range(scenario.step_count):
        if k % scenario.control_decimation == 0:
            inputs.append((k * h, x.copy()))
            tensions = control_tick(controller, allocator, robot, traj, k * h, x, lower, upper).tensions
        k1 = f(x, tensions)
        k2 = f(x + 0.5 * h * k1, tensions)
        k3 = f(x + 0.5 * h * k2, tensions)
        k4 = f(x + h * k3, tensions)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return scenario, config, inputs


def bench(name: str, scenario_name: str, repeat: int, polish: bool = True) -> dict[str, np.ndarray]:
    scenario, config, inputs = closed_loop_ticks(name, scenario_name, polish)
    robot = scenario.robot
    traj = Trajectory.from_scenario(scenario)
    lower, upper = robot.tension_min, robot.tension_max
    times: dict[str, list[float]] = {"tick": [], "model": [], "controller_qp": [], "allocator_qp": []}
    gc.disable()
    try:
        for _ in range(repeat):
            controller, allocator = make_controller(name, robot, config), TensionAllocator(config.allocator)
            for t, x in inputs:
                start = time.perf_counter()
                tick = control_tick(controller, allocator, robot, traj, t, x, lower, upper)
                times["tick"].append(time.perf_counter() - start)
                start = time.perf_counter()
                W = straight_wrench_matrix(robot.exit_points, robot.anchors, x[0:3], x[3:6])
                output_dynamics(robot, x, W)
                traj.sample(t)
                times["model"].append(time.perf_counter() - start)
                times["controller_qp"].append(tick.step.output.solve_time)
                times["allocator_qp"].append(tick.allocation.solve_time)
    finally:
        gc.enable()
    return {k: np.asarray(v) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="passes over the recorded ticks")
    parser.add_argument("--scenario", default="free")
    parser.add_argument("--no-polish", action="store_true",
                        help="disable cdpr_model.qp's deterministic polish (shows its cost; not for runs)")
    args = parser.parse_args()
    print(f"control tick timing, scenario '{args.scenario}', {args.repeat} passes, polish {'off' if args.no_polish else 'on'} "
          f"(bar: median <= {BAR_MEDIAN_MS} ms, p99 <= {BAR_P99_MS} ms); load average {os.getloadavg()[0]:.2f}")
    print(f"{'controller':>15} {'ticks':>6} {'median ms':>10} {'p99 ms':>8}  {'model':>7} {'ctl QP':>7} {'alloc QP':>8}  bar")
    for name in CONTROLLER_NAMES:
        t = bench(name, args.scenario, args.repeat, polish=not args.no_polish)
        med, p99 = (float(np.percentile(t["tick"], q)) * 1e3 for q in (50, 99))
        parts = [float(np.median(t[k])) * 1e3 for k in ("model", "controller_qp", "allocator_qp")]
        ok = "ok" if med <= BAR_MEDIAN_MS and p99 <= BAR_P99_MS else "MISSED"
        print(f"{name:>15} {t['tick'].size:6d} {med:10.3f} {p99:8.3f}  {parts[0]:7.3f} {parts[1]:7.3f} {parts[2]:8.3f}  {ok}")
    print("(parts are medians in ms; QP times are proxsuite init+solve as reported by cdpr_model.qp, polish excluded)")


if __name__ == "__main__":
    main()
