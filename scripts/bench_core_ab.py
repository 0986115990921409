#!/usr/bin/env python3
"""Old/new comparison of the cores in one session: speed interleaved, values bit for bit.

Two git revisions' cores (ros2_ws/src of `git archive REV`, unpacked to a temporary directory and put
first on PYTHONPATH) run in alternating fresh processes (old, new, old, new, ...), so both see the
same machine load. Per slot: the ticks of a ClosedLoop reference run of each controller in
--controllers replayed through cdpr_control.controllers.control_tick (3 passes, CPU time of the
thread per tick); 1000 plant steps from deep copies of the wrapped (t = 4.70 s, cable 2 wrapped) and
the unwrapped (t = 2.00 s) snapshot; 2 ClosedLoop reference runs (RTF = 9.12 s / CPU time, best of 2).
Printed: the paired ratio new/old per figure (median and range over the rounds) with the load.

`--values` also compares every numeric LoopRecord series of ClosedLoop runs (reference, withdraw,
push x every controller) between the two revisions, byte for byte (tobytes: signed zeros and NaN
payloads count): the count of bit-identical series and the largest difference. `--rounds 0
--values`: the values only.

Usage (from the repository, after `. scripts/env.sh`):
  scripts/bench_core_ab.py [--old main] [--new HEAD] [--rounds 6] [--values]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

PACKAGES = ("cdpr_bringup", "cdpr_collision", "cdpr_common", "cdpr_control", "cdpr_model", "cdpr_sim")
ROOT = Path(__file__).resolve().parents[1]
TICK_CONTROLLERS = ("res_iss_clf_qp", "res_iss_clf_qp_do", "clf_qp_matched", "pid")


def slot(label: str) -> dict:
    """One measurement slot in this process (the cores first on sys.path)."""
    import copy
    import time

    from cdpr_bringup.evaluation.closed_loop import ClosedLoop
    from cdpr_control import controllers as c
    from cdpr_control.allocator import TensionAllocator
    from cdpr_control.trajectory import Trajectory
    from cdpr_model.scenario import load_scenario

    sc = load_scenario("reference")
    robot, config, traj = sc.robot, c.load_control_config(), Trajectory.from_scenario(sc)
    out: dict = {"label": label}
    for name in TICK_CONTROLLERS:
        rec = ClosedLoop(sc, name).run()
        states = np.asarray(rec.state)[:: sc.control_decimation]
        upper = np.asarray(rec.upper)[:: sc.control_decimation]
        cpu = []
        for _ in range(3):
            ctl, alloc = c.make_controller(name, robot, config), TensionAllocator(config.allocator)
            for t, x, up in zip(rec.tick_time, states, upper):
                start = time.thread_time()
                c.control_tick(ctl, alloc, robot, traj, float(t), x, robot.tension_min, up)
                cpu.append(time.thread_time() - start)
        out[f"tick {name} median"] = float(np.median(cpu))
        out[f"tick {name} p99"] = float(np.percentile(cpu, 99))
    for key, steps, wrapped in (
        ("plant step wrapped median", 470, True),
        ("plant step not wrapped median", 200, False),
    ):
        loop = ClosedLoop(sc)
        loop.run(steps=steps)
        if bool(loop.plant.memory.side.any()) != wrapped:
            raise RuntimeError(f"{key}: the snapshot's wrap state is not as expected")
        plants, command, cpu = [copy.deepcopy(loop.plant) for _ in range(1000)], loop.command.copy(), []
        for plant in plants:
            start = time.thread_time()
            plant.step(command)
            cpu.append(time.thread_time() - start)
        out[key] = float(np.median(cpu))
    rtf = []
    for _ in range(2):
        loop = ClosedLoop(sc)
        start = time.thread_time()
        loop.run()
        rtf.append(sc.duration / (time.thread_time() - start))
    out["in-process RTF (CPU)"] = max(rtf)
    return out


def series() -> dict[str, np.ndarray]:
    """Every numeric LoopRecord series of reference/withdraw/push x every controller."""
    from cdpr_bringup.evaluation.closed_loop import ClosedLoop
    from cdpr_control.controllers import CONTROLLER_NAMES
    from cdpr_model.scenario import load_scenario

    out = {}
    for scenario in ("reference", "withdraw", "push"):
        sc = load_scenario(scenario)
        for name in CONTROLLER_NAMES:
            for key, value in ClosedLoop(sc, name).run().arrays().items():
                if key in ("tick_seconds", "step_seconds"):
                    continue
                with contextlib.suppress(TypeError, ValueError):  # non-numeric fields are left out
                    out[f"{scenario}/{name}/{key}"] = np.asarray(value, dtype=float)
    return out


def unpack(rev: str, into: Path) -> str:
    """`git archive rev ros2_ws/src` unpacked into `into`; returns the PYTHONPATH prefix of its cores."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "ros2_ws/src"], check=True, capture_output=True)
    path = into / "archive.tar"
    path.write_bytes(archive.stdout)
    with tarfile.open(path) as tar:
        tar.extractall(into, filter="data")
    return os.pathsep.join(str(into / "ros2_ws/src" / p) for p in PACKAGES)


def child(prefix: str, *args: str) -> str:
    env = dict(os.environ, PYTHONPATH=prefix + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, __file__, *args], env=env, check=True, capture_output=True, text=True).stdout


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", default="main", help="git revision of the old cores")
    parser.add_argument("--new", default="HEAD", help="git revision of the new cores")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--values", action="store_true", help="also compare every closed-loop series")
    parser.add_argument("--slot", default=None, help=argparse.SUPPRESS)  # internal: one measurement slot
    parser.add_argument("--series", default=None, help=argparse.SUPPRESS)  # internal: write series .npz
    args = parser.parse_args(argv)
    if args.slot:
        print(json.dumps(slot(args.slot)))
        return
    if args.series:
        np.savez(args.series, **series())
        return
    with tempfile.TemporaryDirectory() as tmp:
        prefixes = {}
        for label, rev in (("old", args.old), ("new", args.new)):
            (Path(tmp) / label).mkdir()
            prefixes[label] = unpack(rev, Path(tmp) / label)
        print(f"old = {args.old}, new = {args.new}, {args.rounds} rounds; load (1/5/15 min) at start {load()}")
        rows: dict[str, list[dict]] = {"old": [], "new": []}
        for r in range(args.rounds):
            for label in ("old", "new"):
                rows[label].append(json.loads(child(prefixes[label], "--slot", label)))
            print(f"  round {r + 1}: load {load()}", flush=True)
        print(f"load at end {load()}\n")
        if args.rounds:
            print("| figure | old (median over rounds) | new | paired ratio new/old, median (range) |")
            print("|---|---|---|---|")
        for key in (k for k in (rows["old"][0] if rows["old"] else {}) if k != "label"):
            a = np.array([row[key] for row in rows["old"]])
            b = np.array([row[key] for row in rows["new"]])
            ratio = b / a
            fmt = (lambda v: f"{v:.2f}") if "RTF" in key else (lambda v: f"{v * 1e6:.0f} µs")
            print(
                f"| {key} | {fmt(np.median(a))} | {fmt(np.median(b))} | "
                f"{np.median(ratio):.2f} ({ratio.min():.2f}–{ratio.max():.2f}) |"
            )
        if args.values:
            files = {label: Path(tmp) / f"{label}.npz" for label in ("old", "new")}
            for label, path in files.items():
                child(prefixes[label], "--series", str(path))
            old, new = np.load(files["old"]), np.load(files["new"])
            if set(old.files) != set(new.files):
                raise SystemExit(f"series differ in names: {sorted(set(old.files) ^ set(new.files))}")
            diffs = {
                k: float(np.nanmax(np.abs(old[k] - new[k]))) if old[k].shape == new[k].shape else np.inf
                for k in old.files
                if not (old[k].shape == new[k].shape and old[k].tobytes() == new[k].tobytes())
            }
            worst = max(diffs.items(), key=lambda kv: kv[1]) if diffs else ("-", 0.0)
            print(
                f"\nvalues: {len(old.files) - len(diffs)}/{len(old.files)} series bit-identical (tobytes); "
                f"largest difference {worst}"
            )


if __name__ == "__main__":
    main()
