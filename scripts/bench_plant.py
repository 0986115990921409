#!/usr/bin/env python3
"""plant_step_s and rtf_inprocess: one 10 ms plant step with and without wrapping, and the real-time
factor of the in-process closed loop on the reference scenario.

plant_step_s (cdpr_sim.simulator.PlantSimulator.step, default PlantConfig: 1 RK4 substep):
- wrapped: the reference ClosedLoop run to t = 4.70 s (cable 2 wrapped on the arm since 4.57 s,
  checked), then the plant is deep-copied (untimed) and one step with the held command is timed,
  repeated --steps times from the same state.
- not_wrapped: the same at t = 2.00 s of the reference run (obstacle present, no cable touching).
- no_obstacle: the same at t = 4.70 s of the 'free' scenario (no wrap test at all).
- along_run_wrapped / along_run_not_wrapped: every step of a full reference ClosedLoop run (as
  timed by ClosedLoop itself), split by the ground-truth wrap flag of the step's start.
rtf_inprocess: 9.12 s / wall time of ClosedLoop(reference).run() (construction excluded, reported
separately), --runs runs (min/median/max); breakdown of one run's wall time into plant steps,
control ticks and the rest (measurement, detector, manager, records).

Targets: plant step median <= 100 µs; rtf_inprocess >= 20.

--old REV: A/B instead. The cores of git revision REV (`git archive`, first on PYTHONPATH) and those of
--new (default: the work tree) time the same snapshots in alternating fresh processes (old, new,
new, old, ... for --rounds rounds): the median CPU time (thread) of --steps deep-copied steps per
snapshot and the median wall time of the steps of one reference run, wrapped and not; printed as
old / new medians over the rounds and the paired ratio new/old (median and range).

Usage: scripts/bench_plant.py [--steps N] [--runs N] [--json PATH]
       scripts/bench_plant.py --old REV [--new REV] [--rounds N] [--steps N]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import Goal, figure, load_average, print_table, stats, this_command, write_raw

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_model.scenario import load_scenario

STEP_GOAL = Goal("median <= 100 µs", "median", "<=", 100e-6)  # plant step [s]
RTF_GOAL = Goal(">= 20", "median", ">=", 20.0)  # in-process real-time factor


def plant_at(scenario_name: str, t: float):
    """(plant, held command) of the scenario's ClosedLoop run at time t."""
    scenario = load_scenario(scenario_name)
    loop = ClosedLoop(scenario)
    loop.run(steps=int(round(t / scenario.plant_period)))
    return loop.plant, loop.command.copy()


def time_steps(plant, command, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    wall, cpu = np.empty(repeat), np.empty(repeat)
    for i in range(repeat):
        sim = copy.deepcopy(plant)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        sim.step(command)
        wall[i] = time.perf_counter() - t0
        cpu[i] = time.thread_time() - c0
    return wall, cpu


AB_SNAPSHOTS = {"wrapped": ("reference", 4.70), "not_wrapped": ("reference", 2.00), "no_obstacle": ("free", 4.70)}
PACKAGES = ("cdpr_bringup", "cdpr_collision", "cdpr_common", "cdpr_control", "cdpr_model", "cdpr_sim")
ROOT = Path(__file__).resolve().parents[1]


def ab_slot(steps: int) -> dict[str, float]:
    """One A/B slot in this process: median CPU time [s] of `steps` steps per snapshot, median
    wall time [s] of the steps of one reference ClosedLoop run, wrapped and not."""
    out = {}
    for label, (scen, t) in AB_SNAPSHOTS.items():
        plant, cmd = plant_at(scen, t)
        out[f"{label} (CPU)"] = float(np.median(time_steps(plant, cmd, steps)[1]))
    rec = ClosedLoop(load_scenario("reference")).run()
    step_s = np.asarray(rec.step_seconds)
    wrapped = np.asarray(rec.wrapped)[: step_s.size].any(axis=1)
    out["along_run_wrapped (wall)"] = float(np.median(step_s[wrapped]))
    out["along_run_not_wrapped (wall)"] = float(np.median(step_s[~wrapped]))
    return out


def ab(old: str, new: str | None, rounds: int, steps: int) -> None:
    """Old/new interleaved (see the module docstring)."""
    with tempfile.TemporaryDirectory() as tmp:
        prefixes = {}
        for label, rev in (("old", old), ("new", new)):
            if rev is None:  # the work tree
                prefixes[label] = os.pathsep.join(str(ROOT / "ros2_ws/src" / p) for p in PACKAGES)
                continue
            into = Path(tmp) / label
            into.mkdir()
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", rev, "ros2_ws/src"], check=True, capture_output=True
            )
            (into / "a.tar").write_bytes(archive.stdout)
            with tarfile.open(into / "a.tar") as tar:
                tar.extractall(into, filter="data")
            prefixes[label] = os.pathsep.join(str(into / "ros2_ws/src" / p) for p in PACKAGES)
        print(f"A/B old = {old}, new = {new or 'work tree'}, {rounds} rounds, load {load_average()}")
        rows: dict[str, list[dict[str, float]]] = {"old": [], "new": []}
        for r in range(rounds):
            for label in ("old", "new") if r % 2 == 0 else ("new", "old"):
                env = dict(os.environ, PYTHONPATH=prefixes[label] + os.pathsep + os.environ.get("PYTHONPATH", ""))
                cmd = [sys.executable, __file__, "--slot", "--steps", str(steps)]
                done = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
                rows[label].append(json.loads(done.stdout.splitlines()[-1]))
            print(f"  round {r + 1}: load {load_average()}", flush=True)
        print("| plant step | old (median over rounds) | new | paired ratio new/old, median (range) |")
        print("|---|---|---|---|")
        for key in rows["old"][0]:
            a = np.array([row[key] for row in rows["old"]])
            b = np.array([row[key] for row in rows["new"]])
            q = b / a
            print(
                f"| {key} | {np.median(a) * 1e6:.1f} µs | {np.median(b) * 1e6:.1f} µs | "
                f"{np.median(q):.3f} ({q.min():.3f}–{q.max():.3f}) |"
            )


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per snapshot")
    parser.add_argument("--runs", type=int, default=5, help="closed-loop runs for rtf_inprocess")
    parser.add_argument("--json", default=None, help="raw output file (default bench/raw/plant.json)")
    parser.add_argument("--old", default=None, help="A/B: git revision of the old cores")
    parser.add_argument("--new", default=None, help="A/B: git revision of the new cores (default: the work tree)")
    parser.add_argument("--rounds", type=int, default=6, help="A/B rounds")
    parser.add_argument("--slot", action="store_true", help=argparse.SUPPRESS)  # internal: one A/B slot
    args = parser.parse_args(argv)
    if args.slot:
        print(json.dumps(ab_slot(args.steps)))
        return []
    if args.old:
        ab(args.old, args.new, args.rounds, args.steps)
        return []
    command = this_command(argv)
    rows = []
    print(f"plant step and in-process RTF; load average {load_average()}")
    snapshots = {
        "wrapped (reference, t=4.70 s, cable 2 wrapped)": ("reference", 4.70, True),
        "not_wrapped (reference, t=2.00 s)": ("reference", 2.00, False),
        "no_obstacle (free, t=4.70 s)": ("free", 4.70, False),
    }
    for label, (scen, t, expect_wrap) in snapshots.items():
        load = load_average()
        plant, cmd = plant_at(scen, t)
        wrapped = [int(i) + 1 for i in np.flatnonzero(plant.memory.side)]
        if expect_wrap and 2 not in wrapped:
            raise RuntimeError(f"{label}: cable 2 is not wrapped at t = {t} s (wrapped: {wrapped})")
        wall, cpu = time_steps(plant, cmd, args.steps)
        rows.append(
            figure(
                "plant_step_s",
                label,
                "s",
                wall,
                goal=STEP_GOAL,
                command=command,
                load=load,
                notes=f"wrapped cables at the snapshot: {wrapped or 'none'}",
                extra={"cpu_time": stats(cpu)},
            )
        )
    # along a full run, and rtf
    scenario = load_scenario("reference")
    walls, builds, breakdown, along = [], [], None, None
    load = load_average()
    for r in range(args.runs):
        t0 = time.perf_counter()
        loop = ClosedLoop(scenario)
        t1 = time.perf_counter()
        rec = loop.run()
        t2 = time.perf_counter()
        builds.append(t1 - t0)
        walls.append(t2 - t1)
        if r == 0:
            step_s = np.asarray(rec.step_seconds)
            wrapped = np.asarray(rec.wrapped)[: step_s.size].any(axis=1)
            along = (step_s[wrapped], step_s[~wrapped])
            breakdown = {
                "wall_s": t2 - t1,
                "plant_steps_s": float(step_s.sum()),
                "control_ticks_s": float(np.sum(rec.tick_seconds)),
                "rest_s": float((t2 - t1) - step_s.sum() - np.sum(rec.tick_seconds)),
            }
    for label, x in (
        ("along_run_wrapped (reference ClosedLoop)", along[0]),
        ("along_run_not_wrapped (reference ClosedLoop)", along[1]),
    ):
        rows.append(
            figure(
                "plant_step_s",
                label,
                "s",
                x,
                goal=STEP_GOAL,
                command=command,
                load=load,
                notes="steps timed by ClosedLoop.run itself (first run)",
            )
        )
    rtf = scenario.duration / np.asarray(walls)
    b = breakdown
    rows.append(
        figure(
            "rtf_inprocess",
            "reference, res_iss_clf_qp",
            "x",
            rtf,
            goal=RTF_GOAL,
            command=command,
            load=load,
            notes=(
                f"{args.runs} runs of ClosedLoop(reference).run(); construction "
                f"{np.median(builds) * 1e3:.0f} ms (not counted); first run {b['wall_s']:.3f} s = plant steps "
                f"{b['plant_steps_s']:.3f} s + control ticks {b['control_ticks_s']:.3f} s + rest (measure, "
                f"detector, tension manager, records) {b['rest_s']:.3f} s"
            ),
            extra={"wall_s": stats(walls), "breakdown_first_run": breakdown},
        )
    )
    print_table(rows)
    print(
        f"    in-process run breakdown: wall {b['wall_s']:.3f} s = plant steps {b['plant_steps_s']:.3f} s "
        f"+ control ticks {b['control_ticks_s']:.3f} s + rest (measure, detector, manager, records) {b['rest_s']:.3f} s"
    )
    write_raw("plant", {"figures": rows}, args.json)
    return rows


if __name__ == "__main__":
    main()
