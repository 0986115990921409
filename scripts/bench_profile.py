#!/usr/bin/env python3
"""Profiles behind the figures that miss their targets: what dominates (file:function, share of time).

In-process (pyinstrument, 100 µs sampling), each over the same work as its figure:
- control_tick: the reference run's ticks replayed through control_tick (res_iss_clf_qp), 5 passes.
- allocator_solve_box_qp: the reference run's allocation problems through cdpr_model.qp.solve_box_qp.
- plant_step: PlantSimulator.step from the wrapped snapshot (t = 4.70 s), 2000 steps.
- closed_loop: ClosedLoop(reference).run(), 2 runs.
Stack (py-spy record --nonblocking, 100 Hz, no idle samples, attached to each node process):
- lockstep: attached when the plant logs "all peers matched", for --lockstep-seconds s.
- realtime: attached --realtime-delay s after the plant starts, for --realtime-seconds s.
  busy = non-idle samples / (rate x duration) as a fraction of one core.

For each profile: the functions with the largest inclusive share (time with the function on the
stack) and self share (time in the function itself), as shares of the profiled work. Text outputs
go to bench/profiles/, the summary to bench/raw/profile.json.
Usage: scripts/bench_profile.py [--no-stack] [--json PATH]
"""

from __future__ import annotations

import argparse
import copy
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import ROOT, load_average, reference_ticks, write_raw

PROFILES = ROOT / "bench" / "profiles"
TOP = 15


def short_path(path: str) -> str:
    for marker in ("/ros2_ws/src/", "/ros2_ws/build/", "/site-packages/", "/scripts/", "/lib/python3.11/"):
        if marker in path:
            tail = path.split(marker, 1)[1]
            if marker.startswith("/ros2_ws/"):  # <pkg>/<pkg>/file.py -> <pkg>/file.py
                parts = tail.split("/")
                if len(parts) > 2 and parts[0] == parts[1]:
                    tail = "/".join(parts[1:])
            return tail
    return path


# ---- pyinstrument ---------------------------------------------------------------------------
def tree_shares(root, total: float) -> tuple[list, list]:
    inclusive: Counter = Counter()
    self_time: Counter = Counter()

    def walk(frame, ancestors: frozenset, parent_key: str) -> None:
        if frame.is_synthetic:  # pyinstrument's "[self]" / "[await]" leaves: time spent in the parent itself
            self_time[parent_key] += frame.time
            return
        key = f"{short_path(frame.file_path or '?')}:{frame.function}"
        if key not in ancestors:
            inclusive[key] += frame.time
        for c in frame.children:
            walk(c, ancestors | {key}, key)
        if not frame.children:
            self_time[key] += frame.time

    walk(root, frozenset(), "?")
    skip = lambda k: k.endswith(":<module>") or "bench_profile.py" in k  # noqa: E731
    inc = [(k, v / total) for k, v in inclusive.most_common() if not skip(k)][:TOP]
    slf = [(k, v / total) for k, v in self_time.most_common() if not skip(k)][:TOP]
    return inc, slf


def pyinstrument_profile(name: str, work) -> dict:
    from pyinstrument import Profiler

    profiler = Profiler(interval=0.0001)
    profiler.start()
    work()
    profiler.stop()
    session = profiler.last_session
    root = session.root_frame()
    total = root.time if root is not None else session.duration
    inc, slf = tree_shares(root, total)
    PROFILES.mkdir(parents=True, exist_ok=True)
    (PROFILES / f"{name}.txt").write_text(profiler.output_text(unicode=True, color=False, show_all=False))
    return {
        "tool": "pyinstrument",
        "duration_s": session.duration,
        "samples": session.sample_count,
        "inclusive": inc,
        "self": slf,
        "load_average": load_average(),
    }


def in_process_profiles() -> dict:
    from bench_plant import plant_at

    from cdpr_bringup.evaluation.closed_loop import ClosedLoop
    from cdpr_control.allocator import TensionAllocator
    from cdpr_control.controllers import control_tick, load_control_config, make_controller
    from cdpr_control.trajectory import Trajectory
    from cdpr_model.qp import solve_box_qp
    from cdpr_model.scenario import load_scenario

    scenario, _rec, ticks = reference_ticks("res_iss_clf_qp")
    robot = scenario.robot
    traj = Trajectory.from_scenario(scenario)
    config = load_control_config()

    pairs = [(make_controller("res_iss_clf_qp", robot, config), TensionAllocator(config.allocator)) for _ in range(5)]

    def ticks_work():
        for controller, allocator in pairs:
            for t, x, lo, up in zip(ticks.times, ticks.states, ticks.lower, ticks.upper):
                control_tick(controller, allocator, robot, traj, float(t), x, lo, up)

    eye, zero = np.eye(robot.cable_count), np.zeros(robot.cable_count)

    def alloc_work():
        for _ in range(5):
            for W, w, lo, up in zip(ticks.wrench_matrices, ticks.wrenches, ticks.lower, ticks.upper):
                solve_box_qp(eye, zero, lo, up, W, w, settings=config.allocator.qp)

    plant, cmd = plant_at("reference", 4.70)

    def plant_work():
        sim = copy.deepcopy(plant)
        for _ in range(2000):
            sim.step(cmd)  # the platform moves on under the held command; cable 2 stays wrapped for a while

    reference = load_scenario("reference")

    def loop_work():
        for _ in range(2):
            ClosedLoop(reference).run()

    out = {}
    for name, work in (
        ("control_tick", ticks_work),
        ("allocator_solve_box_qp", alloc_work),
        ("plant_step", plant_work),
        ("closed_loop", loop_work),
    ):
        out[name] = pyinstrument_profile(name, work)
        print_profile(name, out[name])
    return out


# ---- py-spy on the stack ------------------------------------------------------------------------
def parse_pyspy_raw(path: Path) -> tuple[int, Counter, Counter]:
    """(samples, inclusive counts, self counts) of py-spy's raw (collapsed) output."""
    inclusive: Counter = Counter()
    self_count: Counter = Counter()
    total = 0
    if not path.exists():
        return 0, inclusive, self_count
    for line in path.read_text(errors="replace").splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        n = int(count)
        total += n
        keys = []
        for frame in stack.split(";"):
            func, _, loc = frame.partition(" (")
            file = loc.rsplit(":", 1)[0] if loc else "?"
            keys.append(f"{short_path(file)}:{func}")
        for k in set(keys):
            inclusive[k] += n
        self_count[keys[-1]] += n
    return total, inclusive, self_count


def _wait_for(predicate, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return False


def stack_profile(mode: str, base: Path, seconds: int, delay: float, rate: int = 100) -> dict:
    import psutil
    from bench_stack import NODES, cdpr_run_command, log_times, private_domain

    private_domain()
    out = (base / f"profile_{mode}").resolve()
    proc = subprocess.Popen(
        cdpr_run_command(mode, out),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    spies = []
    result = {"tool": "py-spy", "mode": mode, "seconds": seconds, "rate_hz": rate, "nodes": {}}
    try:

        def node_pids():
            found = {}
            for p in psutil.process_iter(["cmdline"]):
                for arg in p.info.get("cmdline") or []:
                    if arg.startswith(str(out) + "/params/"):
                        found[Path(arg).stem] = p.pid
            return found

        pids: dict[str, int] = {}
        _wait_for(lambda: len(pids.update(node_pids()) or pids) >= len(NODES), 60)
        plant_log = out / "logs" / "plant.log"
        if mode == "lockstep":
            _wait_for(lambda: plant_log.exists() and bool(log_times(plant_log, "all peers matched")), 60)
        else:
            _wait_for(lambda: plant_log.exists() and bool(log_times(plant_log, "plant ready")), 60)
            time.sleep(delay)
        for name, pid in pids.items():
            raw = out / f"pyspy_{name}.txt"
            log = open(out / f"pyspy_{name}.log", "w")  # noqa: SIM115 (py-spy writes it while it runs)
            spies.append(
                (
                    name,
                    raw,
                    subprocess.Popen(
                        [
                            "py-spy",
                            "record",
                            "--pid",
                            str(pid),
                            "--rate",
                            str(rate),
                            "--duration",
                            str(int(seconds)),
                            "--nonblocking",
                            "--format",
                            "raw",
                            "--output",
                            str(raw),
                        ],
                        stdout=subprocess.DEVNULL,
                        stderr=log,
                    ),
                )
            )
        for _name, _raw, spy in spies:
            try:
                spy.wait(timeout=seconds + 30)
            except subprocess.TimeoutExpired:
                spy.kill()
                spy.wait()
        proc.wait(timeout=120)
    finally:
        for _name, _raw, spy in spies:
            if spy.poll() is None:
                spy.kill()
                spy.wait()
        if proc.poll() is None:
            os.killpg(proc.pid, 2)
            proc.wait(timeout=30)
    PROFILES.mkdir(parents=True, exist_ok=True)
    for name, raw, _spy in spies:
        total, inc, slf = parse_pyspy_raw(raw)
        if raw.exists():
            shutil.copy(raw, PROFILES / f"pyspy_{mode}_{name}.txt")
        busy = total / (rate * seconds)
        skip = lambda k: k.endswith(":<module>") or k.endswith(":_run_module_as_main") or k.endswith(":_run_code")  # noqa: E731
        result["nodes"][name] = {
            "samples": total,
            "busy_fraction_of_one_core": busy,
            "inclusive": [(k, v / total) for k, v in inc.most_common() if not skip(k)][:TOP] if total else [],
            "self": [(k, v / total) for k, v in slf.most_common()][:TOP] if total else [],
        }
    result["load_average"] = load_average()
    return result


def print_profile(name: str, prof: dict) -> None:
    print(f"  {name} ({prof['tool']}, {prof.get('duration_s', 0):.2f} s):")
    print("    inclusive: " + "; ".join(f"{k} {v * 100:.0f}%" for k, v in prof["inclusive"][:8]))
    print("    self:      " + "; ".join(f"{k} {v * 100:.0f}%" for k, v in prof["self"][:8]))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-stack", action="store_true", help="skip the py-spy profiles of the node processes")
    parser.add_argument("--lockstep-seconds", type=int, default=3)
    parser.add_argument("--realtime-seconds", type=int, default=4)
    parser.add_argument("--realtime-delay", type=float, default=4.0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    print(f"profiles; load average {load_average()}")
    result = {"in_process": in_process_profiles(), "stack": {}}
    if not args.no_stack and shutil.which("py-spy"):
        base = Path(tempfile.mkdtemp(prefix="cdpr_bench_profile_"))
        try:
            for mode, seconds, delay in (
                ("lockstep", args.lockstep_seconds, 0.0),
                ("realtime", args.realtime_seconds, args.realtime_delay),
            ):
                prof = stack_profile(mode, base, seconds, delay)
                result["stack"][mode] = prof
                for node, p in prof["nodes"].items():
                    print(
                        f"  {mode} {node}: busy {p['busy_fraction_of_one_core']:.2f} core; self: "
                        + "; ".join(f"{k} {v * 100:.0f}%" for k, v in p["self"][:5])
                    )
        finally:
            shutil.rmtree(base, ignore_errors=True)
    write_raw("profile", result, args.json)
    return result


if __name__ == "__main__":
    main()
