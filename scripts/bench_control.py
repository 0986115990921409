#!/usr/bin/env python3
"""control_tick_s: one control tick in-process (model terms + controller QP + allocator QP), per controller.

States, bounds (with cable 2's reduced upper bound after the arm is detected) and tick times come
from a cdpr_bringup.evaluation.closed_loop.ClosedLoop run of the scenario with that controller (management
on). The ticks are then replayed in order through cdpr_control.controllers.control_tick with a
fresh controller and allocator per pass (the controllers keep state between ticks), timed with
time.perf_counter (wall) and time.thread_time (CPU of this thread: a wall outlier without a CPU
outlier is preemption by another process, not our code). The first pass is checked to reproduce
the run's tensions exactly. A second, separate pass times the parts: model terms (trajectory.sample +
controllers.control_inputs: straight-cable W + output_dynamics), controller.compute, allocator.allocate,
and the proxsuite init+solve times both report (the rest of compute/allocate is Python set-up and
cdpr_model.qp's polish).

Target: p99 <= 0.5 ms (wall). Usage:
  scripts/bench_control.py [--repeat N] [--scenario reference] [--no-polish] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import Goal, figure, load_average, print_table, reference_ticks, stats, this_command, write_raw

from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import (
    CONTROLLER_NAMES,
    control_inputs,
    control_tick,
    load_control_config,
    make_controller,
)
from cdpr_control.trajectory import Trajectory

TICK_GOAL = Goal("p99 <= 0.5 ms", "p99", "<=", 0.5e-3)  # control tick [s]


def control_config(polish: bool):
    config = load_control_config()
    if not polish:
        qp = replace(config.qp, polish=False)
        config = replace(config, qp=qp, allocator=replace(config.allocator, qp=qp))
    return config


def bench_controller(name: str, scenario_name: str, repeat: int, polish: bool) -> dict:
    scenario, rec, ticks = reference_ticks(name, scenario_name)
    robot = scenario.robot
    traj = Trajectory.from_scenario(scenario)
    config = control_config(polish)
    wall, cpu = [], []
    replay_equal = None
    for p in range(repeat):
        controller, allocator = (
            make_controller(name, robot, config),
            TensionAllocator.for_robot(robot, config.allocator),
        )
        out = []
        for t, x, lo, up in zip(ticks.times, ticks.states, ticks.lower, ticks.upper):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            tick = control_tick(controller, allocator, robot, traj, float(t), x, lo, up)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            if p == 0:
                out.append(tick.tensions)
        if p == 0:
            replay_equal = bool(np.array_equal(np.stack(out), ticks.tensions))
    # parts (separate pass so that the tick timing above carries no extra timer calls)
    parts = {
        k: []
        for k in (
            "model_terms",
            "controller_compute",
            "allocator_allocate",
            "controller_qp_solver",
            "allocator_qp_solver",
        )
    }
    controller, allocator = make_controller(name, robot, config), TensionAllocator.for_robot(robot, config.allocator)
    for t, x, lo, up in zip(ticks.times, ticks.states, ticks.lower, ticks.upper):
        t0 = time.perf_counter()
        inputs = control_inputs(robot, float(t), x, lo, up, traj.sample(float(t)))
        t1 = time.perf_counter()
        output = controller.compute(inputs)
        t2 = time.perf_counter()
        alloc = allocator.allocate(inputs.W, output.wrench, lo, up)
        t3 = time.perf_counter()
        parts["model_terms"].append(t1 - t0)
        parts["controller_compute"].append(t2 - t1)
        parts["allocator_allocate"].append(t3 - t2)
        parts["controller_qp_solver"].append(output.solve_time)
        parts["allocator_qp_solver"].append(alloc.solve_time)
    reduced = int(np.count_nonzero(ticks.upper[:, 1] < robot.tension_max[1] - 1e-9))
    return {
        "wall": np.asarray(wall),
        "cpu": np.asarray(cpu),
        "parts": {k: stats(v) for k, v in parts.items()},
        "inline": np.asarray(rec.tick_seconds),
        "replay_equal": replay_equal,
        "ticks": len(ticks.times),
        "reduced_ticks": reduced,
    }


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="passes over the recorded ticks")
    parser.add_argument("--scenario", default="reference")
    parser.add_argument(
        "--no-polish",
        action="store_true",
        help="disable cdpr_model.qp's deterministic polish in the replay (shows its cost; not for runs)",
    )
    parser.add_argument("--json", default=None, help="raw output file (default bench/raw/control.json)")
    args = parser.parse_args(argv)
    command = this_command(argv)
    print(
        f"control tick, scenario '{args.scenario}', {args.repeat} passes, polish {'off' if args.no_polish else 'on'}; "
        f"load average {load_average()}"
    )
    rows = []
    for name in CONTROLLER_NAMES:
        load = load_average()
        r = bench_controller(name, args.scenario, args.repeat, not args.no_polish)
        per_pass = r["wall"].reshape(args.repeat, -1)
        pass_p99 = [float(np.percentile(x, 99)) for x in per_pass]
        rows.append(
            figure(
                "control_tick_s",
                name + ("" if not args.no_polish else " (polish off)"),
                "s",
                r["wall"],
                goal=TICK_GOAL,
                command=command,
                load=load,
                notes=(
                    f"{r['ticks']} ticks x {args.repeat} passes along the "
                    f"ClosedLoop run ({r['reduced_ticks']} ticks with "
                    f"cable 2's upper bound reduced); replay reproduces the run's tensions: {r['replay_equal']}; "
                    f"wall p99 per pass {', '.join(f'{v * 1e3:.2f}' for v in pass_p99)} ms"
                ),
                extra={
                    "cpu_time": stats(r["cpu"]),
                    "parts": r["parts"],
                    "inline_closed_loop": stats(r["inline"]),
                    "wall_p99_per_pass": pass_p99,
                    "replay_equal": r["replay_equal"],
                },
            )
        )
    print_table(rows)
    for row in rows:
        p = row["extra"]["parts"]
        print(
            f"    {row['variant']:<16} cpu p99 {row['extra']['cpu_time']['p99'] * 1e3:.3f} ms | parts (median ms): "
            + ", ".join(f"{k} {v['median'] * 1e3:.3f}" for k, v in p.items())
        )
    write_raw("control", {"figures": rows}, args.json)
    return rows


if __name__ == "__main__":
    main()
