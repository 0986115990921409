"""kill -9 of the plant during a realtime run (issue 7).

While the plant is gone the controller and the allocator must command nothing (no wrench_cmd /
tension_cmd after a grace of one control period + the controller's max_state_age, for commands
computed from the last state) and report the missing input on /diagnostics: level WARN or
worse and 'stale' or 'missing' in the status message. A restarted plant makes the commands
resume.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from ros_harness import processes, ros_peer, spin_until

sys.path.insert(0, str(Path(__file__).resolve().parent / "helpers"))
from realtime_stack import Monitor, graph_ready, plant_command, stack_commands

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

# s: control period + max_state_age (0.07 s) and, on a busy machine, commands already in flight or a
# late-scheduled receive callback; nothing may arrive in the remaining [GRACE, GONE] window
GRACE = 1.0
GONE = 2.5  # s without a plant (> 2 diagnostics periods)
MISSING = re.compile(r"stale|missing", re.IGNORECASE)


def level(value) -> int:
    """DiagnosticStatus level (bytes in rclpy) or a status -> int."""
    value = getattr(value, "level", value)
    return int.from_bytes(value, "little") if isinstance(value, bytes) else int(value)


WARN = level(DiagnosticStatus.WARN)


def reports_missing_input(statuses) -> bool:
    return any(level(s) >= WARN and MISSING.search(s.message) for s in statuses)


def test_killed_plant_stops_commands_is_reported_and_recovers():
    plant_cmd = plant_command("free", duration=60.0)
    with ros_peer("kill_monitor") as (node, ex), processes(*stack_commands("free")) as stack:
        mon = Monitor(node)
        assert spin_until(ex, lambda: graph_ready(node), 30.0, stack), "stack did not come up"
        plant = subprocess.Popen(plant_cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            assert spin_until(ex, lambda: len(mon.arrivals["tension_cmd"]) >= 25, 60.0, stack), (
                "no commands with the plant up"
            )
            os.killpg(plant.pid, signal.SIGKILL)
            plant.wait(timeout=5)
            killed = time.monotonic()
            # at least GONE s without the plant, and until both nodes have reported it (generous timeout)
            spin_until(
                ex,
                lambda: (
                    time.monotonic() >= killed + GONE
                    and reports_missing_input(mon.statuses_since("/cdpr/controller", killed + 0.5))
                    and reports_missing_input(mon.statuses_since("/cdpr/allocator", killed + 0.5))
                ),
                60.0,
                stack,
            )
            late = {t: mon.count_after(t, killed + GRACE) for t in ("wrench_cmd", "tension_cmd")}
            controller = mon.statuses_since("/cdpr/controller", killed + 0.5)
            allocator = mon.statuses_since("/cdpr/allocator", killed + 0.5)
            assert late == {"wrench_cmd": 0, "tension_cmd": 0}, f"commands while the plant was gone: {late}"
            assert reports_missing_input(controller), (
                "controller diagnostics without a stale/missing-input "
                f"report: {[(level(s), s.message) for s in controller]}"
            )
            assert reports_missing_input(allocator), (
                "allocator diagnostics without a stale/missing-input "
                f"report: {[(level(s), s.message) for s in allocator]}"
            )
        finally:
            if plant.poll() is None:
                os.killpg(plant.pid, signal.SIGKILL)
                plant.wait()
        restarted = time.monotonic()
        with processes(plant_cmd) as (plant2,):
            assert spin_until(
                ex,
                lambda: (
                    mon.count_after("tension_cmd", restarted) >= 10 and mon.count_after("wrench_cmd", restarted) >= 10
                ),
                60.0,
                [*stack, plant2],
            ), "commands did not resume after the plant restarted"
        assert all(p.poll() is None for p in stack), "a node died when the plant was killed"
