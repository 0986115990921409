"""`cdpr run` hardening (issue 17): unusable --out gives one line and exit 2; kill -9 of the
orchestrator leaves no node running (parent-death signal), and the recorder's bag is closed."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
from cli import cdpr, recorded_count
from procs import flock_owners, holders_of

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("kind", ["file", "under_a_file", "read_only"])
def test_out_on_a_file_or_a_read_only_place_is_one_line_and_exit_2(tmp_path, kind):
    target = {"file": tmp_path / "afile", "under_a_file": tmp_path / "afile" / "run", "read_only": "/sys/cdpr-run"}[
        kind
    ]
    (tmp_path / "afile").write_text("not a directory")
    res = cdpr("run", "free", "--duration", "0.5", "--out", str(target), timeout=120)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith("cdpr run: --out:"), res.stderr
    assert "Traceback" not in res.stderr


def pids_of(out) -> list[int]:
    res = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    return [int(p) for p in res.stdout.split()]


def domain_is_free(domain: int) -> bool:
    """Whether a new reservation could take `domain` now (the lock of cdpr_common.isolation)."""
    import fcntl

    with open(f"/tmp/cdpr-ros-domain-{domain}.lock", "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        fcntl.flock(handle, fcntl.LOCK_UN)
        return True


def test_kill_9_of_cdpr_run_leaves_no_node_a_readable_bag_and_its_domain_held_until_the_nodes_exit(tmp_path):
    """SIGKILL of the orchestrator (no handler runs): every node gets the parent-death SIGTERM and
    exits on its own (no node left, the recorder's bag readable), and the run's ROS domain is not
    handed to another run while any of its nodes still lives (the nodes hold the domain's lock,
    cdpr_common.isolation.domain_lock_fds). To make "while the nodes live" a state rather than a
    race with their shutdown, the nodes are stopped (SIGSTOP: the SIGTERM stays pending) before
    the orchestrator is killed, the lock is checked, then they are continued. Waits are readiness
    predicates with generous timeouts (no wall-clock bound: how fast a node shuts down on a busy
    machine is not what is tested; that it does so by itself is)."""
    out = tmp_path / "run"
    # a long lockstep run (300 s of sim time), so that it is still under way when it is killed: the
    # 9 s of `reference` can be over before a state is on disk (seen with the nodes gone by then)
    proc = subprocess.Popen(
        [sys.executable, "-m", "cdpr_bringup", "run", "reference", "--duration", "300", "--out", str(out), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120.0
        recorder_log = out / "logs" / "recorder.log"
        while time.monotonic() < deadline:  # readiness: the recorder records and the plant steps
            if (
                recorder_log.exists()
                and "recording" in recorder_log.read_text(errors="replace")
                and len(pids_of(out)) >= 6
            ):
                break
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.2)
        nodes = pids_of(out)
        assert len(nodes) >= 6, f"nodes did not start: {nodes}"
        # readiness: a state is on disk (the recorder flushes every 0.5 s); on a busy machine the plant
        # may not have stepped yet when the recorder says "recording", and an empty bag proves nothing
        while time.monotonic() < deadline and recorded_count(out / "bag") == 0:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.2)
        assert recorded_count(out / "bag") > 0, "no state reached the bag within 120 s"
        domain = yaml_env(out)
        nodes = [pid for pid in pids_of(out) if pid != proc.pid]
        for pid in nodes:
            os.kill(pid, signal.SIGSTOP)
        proc.kill()  # SIGKILL of the orchestrator: no handler runs
        proc.wait()
        alive = [pid for pid in nodes if psutil.pid_exists(pid)]
        assert alive, "no node process left to hold the domain"
        lock = f"/tmp/cdpr-ros-domain-{domain}.lock"
        assert not domain_is_free(domain) and proc.pid in flock_owners(lock), (
            f"domain {domain} free for the next run while {len(alive)} of its nodes live "
            "(lock held by the orchestrator only)"
        )
        for pid in nodes:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
        # readiness: the nodes have gone (pgrep) and the run's lock is released. The second is its
        # own condition: pgrep stops matching a process once its main thread has released its
        # memory (empty command line), before its last thread has closed its descriptors. The
        # run's lock is the flock that the orchestrator took (/proc/locks names its pid): the
        # domain, once free, may at once be taken by a run of the other pytest worker (a fresh
        # reservation picks a random free domain of 201..232), which is not this run's lock
        killed = time.monotonic()
        while (pids_of(out) or proc.pid in flock_owners(lock)) and time.monotonic() - killed < 120.0:
            time.sleep(0.1)
        left = pids_of(out)
        assert not left, f"{len(left)} node processes still running 120 s after kill -9 of cdpr run: {left}"
        assert proc.pid not in flock_owners(lock), (
            f"domain {domain} still held by the run's lock 120 s after its nodes exited; open in {holders_of(lock)}"
        )
    finally:
        for pid in pids_of(out):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGKILL)
    assert recorded_count(out / "bag") > 0, "the recorder's bag is not readable"


# wall-clock measurements, not outcomes (deadline_misses: controller_status solve_time > control period)
VARIABLE_KEYS = ("solve_time", "run_dir", "wall", "latency", "cpu", "deadline")


def outcome(metrics_path) -> dict:
    data = json.loads(metrics_path.read_text())
    out = {k: v for k, v in data.items() if not any(word in k for word in VARIABLE_KEYS)}
    # /diagnostics and /rosout are published on the wall clock (1 Hz, logs): their counts vary
    out["message_counts"] = {
        t: n for t, n in data.get("message_counts", {}).items() if t not in ("/diagnostics", "/rosout")
    }
    return out


def socket_addresses(pids: list[int]) -> set[str]:
    addresses = set()
    for pid in pids:
        with contextlib.suppress(psutil.NoSuchProcess):
            addresses |= {c.laddr.ip for c in psutil.Process(pid).net_connections(kind="inet")}
    return addresses


def test_two_concurrent_runs_equal_solo_runs_and_their_dds_sockets_are_loopback_only(tmp_path):
    """Issue 17 items 3 and 8: two default `cdpr run` at once (same environment, v1: shared domain,
    ZeroDivisionError in metrics, each bag with both plants) give the solo run's metrics, and no
    node of a default run has a socket on a non-loopback address."""
    args = ["reference", "--duration", "4", "--quiet"]
    solo = cdpr("run", *args, "--out", str(tmp_path / "solo"), timeout=600)
    assert solo.returncode == 0, solo.stderr[-1500:]
    outs = [tmp_path / "a", tmp_path / "b"]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "cdpr_bringup", "run", *args, "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for out in outs
    ]
    addresses, sampled = set(), 0
    while any(p.poll() is None for p in procs):
        pids = [pid for out in outs for pid in pids_of(out)]
        if len(pids) >= 12:
            addresses |= socket_addresses(pids)
            sampled += 1
        time.sleep(0.2)
    results = [p.communicate() for p in procs]
    assert all(p.returncode == 0 for p in procs), [r[1][-1500:] for r in results]
    reference = outcome(tmp_path / "solo" / "metrics.json")
    for out in outs:
        assert outcome(out / "metrics.json") == reference
    domains = {yaml_env(out) for out in outs}
    assert len(domains) == 2, f"both runs in domain {domains}"
    assert sampled > 0 and addresses, "no socket of the run's nodes was sampled"
    assert addresses <= {"127.0.0.1", "::1"}, f"DDS sockets on {sorted(addresses)}"
    print(f"\nsockets of both runs' nodes ({sampled} samples): {sorted(addresses)}")


def yaml_env(out) -> int:
    """The run's ROS domain as recorded in its config.yaml."""
    import yaml

    return int(yaml.safe_load((out / "config.yaml").read_text())["ros_domain_id"])
