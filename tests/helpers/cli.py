"""The `cdpr` command line (python -m cdpr_bringup) as the tests call it: one place for the
interpreter, the captured text output and the common `run` and `bag play` argument lists."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

CDPR = [sys.executable, "-m", "cdpr_bringup"]


def cdpr(*args: str, timeout: float = 300.0, **kwargs) -> subprocess.CompletedProcess:
    """Run `cdpr args...` to completion; stdout and stderr captured as text."""
    return subprocess.run([*CDPR, *args], capture_output=True, text=True, timeout=timeout, **kwargs)


def run_args(scenario: str, out: Path, *extra: str, metrics: bool = False) -> list[str]:
    """`run <scenario> [extra...] --out <out> --quiet [--no-metrics]`: a quiet run into `out`."""
    return ["run", scenario, *extra, "--out", str(out), "--quiet", *(() if metrics else ("--no-metrics",))]


def bag_play_command(
    bag: Path, rate: float, topics: Sequence[str] = (), wait_for_subscribers: float = 60.0
) -> list[str]:
    """`cdpr bag play` that waits up to `wait_for_subscribers` [s] for a subscriber on each topic
    before it publishes (so discovery on a busy machine loses nothing), at `rate` x bag time."""
    cmd = [*CDPR, "bag", "play", str(bag), "--rate", str(rate), "--wait-for-subscribers", str(wait_for_subscribers)]
    return cmd + (["--topics", *topics] if topics else [])


def recorded_count(bag: Path, topic: str = "/cdpr/state") -> int:
    """Number of `topic` messages readable from a bag that may still be written by a running
    recorder (it flushes every 0.5 s): 0 while the bag or its first complete chunk is not on disk."""
    from cdpr_bringup.tools.bagio import read_messages

    try:
        return sum(1 for _ in read_messages(bag, [topic]))
    except Exception:  # noqa: BLE001 -- being written: not created yet, or no complete chunk yet
        return 0
