"""Namespaces (issue 15): two robots run at once in one ROS domain, one put under /robot1 with
`cdpr run --namespace`, the other under /robot2 with `--ros-args -r __ns:=/robot2` passed through
to every node; each run completes and its bag holds its own robot's topics only, with its closed
loop (commands stamped with its own states)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from cdpr_bringup.tools.bagio import bag_info, read_messages

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")


def _run(out, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "cdpr_bringup",
        "run",
        "free",
        "--mode",
        "realtime",
        "--duration",
        "6.0",
        "--quiet",
        "--no-metrics",
        "--out",
        str(out),
        "--domain",
        os.environ["ROS_DOMAIN_ID"],
        *extra,
    ]  # one domain
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stamps(bag, topic: str) -> set[int]:
    """header.stamp [ns] of every message of `topic` in the bag."""
    return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _t, _type, _ts, m in read_messages(bag, [topic])}


def test_two_namespaced_robots_in_one_domain(tmp_path):
    runs = {
        "/robot1": _run(tmp_path / "r1", "--namespace", "/robot1"),
        "/robot2": _run(tmp_path / "r2", "--ros-args", "-r", "__ns:=/robot2"),
    }
    outputs = {ns: p.communicate(timeout=300)[0] for ns, p in runs.items()}
    for ns, p in runs.items():
        assert p.returncode == 0, f"{ns}: {outputs[ns]}"
    recorded = {
        ns: _stamps(out / "bag", f"{ns}/state")
        for ns, out in (("/robot1", tmp_path / "r1"), ("/robot2", tmp_path / "r2"))
    }
    for ns, other, out in (("/robot1", "/robot2", tmp_path / "r1"), ("/robot2", "/robot1", tmp_path / "r2")):
        info = bag_info(out / "bag")
        topics = {t.name for t in info.topics}
        assert {f"{ns}/state", f"{ns}/tension_cmd", f"{ns}/wrench_cmd", f"{ns}/tension_bounds"} <= topics, topics
        assert not any(t.startswith(other) or t.startswith("/cdpr/") for t in topics), topics
        states, commands = recorded[ns], _stamps(out / "bag", f"{ns}/tension_cmd")
        # Each command carries the stamp of the state it was computed from. The realtime plant stamps
        # state k at origin + k periods (its timer grid), so "computed from its own states" is: on the
        # own plant's grid, and not a stamp of the other robot's states. (Not "a stamp in the own
        # bag": in realtime the recorder's state subscription is best effort and can match the plant
        # after the controller did, so the first states the controller used may be missing from the
        # bag; seen: the first 2 of 291 commands of /robot2.)
        period = int(np.diff(sorted(states)).min())
        origin = min(states)
        off_grid = [c for c in commands if (c - origin) % period != 0]
        assert len(commands) > 20 and not off_grid, f"{ns}: {len(off_grid)} of {len(commands)} commands off its states"
        assert not set(commands) & recorded[other], f"{ns}: commands computed from {other}'s states"
