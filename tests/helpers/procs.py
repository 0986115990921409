"""Stopping the helper processes a test started (no rclpy here)."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Sequence


def stop_processes(procs: Sequence[subprocess.Popen], sig: int = signal.SIGINT, timeout: float = 10.0) -> None:
    """Send `sig` to every process still running, wait up to `timeout` [s] for each, then SIGKILL
    (and reap) the ones left."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(sig)
    for proc in procs:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
