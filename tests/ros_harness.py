"""Helpers for process-level tests: start nodes as separate OS processes, talk to them from an
rclpy node in the test process, and always clean up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

REPO = Path(__file__).resolve().parents[1]


def node_command(module: str, params: dict | None = None, extra: Sequence[str] = ()) -> list[str]:
    """`python -m module --ros-args -p k:=v ...`."""
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for key, value in (params or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            value = "[" + ",".join(f"'{v}'" if isinstance(v, str) else str(v) for v in value) + "]"
        cmd += ["-p", f"{key}:={value}"]
    return cmd + list(extra)


@contextmanager
def processes(*commands: Sequence[str], log_dir: Path | None = None) -> Iterator[list[subprocess.Popen]]:
    """Start each command in its own process group; SIGINT, then SIGKILL, at exit."""
    procs = []
    try:
        for i, cmd in enumerate(commands):
            out = open(log_dir / f"proc{i}.log", "w") if log_dir else subprocess.DEVNULL  # noqa: SIM115 (closed with the process)
            procs.append(
                subprocess.Popen(
                    list(cmd),
                    stdout=out,
                    stderr=subprocess.STDOUT if log_dir else subprocess.PIPE,
                    start_new_session=True,
                    env=os.environ.copy(),
                )
            )
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + 10
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@contextmanager
def ros_peer(name: str = "test_peer") -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """An rclpy node in the test process, in its own context."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def spin_until(
    executor: SingleThreadedExecutor,
    predicate: Callable[[], bool],
    timeout: float,
    procs: Sequence[subprocess.Popen] = (),
) -> bool:
    """Spin until predicate() or timeout [s]; fails early if a watched process died."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.02)
        for p in procs:
            if p.poll() is not None and p.returncode not in (0,):
                raise RuntimeError(
                    f"process {p.args[:3]} exited with {p.returncode}: "
                    f"{p.stderr.read().decode(errors='replace') if p.stderr else ''}"
                )
    return predicate()
