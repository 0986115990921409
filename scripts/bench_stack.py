#!/usr/bin/env python3
"""Whole-stack figures with every node as its own process (`python -m cdpr_bringup run reference`):
rtf_lockstep, loop_latency_s, timer_jitter_s, rss_bytes and cpu_fraction per node.

All runs use a private ROS domain (bench_common.reserve_domain: an id in 120..200 held with a lock
file), checked to hold no other nodes before the first run, in the DDS configuration `cdpr run` gives
its nodes (cdpr_common.isolation.run_environment: the bundled loopback profile, UDP on 127.0.0.1),
so the yardsticks measured here and by bench_hop.py (which reserves its domain with private_domain)
use the stack's transports; every process started here ends with its run (the orchestrator stops
its nodes; leftovers are killed by pid).

rtf_lockstep: `python -m cdpr_bringup run reference --mode lockstep --out DIR --quiet`, --lockstep
runs. Stepping phase = from the plant's log line "all peers matched" to "run complete" (ROS log
stamps, wall clock): rtf = 9.12 s of sim time / that wall time. The whole command's wall time
(start-up, discovery, shutdown, metrics) is reported too.

Realtime (`--mode realtime`, --realtime runs), from the bag (the recorder logs receive time in
realtime; the plant stamps state with the wall clock when it publishes; every command carries the
stamp of the state it was computed from):
- loop_latency_s: receive time of tension_cmd with stamp s - s, i.e. from the plant publishing
  state s to tension_cmd(s) reaching a subscriber (the recorder stands in for the plant: both
  subscribe the same topic on the same host, so the recorder's receive time approximates the
  plant's). Split into state transport (recv(state s) - s), controller (recv(wrench_cmd s) -
  recv(state s): state callback, event-driven tick on every control-tick state, publish) and allocator
  (recv(tension_cmd s) - recv(wrench_cmd s)).
  The plant also measures the loop latency itself (tension_cmd callback time - the stamp of its
  state, on its own clock, every command of the run; its end-of-run log line): that row is the
  latency as the consumer of the commands sees it; its p99 is the largest per-run p99.
- timer_jitter_s: lateness of the plant's 100 Hz timer, the time step k starts minus its grid
  instant t_0 + k x 10 ms (the plant's own measurement, its end-of-run log line; the state stamps
  are the grid instants, so their period error is 0 by construction).
- rss_bytes / cpu_fraction: psutil on the node processes started by that run (found by the
  params-file path inside the run directory on their command lines), sampled every 0.1 s; RSS is
  the peak over the run, cpu_fraction = CPU seconds (user + system) / wall seconds over the
  plant's active period (first to last state stamp), as a fraction of one core.

Composed variants (--compose, default none,control,control_plant,all): the same runs with `cdpr run
--compose control|control_plant|all` (the control nodes, the plant too, every node, in one node
container process), interleaved round by round with the separate-process runs (none, control,
control_plant, all, none, control, ...), so that
their ratios come from one session. The rows without a prefix are the separate-process runs (as
before); the composed ones are prefixed "--compose X:". For composed runs the container is one
process: its CPU is reported as such, and "CPU per node" = container CPU / nodes in it (stated so).

Contract floor (lockstep_tick_s rows, with --lockstep): per round, before its runs, the in-process
closed loop's wall time per control tick (ClosedLoop(reference).run()) and the bare raw hop medians
(bench_hop.measure, two processes and one process, --floor-hops round trips each) are measured; per
layout, floor = the chain's sequential hops per control tick (CHAIN_HOPS: 5, between processes or
inside the container) x the hop median + the in-process tick. The lockstep tick (stepping wall /
456 control ticks) - floor is the stack's own overhead; the goal's budget (lockstep RTF >= 0.5 x
in-process RTF) is 2 x the in-process tick.

Targets: rtf_lockstep >= 3; loop_latency_s p99 <= 2 ms; timer_jitter_s p99 <= 1 ms; RSS <= 150 MB.
Usage: scripts/bench_stack.py [--lockstep N] [--realtime N] [--compose none,control,all] [--out DIR] [--json PATH]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import (
    NS_PER_S,
    ROOT,
    Goal,
    figure,
    load_average,
    print_table,
    reserve_domain,
    stats,
    this_command,
    write_raw,
)

from cdpr_bringup.orchestration import orchestrate

NODES = tuple(name for name, _module in orchestrate.NODES)  # the reference run's nodes, in start order
COMPOSE_VARIANTS = tuple(orchestrate.COMPOSED)
# nodes of the container per --compose variant (orchestrate.COMPOSED, the nodes of the reference run)
CONTAINER_NODES = {
    variant: tuple(name for name in members if name in NODES)
    for variant, members in orchestrate.COMPOSED.items()
    if members
}
SCENARIO_DURATION = 9.12
PERIOD_NS = 10_000_000
STEADY_AFTER_NS = 1_000_000_000
RTF_LOCKSTEP_GOAL = Goal(">= 3", "median", ">=", 3.0)  # lockstep real-time factor
LATENCY_GOAL = Goal("p99 <= 2 ms", "p99", "<=", 2e-3)  # loop latency [s]
JITTER_GOAL = Goal("p99 <= 1 ms", "p99", "<=", 1e-3)  # timer |period error| [s]
RSS_GOAL = Goal("<= 150 MB", "max", "<=", 150e6)  # peak RSS per node [bytes]
CONTROL_TICKS = round(SCENARIO_DURATION * 50)  # control ticks of the reference run (50 Hz)
# The sequential topic hops of one lockstep control tick (design.md §3, §9): state -> detector,
# collision -> manager, tension_bounds -> controller, wrench_cmd -> allocator, tension_cmd -> plant;
# per --compose layout (hops between processes, hops inside one process).
CHAIN_HOPS = {"none": (5, 0), "control": (2, 3), "control_plant": (0, 5), "all": (0, 5)}
_LOG_STAMP = re.compile(r"^\[\w+\] \[(\d+)\.(\d+)\]")


# ---- domain ----------------------------------------------------------------------------------
def foreign_nodes(wait: float = 1.5) -> list[str]:
    """Node names visible in the current ROS domain (there should be none)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node(f"cdpr_bench_probe_{os.getpid()}", context=ctx)
    try:
        end = time.monotonic() + wait
        while time.monotonic() < end:
            time.sleep(0.1)
        return sorted(n for n in node.get_node_names() if not n.startswith("cdpr_bench_probe"))
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def private_domain() -> int:
    """Reserve a quiet private domain and export the DDS configuration of `cdpr run`'s nodes
    (cdpr_common.isolation.run_environment: the bundled loopback profile unless the caller set a
    profile of its own), so that this process's yardsticks (bare hops, the echo floor, the contract
    floor's hops) and the runs it starts use the same transports as the stack."""
    from cdpr_common.isolation import release_ros_domain, run_environment

    caller = dict(os.environ)  # each try starts from the caller's environment (not from our profile)
    for _ in range(5):
        domain = reserve_domain()  # exports ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
        reserved = {k: os.environ[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
        os.environ.update(run_environment(domain, "localhost", base={**caller, **reserved}))
        others = foreign_nodes()
        if not others:
            return domain
        print(f"  domain {domain} holds foreign nodes {others}; trying another", file=sys.stderr)
        release_ros_domain()
    raise RuntimeError("no quiet private ROS domain found")


# ---- process sampling ----------------------------------------------------------------------------
class NodeSampler(threading.Thread):
    """Samples (wall time, cpu seconds, rss) of the run's node processes every `period` s."""

    def __init__(self, run_dir: Path, orchestrator_pid: int, period: float = 0.1, processes: int = len(NODES)) -> None:
        super().__init__(daemon=True)
        self.processes = processes  # node processes of the run (a node container counts once)
        self.run_dir = str(run_dir.resolve())
        self.orchestrator_pid = orchestrator_pid
        self.period = period
        self.samples: dict[str, list[tuple[float, float, int]]] = defaultdict(list)
        self.pids: dict[str, int] = {}
        self.stop_event = threading.Event()

    def _discover(self) -> dict[str, object]:
        import psutil

        procs = {}
        with contextlib.suppress(psutil.Error):
            procs["orchestrator"] = psutil.Process(self.orchestrator_pid)
        for p in psutil.process_iter(["cmdline"]):
            cmd = p.info.get("cmdline") or []
            if "cdpr_common.container" in cmd and "--name" in cmd:  # composed nodes: one process
                if any(a.startswith(self.run_dir + "/params/") for a in cmd):
                    procs[cmd[cmd.index("--name") + 1]] = p
                continue
            for arg in cmd:
                if arg.startswith(self.run_dir + "/params/") and arg.endswith(".yaml"):
                    procs[Path(arg).stem] = p
        return procs

    def run(self) -> None:
        import psutil

        procs: dict[str, psutil.Process] = {}
        while not self.stop_event.is_set():
            if len(procs) < self.processes + 1:
                procs.update({k: v for k, v in self._discover().items() if k not in procs})
            now = time.time()
            for name, p in list(procs.items()):
                try:
                    with p.oneshot():
                        c = p.cpu_times()
                        rss = p.memory_info().rss
                    self.samples[name].append((now, c.user + c.system, rss))
                    self.pids[name] = p.pid
                except psutil.Error:
                    pass
            self.stop_event.wait(self.period)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(timeout=5)

    def usage(self, start: float, end: float) -> dict[str, dict]:
        """Per process: peak RSS over the run, CPU fraction between wall times start and end."""
        out = {}
        for name, rows in self.samples.items():
            a = np.asarray(rows, dtype=float)
            inside = a[(a[:, 0] >= start) & (a[:, 0] <= end)]
            frac = None
            if inside.shape[0] >= 2 and inside[-1, 0] > inside[0, 0]:
                frac = float((inside[-1, 1] - inside[0, 1]) / (inside[-1, 0] - inside[0, 0]))
            out[name] = {
                "rss_peak_bytes": int(a[:, 2].max()),
                "rss_median_bytes": int(np.median(a[:, 2])),
                "cpu_fraction": frac,
                "samples": int(a.shape[0]),
            }
        return out


# ---- runs ------------------------------------------------------------------------------------
def cdpr_run_command(mode: str, out: Path, compose: str = "none") -> list[str]:
    cmd = [sys.executable, "-m", "cdpr_bringup", "run", "reference", "--mode", mode, "--out", str(out), "--quiet"]
    return cmd + (["--compose", compose] if compose != "none" else [])


def run_round(base: Path, mode: str, i: int, compose: str) -> tuple[Path, dict]:
    """Run `i` of `mode` with --compose `compose` in base/<mode>[_<compose>]_<i>: (its directory,
    run_stack's result); RuntimeError with the run's output when it failed."""
    out = base / (f"{mode}_{i}" if compose == "none" else f"{mode}_{compose}_{i}")
    r = run_stack(mode, out, compose=compose)
    if r["returncode"] != 0:
        raise RuntimeError(f"{mode} run {i} (--compose {compose}) failed ({r['returncode']}):\n{r['output']}")
    return out, r


def run_stack(mode: str, out: Path, profiler=None, compose: str = "none") -> dict:
    """One `cdpr run` (--compose `compose`); returns wall time, exit status and the sampler's data."""
    cmd = cdpr_run_command(mode, out, compose)
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    processes = len(NODES) - len(CONTAINER_NODES.get(compose, ())) + (compose in CONTAINER_NODES)
    sampler = NodeSampler(out, proc.pid, processes=processes)
    sampler.start()
    if profiler is not None:
        profiler.attach(out)
    try:
        output, _ = proc.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
        output, _ = proc.communicate(timeout=30)
    wall = time.time() - t0
    sampler.stop()
    _kill_leftovers(sampler)
    if profiler is not None:
        profiler.finish()
    return {
        "wall_s": wall,
        "start_wall": t0,
        "returncode": proc.returncode,
        "output": output.decode(errors="replace")[-2000:],
        "sampler": sampler,
    }


def _kill_leftovers(sampler: NodeSampler) -> None:
    """Processes of this run that outlived the orchestrator (none expected), killed by pid."""
    import psutil

    for name, pid in sampler.pids.items():
        try:
            p = psutil.Process(pid)
            if any(a.startswith(sampler.run_dir) for a in p.cmdline()):
                print(f"  warning: {name} (pid {pid}) outlived its run; killing it", file=sys.stderr)
                p.kill()
        except psutil.Error:
            pass


def log_times(log: Path, needle: str) -> list[float]:
    """Wall-clock stamps [s] of the ROS log lines of `log` containing needle."""
    out = []
    for line in log.read_text(errors="replace").splitlines():
        m = _LOG_STAMP.match(line)
        if m and needle in line:
            out.append(int(m.group(1)) + int(m.group(2)) / 10 ** len(m.group(2)))
    return out


_PLANT_LATENCY = re.compile(
    r"loop latency .* over (\d+) commands: median ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms"
)


_PLANT_LATENESS = re.compile(
    r"timer lateness .* over (\d+) periods: median ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; (\d+) missed"
)


def plant_log_summary(log: Path, pattern: re.Pattern[str]) -> dict | None:
    """The first line of the plant's log matching ``pattern`` (groups: samples, median, p99, max in
    ms; a fifth group: missed periods) as a summary [s], or None."""
    for line in log.read_text(errors="replace").splitlines():
        m = pattern.search(line)
        if m:
            summary = {
                "samples": int(m.group(1)),
                "median": float(m.group(2)) * 1e-3,
                "p99": float(m.group(3)) * 1e-3,
                "max": float(m.group(4)) * 1e-3,
            }
            if pattern.groups > 4:
                summary["missed_periods"] = int(m.group(5))
            return summary
    return None


def plant_timer_lateness(log: Path) -> dict | None:
    """The realtime sim plant's timer lateness (step k started - its grid instant t_0 + k period; its
    end-of-run log line) [s] and the periods it stepped unpublished after a late call, or None."""
    return plant_log_summary(log, _PLANT_LATENESS)


def pooled_summary(per_run: list[dict]) -> dict:
    """One figure summary of per-run summaries (samples, median, p99, max [s]): the samples summed,
    the median of the run medians, the largest run p99 and max (min, mean, p90 unknown)."""
    return {
        "n": sum(x["samples"] for x in per_run),
        "min": None,
        "median": float(np.median([x["median"] for x in per_run])),
        "mean": None,
        "p90": None,
        "p99": max(x["p99"] for x in per_run),
        "max": max(x["max"] for x in per_run),
    }


def plant_loop_latency(log: Path) -> dict | None:
    """The realtime plant's own loop-latency summary (its end-of-run log line) [s], or None."""
    return plant_log_summary(log, _PLANT_LATENCY)


# ---- realtime bag analysis ---------------------------------------------------------------------
def realtime_bag(bag: Path) -> dict:
    from cdpr_bringup.tools.bagio import cdr_leading_stamp_ns, read_bag

    recv: dict[str, dict[int, int]] = defaultdict(dict)
    topics = ["/cdpr/state", "/cdpr/wrench_cmd", "/cdpr/tension_cmd", "/cdpr/tension_bounds", "/cdpr/controller_status"]
    for topic, _type, t_ns, raw in read_bag(bag, topics):
        recv[topic][cdr_leading_stamp_ns(raw)] = t_ns
    states = recv["/cdpr/state"]
    stamps = np.array(sorted(states))
    cmds = recv["/cdpr/tension_cmd"]
    wrenches = recv["/cdpr/wrench_cmd"]
    matched = [s for s in sorted(cmds) if s in states]
    first_state = stamps[0] if stamps.size else 0
    # commands from states published before the recorder's subscription matched the plant (start-up)
    early = [s for s in cmds if s not in states and s < first_state]
    last_state = stamps[-1] if stamps.size else 0
    # commands from states the recorder did not get at shutdown (the plant is stopped first)
    late = [s for s in cmds if s not in states and s > last_state]
    lat_all = np.array([cmds[s] - s for s in matched]) / NS_PER_S
    # steady state: from 1 s after the first command on (at start-up the recorder works off a backlog
    # of messages queued while it initialised, so its receive times lag arrival by up to seconds)
    steady = [s for s in matched if s >= matched[0] + STEADY_AFTER_NS and s in wrenches] if matched else []
    lat = np.array([cmds[s] - s for s in steady]) / NS_PER_S
    transport = np.array([states[s] - s for s in steady]) / NS_PER_S
    ctl = np.array([wrenches[s] - states[s] for s in steady]) / NS_PER_S
    alloc = np.array([cmds[s] - wrenches[s] for s in steady]) / NS_PER_S
    period_error = np.diff(stamps) / NS_PER_S - PERIOD_NS / NS_PER_S
    # offset of each stamp from the nominal 10 ms grid through the first one: bounded if the timer
    # re-schedules from nominal times (late callbacks, no drift)
    k = np.round((stamps - stamps[0]) / PERIOD_NS) if stamps.size else stamps
    grid_offset = ((stamps - stamps[0]) - k * PERIOD_NS) / NS_PER_S if stamps.size else stamps
    closed = stamps[stamps >= min(cmds)] if cmds else stamps[:0]
    period_error_closed = np.diff(closed) / NS_PER_S - PERIOD_NS / NS_PER_S
    active = (stamps[-1] - stamps[0]) / NS_PER_S if stamps.size > 1 else 0.0
    cmd_span = (max(cmds) - min(cmds)) / NS_PER_S if len(cmds) > 1 else 0.0
    return {
        "latency": lat,
        "latency_all": lat_all,
        "transport": transport,
        "controller": ctl,
        "allocator": alloc,
        "grid_offset": grid_offset,
        "period_error": period_error,
        "period_error_closed_loop": period_error_closed,
        "states": int(stamps.size),
        "commands": len(cmds),
        # after the first recorded state every command must match a recorded state: > 0 means cross-talk
        "unmatched_commands": len(cmds) - len(matched) - len(early) - len(late),
        "commands_after_last_recorded_state": len(late),
        "commands_before_recorder_matched": len(early),
        "first_command_recv_wall": min(recv["/cdpr/tension_cmd"].values()) / NS_PER_S if cmds else None,
        "active_wall_s": active,
        "first_state_wall": stamps[0] / NS_PER_S if stamps.size else None,
        "last_state_wall": stamps[-1] / NS_PER_S if stamps.size else None,
        "command_rate_hz": (len(cmds) - 1) / cmd_span if cmd_span > 0 else None,
        "first_bounds_after_s": (
            (min(recv["/cdpr/tension_bounds"]) - stamps[0]) / NS_PER_S
            if recv["/cdpr/tension_bounds"] and stamps.size
            else None
        ),
    }


# ---- the contract floor of a lockstep control tick ------------------------------------------------
def floor_inputs(hop_count: int) -> dict:
    """The contract floor's inputs, measured now: the in-process closed loop's wall time per control
    tick [s] (ClosedLoop(reference).run(), as rtf_inprocess: the chain's compute without topics) and
    the bare raw hop medians [s] (bench_hop.measure: a PlatformState out, its bytes echoed back, as
    the stack's raw subscriptions and CDR publishers) between two processes and inside one process,
    each paced at the plant's 100 Hz (the yardstick of bench_hop) and back to back (the next ping
    sent from the pong's callback: no idle gap, as the hops of a lockstep chain follow each other)."""
    import bench_hop

    from cdpr_bringup.evaluation.closed_loop import ClosedLoop
    from cdpr_model.scenario import load_scenario

    loop = ClosedLoop(load_scenario("reference"))
    t0 = time.perf_counter()
    loop.run()
    in_process_tick = (time.perf_counter() - t0) / CONTROL_TICKS
    hops: dict[str, dict[str, float]] = {}
    for pacing, rate in (("100hz", 100.0), ("back_to_back", 0.0)):
        for layout, inside in (("between_processes", False), ("in_one_process", True)):
            r = bench_hop.measure(hop_count, 20, rate, raw=True, in_process=inside)
            hops.setdefault(pacing, {})[layout] = float(np.median(r["round_trip_s"])) / 2.0
    return {"in_process_tick_s": in_process_tick, "hop_median_s": hops, "load_average": load_average()}


def contract_floor_rows(runs: dict[str, list[dict]], floors: list[dict], load) -> list[dict]:
    """Per layout: the lockstep wall time per control tick against the contract floor of the same round,
    floor = (hops between processes x bare two-process hop median + hops in one process x bare
    in-process hop median) + the in-process closed loop's time per control tick, with the hop paced
    at 100 Hz (bench_hop's yardstick) and back to back. The goal's budget (lockstep RTF >= 0.5 x
    in-process RTF) is 2 x the in-process time per tick."""
    rows = []
    for compose, infos in runs.items():
        between, inside = CHAIN_HOPS[compose]
        tick = [i["stepping_wall_s"] / CONTROL_TICKS for i in infos]
        compute = [f["in_process_tick_s"] for f in floors]
        budget = [2.0 * c for c in compute]
        prefix = "" if compose == "none" else f"--compose {compose}: "
        parts = {
            pacing: [
                between * f["hop_median_s"][pacing]["between_processes"]
                + inside * f["hop_median_s"][pacing]["in_one_process"]
                for f in floors
            ]
            for pacing in ("100hz", "back_to_back")
        }
        floor = {p: [h + c for h, c in zip(hop, compute)] for p, hop in parts.items()}
        per_round = "; ".join(
            f"tick {t * 1e3:.2f} ms = floor {f * 1e3:.2f} (hops {h * 1e3:.2f} + compute {c * 1e3:.2f}) "
            f"+ stack {(t - f) * 1e3:.2f}; back-to-back hops {hb * 1e3:.2f}; budget {b * 1e3:.2f}"
            for t, f, h, hb, c, b in zip(tick, floor["100hz"], parts["100hz"], parts["back_to_back"], compute, budget)
        )
        rows.append(
            figure(
                "lockstep_tick_s",
                f"{prefix}lockstep wall time per control tick (stepping phase / {CONTROL_TICKS})",
                "s",
                tick,
                command=_command_text("lockstep", compose),
                load=load,
                notes=f"per round: {per_round}",
                extra={
                    "in_process_tick_s": compute,
                    "budget_s": budget,
                    **{f"hops_{p}_s": v for p, v in parts.items()},
                    **{f"contract_floor_{p}_s": v for p, v in floor.items()},
                    **{f"stack_overhead_{p}_s": [t - f for t, f in zip(tick, v)] for p, v in floor.items()},
                    # share of the gap (lockstep tick - in-process tick) that the contract's hops explain
                    **{
                        f"hop_share_of_gap_{p}": [h / (t - c) if t > c else None for h, t, c in zip(v, tick, compute)]
                        for p, v in parts.items()
                    },
                },
            )
        )
        for pacing, text in (("100hz", "paced at 100 Hz"), ("back_to_back", "back to back")):
            f_over_b = [f / b for f, b in zip(floor[pacing], budget)]
            share = [h / (t - c) if t > c else None for h, t, c in zip(parts[pacing], tick, compute)]
            rows.append(
                figure(
                    "lockstep_tick_s",
                    f"{prefix}contract floor per control tick ({between} hops between processes + {inside} in "
                    f"one process x bare raw hop median {text}, + in-process closed-loop tick)",
                    "s",
                    floor[pacing],
                    target="<= budget: 2 x in-process tick of the same round (met: median floor / budget <= 1)",
                    met=bool(np.median(f_over_b) <= 1.0),
                    command="scripts/bench_hop.py measure (raw) + ClosedLoop(reference).run(), same round",
                    load=load,
                    notes=(
                        "floor / budget per round "
                        + ", ".join(f"{x:.2f}" for x in f_over_b)
                        + "; the hops' share of the gap (lockstep tick - in-process tick) "
                        + ", ".join("-" if x is None else f"{x:.2f}" for x in share)
                        + "; the rest of the gap is the stack's own overhead (lockstep tick - floor)"
                    ),
                    extra={"budget_s": budget, "floor_over_budget": f_over_b, "hop_share_of_gap": share},
                )
            )
    return rows


# ---- composed variants (cdpr run --compose) ----------------------------------------------------------
def _command_text(mode: str, compose: str) -> str:
    return (
        "cd /work/main && . scripts/env.sh && export ROS_DOMAIN_ID=<private> && "
        f"python -m cdpr_bringup run reference --mode {mode} --compose {compose} --out DIR --quiet"
    )


def _total_cpu(usage: dict) -> float | None:
    """CPU of every node process of a run together [fraction of one core] (the orchestrator not counted)."""
    parts = [u["cpu_fraction"] for name, u in usage.items() if name != "orchestrator"]
    return None if not parts or any(p is None for p in parts) else float(sum(parts))


def composed_lockstep_rows(composed: dict[str, list[dict]], separate: list[dict], load) -> list[dict]:
    """Lockstep rows of the composed variants, each run paired with the separate-process run of its
    round (interleaved), and the CPU of all node processes during stepping for every variant."""
    rows = []
    per_tick = SCENARIO_DURATION * 50  # control ticks in the scenario (50 Hz)
    for compose, infos in {"none": separate, **composed}.items():
        cpu = [_total_cpu(i["usage"]) for i in infos]
        ms_per_tick = [c * i["stepping_wall_s"] / per_tick * 1e3 for c, i in zip(cpu, infos) if c is not None]
        prefix = "" if compose == "none" else f"--compose {compose}: "
        rows.append(
            figure(
                "cpu_fraction",
                f"{prefix}lockstep stepping, all node processes together",
                "fraction of one core",
                [c for c in cpu if c is not None],
                command=_command_text("lockstep", compose),
                load=load,
                notes="sum over the run's node processes of CPU s / wall s over the stepping phase; CPU per control "
                "tick " + ", ".join(f"{x:.2f}" for x in ms_per_tick) + " ms",
                extra={"cpu_ms_per_control_tick": ms_per_tick},
            )
        )
        if compose == "none":
            continue
        rtf = [SCENARIO_DURATION / i["stepping_wall_s"] for i in infos]
        paired = [s["stepping_wall_s"] / i["stepping_wall_s"] for s, i in zip(separate, infos)]
        rows.append(
            figure(
                "rtf_lockstep",
                f"--compose {compose}: stepping phase (plant log: peers matched -> run complete)",
                "x",
                rtf,
                goal=RTF_LOCKSTEP_GOAL,
                command=_command_text("lockstep", compose),
                load=load,
                notes=(
                    f"{len(infos)} runs, container {', '.join(CONTAINER_NODES[compose])}; interleaved with the "
                    "separate-process runs; RTF / RTF of the separate run of the same round: "
                    + ", ".join(f"{x:.2f}" for x in paired)
                ),
                extra={"paired_ratio_to_separate": paired},
            )
        )
    return rows


def composed_realtime_rows(composed: dict[str, list[dict]], separate: list[dict], load) -> list[dict]:
    """Realtime rows of the composed variants: loop latency (recorder and plant views), the
    container's CPU and CPU per node (container CPU / its nodes), the other processes' CPU."""
    rows = []
    for compose, infos in composed.items():
        text, nodes = _command_text("realtime", compose), CONTAINER_NODES[compose]
        at_plant = [i["plant_loop_latency"] for i in infos if i["plant_loop_latency"]]
        if at_plant:
            rows.append(
                figure(
                    "loop_latency_s",
                    f"--compose {compose}: at the plant (tension_cmd callback - stamp of its state; p99 = largest "
                    "per-run p99)",
                    "s",
                    summary=pooled_summary(at_plant),
                    goal=LATENCY_GOAL,
                    command=text,
                    load=load,
                    extra={"per_run": at_plant},
                )
            )
        rows.append(
            figure(
                "loop_latency_s",
                f"--compose {compose}: state published -> tension_cmd received (steady: from 1 s after the first "
                "command)",
                "s",
                np.concatenate([i["samples"]["latency"] for i in infos]),
                goal=LATENCY_GOAL,
                command=text,
                load=load,
                notes="per-run medians "
                + ", ".join(f"{np.median(i['samples']['latency']) * 1e3:.2f} ms" for i in infos)
                + "; separate-process runs of the same rounds: "
                + ", ".join(f"{i['latency']['median'] * 1e3:.2f} ms" for i in separate),
                extra={"per_run": [stats(i["samples"]["latency"]) for i in infos]},
            )
        )
        container = [i["usage"]["container"]["cpu_fraction"] for i in infos if "container" in i["usage"]]
        container = [c for c in container if c is not None]
        rows.append(
            figure(
                "cpu_fraction",
                f"--compose {compose}: container process ({len(nodes)} nodes: {', '.join(nodes)})",
                "fraction of one core",
                container,
                command=text,
                load=load,
                notes="CPU s / wall s over the plant's active period, per realtime run",
            )
        )
        rows.append(
            figure(
                "cpu_fraction",
                f"--compose {compose}: per node in the container (container CPU / {len(nodes)} nodes)",
                "fraction of one core",
                [c / len(nodes) for c in container],
                command=text,
                load=load,
                notes="the container's CPU divided by its node count (not a per-node measurement: one process)",
            )
        )
        for name in [n for n in ("plant", "recorder") if n not in nodes]:
            cpu = [i["usage"][name]["cpu_fraction"] for i in infos if name in i["usage"]]
            rows.append(
                figure(
                    "cpu_fraction",
                    f"--compose {compose}: {name} (own process)",
                    "fraction of one core",
                    [c for c in cpu if c is not None],
                    command=text,
                    load=load,
                    notes="CPU s / wall s over the plant's active period, per realtime run",
                )
            )
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lockstep", type=int, default=3, help="lockstep runs")
    parser.add_argument("--realtime", type=int, default=2, help="realtime runs")
    parser.add_argument(
        "--out", default=None, help="directory for the run directories (default: a temporary one, removed)"
    )
    parser.add_argument("--json", default=None, help="raw output file (default bench/raw/stack.json)")
    parser.add_argument(
        "--compose",
        default=",".join(COMPOSE_VARIANTS),
        help="comma-separated `cdpr run --compose` variants, interleaved per round; must include none "
        "(the separate-process runs, the reference of the composed figures)",
    )
    parser.add_argument(
        "--floor-hops",
        type=int,
        default=150,
        help="round trips of each bare hop (two processes, one process) measured per lockstep round for the "
        "contract floor rows (0: no floor rows)",
    )
    args = parser.parse_args(argv)
    variants = [v for v in args.compose.split(",") if v]
    if "none" not in variants or not set(variants) <= set(COMPOSE_VARIANTS) or len(set(variants)) != len(variants):
        parser.error(f"--compose: a list of distinct {', '.join(COMPOSE_VARIANTS)} including none, got {args.compose}")
    command = this_command(argv)
    domain = private_domain()
    base = Path(args.out).resolve() if args.out else Path(tempfile.mkdtemp(prefix="cdpr_bench_"))
    base.mkdir(parents=True, exist_ok=True)
    print(f"stack benchmarks in ROS domain {domain}, runs under {base}; load average {load_average()}")
    rows: list[dict] = []
    raw: dict = {"domain": domain, "lockstep": [], "realtime": []}
    try:
        # ---- lockstep --------------------------------------------------------------------
        if args.lockstep > 0:
            load = load_average()
            lock_runs: dict[str, list[dict]] = {c: [] for c in variants}
            floors: list[dict] = []
            for i in range(args.lockstep):
                if args.floor_hops > 0:  # the contract floor's inputs, measured in the same round
                    floors.append(floor_inputs(args.floor_hops))
                for compose in variants:  # interleaved: none, control, all, none, ...
                    out, r = run_round(base, "lockstep", i, compose)
                    matched = log_times(out / "logs" / "plant.log", "all peers matched")
                    done = log_times(out / "logs" / "plant.log", "run complete")
                    stepping = done[0] - matched[0]
                    lock_runs[compose].append(
                        {
                            "stepping_wall_s": stepping,
                            "command_wall_s": r["wall_s"],
                            "startup_s": matched[0] - r["start_wall"],
                            "after_stepping_s": r["start_wall"] + r["wall_s"] - done[0],
                            "usage": r["sampler"].usage(matched[0], done[0]),
                            "load_average": load_average(),
                        }
                    )
                    print(
                        f"  lockstep run {i} (--compose {compose}): stepping {stepping:.2f} s (rtf "
                        f"{SCENARIO_DURATION / stepping:.2f}), whole command {r['wall_s']:.2f} s"
                    )
            raw["lockstep"] = lock_runs["none"]
            composed_lock = {c: v for c, v in lock_runs.items() if c != "none"}
            lock_usage = [i["usage"] for i in raw["lockstep"]]
            rtf_step = [SCENARIO_DURATION / i["stepping_wall_s"] for i in raw["lockstep"]]
            rtf_cmd = [SCENARIO_DURATION / i["command_wall_s"] for i in raw["lockstep"]]
            raw["lockstep_composed"] = composed_lock
            cmd_text = (
                "cd /work/main && . scripts/env.sh && export ROS_DOMAIN_ID=<private> && "
                "python -m cdpr_bringup run reference --mode lockstep --out DIR --quiet"
            )
            rows.append(
                figure(
                    "rtf_lockstep",
                    "stepping phase (plant log: peers matched -> run complete)",
                    "x",
                    rtf_step,
                    goal=RTF_LOCKSTEP_GOAL,
                    command=cmd_text,
                    load=load,
                    notes=(
                        f"{args.lockstep} runs; stepping wall "
                        + ", ".join(f"{r_['stepping_wall_s']:.2f}" for r_ in raw["lockstep"])
                        + " s; start-up "
                        "(command start -> peers matched) "
                        + ", ".join(f"{r_['startup_s']:.2f}" for r_ in raw["lockstep"])
                        + f" s; bench: {command}"
                    ),
                    extra={
                        "cpu_fraction_per_node_during_stepping": {
                            k: [u[k]["cpu_fraction"] for u in lock_usage if k in u] for k in lock_usage[0]
                        }
                    },
                )
            )
            rows.append(
                figure(
                    "rtf_lockstep",
                    "whole command (start-up, stepping, shutdown, metrics)",
                    "x",
                    rtf_cmd,
                    target=None,
                    met=None,
                    command=cmd_text,
                    load=load,
                    notes=f"{args.lockstep} runs",
                )
            )
            rows += composed_lockstep_rows(composed_lock, raw["lockstep"], load)
            if floors:
                raw["contract_floor"] = floors
                rows += contract_floor_rows(lock_runs, floors, load)
        # ---- realtime --------------------------------------------------------------------
        if args.realtime > 0:
            load = load_average()
            rt_runs: dict[str, list[dict]] = {c: [] for c in variants}
            for i in range(args.realtime):
                for compose in variants:  # interleaved: none, control, all, none, ...
                    out, r = run_round(base, "realtime", i, compose)
                    b = realtime_bag(out / "bag")
                    info = {k: v for k, v in b.items() if not isinstance(v, np.ndarray)}
                    ready = log_times(out / "logs" / "plant.log", "plant ready")
                    info["plant_ready_to_first_command_s"] = (
                        b["first_command_recv_wall"] - ready[0] if ready and b["first_command_recv_wall"] else None
                    )
                    info.update(
                        {
                            "latency": stats(b["latency"]),
                            "usage": r["sampler"].usage(b["first_state_wall"], b["last_state_wall"]),
                            "command_wall_s": r["wall_s"],
                            "grid_offset": stats(b["grid_offset"]),
                            "late_over_5ms": int(np.count_nonzero(b["period_error"] > 5e-3)),
                            "load_average": load_average(),
                            "plant_loop_latency": plant_loop_latency(out / "logs" / "plant.log"),
                            "plant_timer_lateness": plant_timer_lateness(out / "logs" / "plant.log"),
                        }
                    )
                    print(
                        f"  realtime run {i} (--compose {compose}): {b['commands']} commands "
                        f"({b['command_rate_hz'] or 0:.1f} Hz, first "
                        f"{info['plant_ready_to_first_command_s'] or 0:.2f} s after 'plant "
                        f"ready'), latency median {np.median(b['latency']) * 1e3:.2f} ms, "
                        f"unmatched {b['unmatched_commands']}"
                    )
                    rt_runs[compose].append(
                        {**info, "samples": {k: v for k, v in b.items() if isinstance(v, np.ndarray)}}
                    )
            runs_out = {c: [{k: v for k, v in x.items() if k != "samples"} for x in xs] for c, xs in rt_runs.items()}
            raw["realtime"] = infos = runs_out.pop("none")
            raw["realtime_composed"] = runs_out
            composed_rt = {c: v for c, v in rt_runs.items() if c != "none"}
            samples = [x["samples"] for x in rt_runs["none"]]
            lat, lat_all, trans, ctl, alloc, perr = (
                [x[k] for x in samples]
                for k in ("latency", "latency_all", "transport", "controller", "allocator", "period_error")
            )
            usages = [i["usage"] for i in infos]
            cmd_text = (
                "cd /work/main && . scripts/env.sh && export ROS_DOMAIN_ID=<private> && "
                "python -m cdpr_bringup run reference --mode realtime --out DIR --quiet"
            )
            unmatched = sum(i["unmatched_commands"] for i in infos)
            at_plant = [i["plant_loop_latency"] for i in infos if i["plant_loop_latency"]]
            if at_plant:
                rows.append(
                    figure(
                        "loop_latency_s",
                        "at the plant: tension_cmd callback - stamp of its "
                        "state (plant clock; p99 = largest per-run p99)",
                        "s",
                        summary=pooled_summary(at_plant),
                        goal=LATENCY_GOAL,
                        command=cmd_text,
                        load=load,
                        notes=(
                            "the plant's own measurement over every command of a run (its 'loop latency' log line and "
                            "/diagnostics loop_latency.*), per run median / p99 / max: "
                            + "; ".join(
                                f"{x['median'] * 1e3:.2f} / {x['p99'] * 1e3:.2f} / {x['max'] * 1e3:.2f} ms"
                                for x in at_plant
                            )
                        ),
                        extra={"per_run": at_plant},
                    )
                )
            L = np.concatenate(lat)
            rows.append(
                figure(
                    "loop_latency_s",
                    "state published -> tension_cmd received (steady: from 1 s after the first command)",
                    "s",
                    L,
                    goal=LATENCY_GOAL,
                    command=cmd_text,
                    load=load,
                    notes=(
                        f"{args.realtime} realtime runs; per-run medians "
                        f"{', '.join(f'{np.median(x) * 1e3:.2f} ms' for x in lat)} (the controller ticks when a "
                        f"control-tick state arrives); "
                        f"commands not matching a recorded state after the recorder matched (cross-talk check): "
                        f"{unmatched}; first tension_cmd "
                        + ", ".join(
                            f"{i['plant_ready_to_first_command_s']:.2f}"
                            for i in infos
                            if i["plant_ready_to_first_command_s"] is not None
                        )
                        + " s after the plant's 'plant ready' log line (the plant steps with its hold "
                        "tensions until then)"
                    ),
                    extra={"per_run": [stats(x) for x in lat]},
                )
            )
            LA = np.concatenate(lat_all)
            rows.append(
                figure(
                    "loop_latency_s",
                    "state published -> tension_cmd received (every command, incl. start-up)",
                    "s",
                    LA,
                    goal=LATENCY_GOAL,
                    command=cmd_text,
                    load=load,
                    notes="includes the recorder's start-up backlog (receive times late by up to seconds)",
                )
            )
            for label, parts in (
                ("stage: state transport (plant -> subscriber)", trans),
                ("stage: controller (state callback + tick + publish)", ctl),
                ("stage: allocator (compute + publish)", alloc),
            ):
                rows.append(
                    figure(
                        "loop_latency_s",
                        label,
                        "s",
                        np.concatenate(parts),
                        command=cmd_text,
                        load=load,
                        notes="stage boundaries are the recorder's callback times, which lag arrival when the "
                        "recorder is busy, so a stage can come out negative; the total is unaffected "
                        "(both ends are the plant's stamp and one receive time)",
                    )
                )
            lateness = [i["plant_timer_lateness"] for i in infos if i["plant_timer_lateness"]]
            if lateness:  # the stamps sit on the timer grid (plant_node.realtime_tick): their period error is 0
                rows.append(
                    figure(
                        "timer_jitter_s",
                        "plant 100 Hz timer lateness: step k started - its grid instant t_0 + k x 10 ms "
                        "(the plant's own measurement; p99 = largest per-run p99)",
                        "s",
                        summary=pooled_summary(lateness),
                        goal=JITTER_GOAL,
                        command=cmd_text,
                        load=load,
                        notes=(
                            "state stamps are the grid instants (a late call first steps the periods it missed, "
                            "unpublished), so diff(stamps) - 10 ms is 0 by construction and is not the figure; per run "
                            "median / p99 / max, missed periods: "
                            + "; ".join(
                                f"{x['median'] * 1e3:.2f} / {x['p99'] * 1e3:.2f} / {x['max'] * 1e3:.2f} ms, "
                                f"{x['missed_periods']}"
                                for x in lateness
                            )
                        ),
                        extra={"per_run": lateness, "stamp_period_error": stats(np.concatenate(perr))},
                    )
                )
            names = [
                n
                for n in (
                    "plant",
                    "collision_detector",
                    "tension_manager",
                    "controller",
                    "allocator",
                    "recorder",
                    "orchestrator",
                )
                if n in usages[0]
            ]
            for n in names:
                rss = [u[n]["rss_peak_bytes"] for u in usages if n in u]
                cpu = [u[n]["cpu_fraction"] for u in usages if n in u and u[n]["cpu_fraction"] is not None]
                rows.append(
                    figure(
                        "rss_bytes",
                        n,
                        "bytes",
                        rss,
                        goal=RSS_GOAL if n != "orchestrator" else None,
                        command=cmd_text,
                        load=load,
                        notes="peak RSS per realtime run",
                    )
                )
                rows.append(
                    figure(
                        "cpu_fraction",
                        n,
                        "fraction of one core",
                        cpu,
                        command=cmd_text,
                        load=load,
                        notes="CPU s / wall s over the plant's active period, per realtime run",
                    )
                )
            rows += composed_realtime_rows(composed_rt, infos, load)
    finally:
        if not args.out:
            shutil.rmtree(base, ignore_errors=True)
    print_table(rows)
    write_raw("stack", {"figures": rows, "runs": raw}, args.json)
    return rows


if __name__ == "__main__":
    main()
