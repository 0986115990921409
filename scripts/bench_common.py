#!/usr/bin/env python3
"""Shared helpers of the benchmark scripts (scripts/bench_*.py): statistics, machine record,
figure records, JSON output, private ROS domains and the reference-run inputs.

Not a test and not part of the stack: nothing under ros2_ws imports this file.
Every figure is a dict (see :func:`figure`) with SI values (seconds, bytes, fractions), the
statistics of its samples, its target and whether the target is met, the load average around
its measurement and the exact command that reproduces it.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RAW_DIR = ROOT / "bench" / "raw"
NS_PER_S = 1_000_000_000


# ---- statistics ----------------------------------------------------------------------------
def stats(samples: Iterable[float]) -> dict[str, float | int | None]:
    """n, min, median, mean, p90, p99, max of the samples (None when empty)."""
    x = np.asarray(list(samples) if not isinstance(samples, np.ndarray) else samples, dtype=float).ravel()
    if x.size == 0:
        return {"n": 0, "min": None, "median": None, "mean": None, "p90": None, "p99": None, "max": None}
    return {
        "n": int(x.size),
        "min": float(x.min()),
        "median": float(np.median(x)),
        "mean": float(x.mean()),
        "p90": float(np.percentile(x, 90)),
        "p99": float(np.percentile(x, 99)),
        "max": float(x.max()),
    }


def load_average() -> list[float]:
    """1, 5 and 15 minute load averages."""
    return [round(v, 2) for v in os.getloadavg()]


# ---- machine ---------------------------------------------------------------------------------
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    """CPU model, core count, memory, kernel, Python and library versions, BLAS environment."""
    from importlib import metadata

    versions = {}
    for dist in (
        "numpy",
        "scipy",
        "proxsuite",
        "quadprog",
        "osqp",
        "psutil",
        "pyinstrument",
        "py-spy",
        "ros-jazzy-rclpy",
        "ros-jazzy-rmw-fastrtps-cpp",
    ):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = int(line.split()[1]) * 1024
    except OSError:
        pass
    return {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "memory_bytes": mem,
        "kernel": platform.release(),
        "python": platform.python_version(),
        "versions": versions,
        "env": {
            k: os.environ.get(k)
            for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OMP_NUM_THREADS", "RMW_IMPLEMENTATION")
        },
        "load_average": load_average(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# ---- figures -------------------------------------------------------------------------------
_OPS = {"<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b}


@dataclass(frozen=True)
class Goal:
    """A figure's goal: `statistic op threshold` (threshold in the figure's SI unit, op "<=" or ">=")
    and `text`, how results.md states it (e.g. "p99 <= 2 ms")."""

    text: str
    statistic: str
    op: str
    threshold: float

    @property
    def check(self) -> tuple[str, str, float]:
        """(statistic, op, threshold), the `check` of :func:`figure`."""
        return (self.statistic, self.op, self.threshold)


def figure(
    name: str,
    variant: str,
    unit: str,
    samples: Sequence[float] | np.ndarray | None = None,
    *,
    target: str | None = None,
    met: bool | None = None,
    check: tuple[str, str, float] | None = None,
    goal: Goal | None = None,
    command: str = "",
    load: Sequence[float] = (),
    summary: dict | None = None,
    notes: str = "",
    extra: dict | None = None,
) -> dict[str, Any]:
    """One row of results.json: figure name, variant (e.g. controller), unit, statistics.
    check = (statistic, "<=" | ">=", threshold) decides `met` from the statistics (and `met_cpu_time`
    from extra["cpu_time"] when given); otherwise `met` is taken as passed (None = no target).
    goal sets target and check together (:class:`Goal`)."""
    if goal is not None:
        target, check = goal.text, goal.check
    st = summary if summary is not None else stats(samples if samples is not None else [])
    met_cpu = None
    if check is not None:
        key, op, threshold = check
        met = st[key] is not None and bool(_OPS[op](st[key], threshold))
        cpu = (extra or {}).get("cpu_time")
        if cpu and cpu.get(key) is not None:
            met_cpu = bool(_OPS[op](cpu[key], threshold))
    row: dict[str, Any] = {
        "figure": name,
        "variant": variant,
        "unit": unit,
        "stats": st,
        "target": target,
        "met": met,
        "met_cpu_time": met_cpu,
        "check": list(check) if check else None,
        "command": command,
        "load_average_before_after": [list(load), load_average()] if load else [load_average()],
        "notes": notes,
    }
    if extra:
        row["extra"] = extra
    return row


def this_command(args: Sequence[str] | None = None) -> str:
    """The command line that reproduces this script's figures (from the repository root): the
    running script with `args` (its arguments without the program name; None = sys.argv[1:])."""
    script = os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)
    shown = sys.argv[1:] if args is None else list(args)
    return "cd " + shlex.quote(str(ROOT)) + " && . scripts/env.sh && python " + shlex.join([script, *shown])


def write_raw(name: str, payload: dict[str, Any], path: str | Path | None = None) -> Path:
    """bench/raw/<name>.json (or `path`)."""
    out = Path(path) if path else RAW_DIR / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(payload, indent=2, default=_json_default))
    return out


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def fmt_seconds(value: float | None) -> str:
    """Human-readable time (s, ms or µs)."""
    if value is None:
        return "-"
    a = abs(value)
    if a >= 1.0:
        return f"{value:.3g} s"
    if a >= 1e-3:
        return f"{value * 1e3:.3g} ms"
    return f"{value * 1e6:.3g} µs"


# ---- private ROS domain ------------------------------------------------------------------------
def reserve_domain(first: int = 120, last: int = 200) -> int:
    """A private ROS_DOMAIN_ID in [first, last] (cdpr_common.isolation, the scheme of
    tests/conftest.py), tried from a random start so concurrent manual runs rarely collide."""
    from cdpr_common.isolation import reserve_ros_domain

    return reserve_ros_domain(first, last, random_start=True)


# ---- the reference run's inputs ---------------------------------------------------------------
@dataclass
class TickInputs:
    """What the control tick saw at every tick of a ClosedLoop run, in order."""

    times: np.ndarray  # (n,) t_k [s]
    states: np.ndarray  # (n, 12) measured states
    lower: np.ndarray  # (n, m) managed lower bounds [N]
    upper: np.ndarray  # (n, m) managed upper bounds [N]
    wrench_matrices: np.ndarray  # (n, 6, m) straight-cable W at the measured pose
    wrenches: np.ndarray  # (n, 6) commanded wrenches [N, N m]
    tensions: np.ndarray  # (n, m) allocated tensions of the run [N]


class _RecordingAllocator:
    """Delegates to a TensionAllocator and keeps the arguments of every allocate() call."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.results: list[np.ndarray] = []

    def allocate(self, wrench_matrix, wrench, lower, upper):
        self.calls.append((wrench_matrix.copy(), np.array(wrench, float), lower.copy(), upper.copy()))
        result = self.inner.allocate(wrench_matrix, wrench, lower, upper)
        self.results.append(result.tensions.copy())
        return result

    def __getattr__(self, name):
        return getattr(self.inner, name)


def reference_ticks(controller: str = "res_iss_clf_qp", scenario_name: str = "reference"):
    """Run cdpr_bringup.evaluation.closed_loop.ClosedLoop on the scenario and return (scenario, record,
    TickInputs) with the inputs of every control tick (management on: cable 2's upper bound is
    reduced after the arm is detected in the reference scenario)."""
    from cdpr_bringup.evaluation.closed_loop import ClosedLoop
    from cdpr_model.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    loop = ClosedLoop(scenario, controller=controller)
    recorder = _RecordingAllocator(loop.allocator)
    loop.allocator = recorder
    rec = loop.run()
    dec = scenario.control_decimation
    states = np.asarray(rec.state)[::dec]
    times = np.asarray(rec.tick_time)
    n = len(recorder.calls)
    if states.shape[0] != n or times.shape[0] != n:
        raise RuntimeError(
            f"tick bookkeeping mismatch: {states.shape[0]} states, {times.shape[0]} ticks, {n} allocations"
        )
    W, w, lo, up = (np.stack(c) for c in zip(*recorder.calls))
    return scenario, rec, TickInputs(times, states, lo, up, W, w, np.stack(recorder.results))


def print_table(rows: list[dict[str, Any]]) -> None:
    """Short console summary of figure rows."""
    for r in rows:
        s = r["stats"]
        if r["unit"] == "s":
            med, p99, mx = (fmt_seconds(s.get(k)) for k in ("median", "p99", "max"))
        else:
            med, p99, mx = (("-" if s.get(k) is None else f"{s[k]:.4g}") for k in ("median", "p99", "max"))
        flag = "" if r["met"] is None else ("met" if r["met"] else "MISSED")
        print(
            f"  {r['figure']:>18} {r['variant']:<34} n={s['n']:<6} "
            f"median {med:>10}  p99 {p99:>10}  max {mx:>10}  {flag}"
        )
