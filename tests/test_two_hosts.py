"""Two "hosts" (issue 7): the plant in one network namespace, collision detector + tension
manager + controller + allocator (+ a recorder) in another, joined by a veth pair; Fast DDS
over UDPv4 only (shared memory off by an XML profile: one UDPv4 user transport,
useBuiltinTransports false), discovery by multicast on the link. The reference scenario runs
in realtime mode until the recorder's bag (host B) holds DURATION s of tracking after the
window start (the first instant at which host B has the plant's state, its own reference and its
commands: cross-host discovery takes seconds, per participant pair, and more on a busy machine,
so it is waited for, RUN_LIMIT at most, not budgeted); then the plant is stopped with SIGINT. The
bag shows the plant's state crossing A -> B (>= 90 % of the states the plant published between
two of its reports in the window, its count.steps), the commands crossing B -> A (the plant's
count against the commands sent), the controller ticking on every second state (control at half
the plant rate) and the platform tracking the reference for DURATION s. Counts are ratios of what
each side reported in the same run, not wall-clock rates. Shared memory is verified off: neither
the plant nor the controller maps a /dev/shm/fastrtps_* segment.

Needs root and `ip`; skipped with the reason when `ip netns add` is not permitted. Namespaces
and the veth pair have pid-unique names and are removed in a finally block (deleting a
namespace deletes its veth end and with it the pair).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cdpr_bringup.tools.bagio import read_messages

sys.path.insert(0, str(Path(__file__).resolve().parent / "helpers"))
from realtime_stack import plant_command, ros_command, stack_commands

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

DURATION = 4.0  # s of the reference scenario tracked (after the controller's start)
RUN_LIMIT = 120.0  # s, timeout: plant run time until host B holds DURATION s of tracking (predicate below)
MAX_ERROR = 0.010  # m
PID = os.getpid()
NS_A, NS_B = f"cdpr_a{PID}", f"cdpr_b{PID}"
VETH_A, VETH_B = f"cva{PID}"[:15], f"cvb{PID}"[:15]
ADDR_A, ADDR_B = "169.254.77.1", "169.254.77.2"
PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only_participant" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def make_hosts() -> None:
    ip("netns", "add", NS_A)
    ip("netns", "add", NS_B)
    ip("link", "add", VETH_A, "type", "veth", "peer", "name", VETH_B)
    for ns, dev, addr in ((NS_A, VETH_A, ADDR_A), (NS_B, VETH_B, ADDR_B)):
        ip("link", "set", dev, "netns", ns)
        ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
        ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", ns, "link", "set", dev, "up")
        ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)


def remove_hosts() -> None:
    for ns in (NS_A, NS_B):
        ip("netns", "del", ns, check=False)
    ip("link", "del", VETH_A, check=False)  # only if it never moved into a namespace


def netns_permitted() -> str | None:
    """None when namespaces can be made here, else the reason."""
    if shutil.which("ip") is None:
        return "`ip` (iproute2) not found"
    if os.geteuid() != 0:
        return "needs root for `ip netns add`"
    probe = f"cdpr_probe{PID}"
    res = ip("netns", "add", probe, check=False)
    if res.returncode != 0:
        return f"`ip netns add` not permitted: {res.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


def shm_segments(pid: int) -> list[str]:
    """Fast DDS shared-memory segments mapped by a process (none when SHM is off); `ip netns
    exec` execs the command, so the pid is the node's. Raises if the process is gone."""
    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    assert b"python" in cmdline, cmdline
    maps = Path(f"/proc/{pid}/maps").read_text()
    return sorted({line.split()[-1] for line in maps.splitlines() if "/dev/shm/fastrtps" in line})


def start(cmd: list[str], env: dict, log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT, start_new_session=True)


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def wait_for_lines(logs: list[Path], needle: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(log.exists() and needle in log.read_text(errors="replace") for log in logs):
            return True
        time.sleep(0.1)
    return False


def tracked_long_enough(bag: Path) -> bool:
    """Whether the bag being recorded on host B holds a plant report stamped DURATION s after the
    window start (host B has the plant's state, its reference and its commands)."""
    first: dict[str, int] = {}
    last_report = 0
    try:
        for topic, _, _, msg in read_messages(
            bag, ["/cdpr/state", "/cdpr/reference", "/cdpr/tension_cmd", "/diagnostics"]
        ):
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if topic == "/diagnostics":
                if any(status.name == "/cdpr/plant" for status in msg.status):
                    last_report = max(last_report, stamp)
            else:
                first[topic] = min(first.get(topic, stamp), stamp)
    except Exception:  # noqa: BLE001 -- being written: not created yet, or no complete chunk yet
        return False
    return len(first) == 3 and last_report - max(first.values()) >= (DURATION + 1.0) * 1e9


def test_plant_and_stack_on_two_hosts_complete_the_reference_scenario(tmp_path):
    reason = netns_permitted()
    if reason:
        pytest.skip(reason)
    profile = tmp_path / "fastdds_udp_only.xml"
    profile.write_text(PROFILE)
    # SUBNET: with LOCALHOST (the test default) rmw_fastrtps replaces the profile's transports by
    # its own localhost set, shared memory included
    env = dict(
        os.environ,
        FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
        ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
        RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
    )
    env.pop("ROS_STATIC_PEERS", None)
    in_a, in_b = ["ip", "netns", "exec", NS_A], ["ip", "netns", "exec", NS_B]
    bag = tmp_path / "run" / "bag"
    bag.parent.mkdir()
    procs: list[subprocess.Popen] = []
    try:
        make_hosts()
        for ns, dev in ((NS_A, VETH_A), (NS_B, VETH_B)):
            link = ip("-n", ns, "-o", "link", "show", "dev", dev).stdout
            assert "LOWER_UP" in link, f"veth end {dev} in {ns} is not up: {link}"
        logs_b = []
        for i, cmd in enumerate(
            [
                *stack_commands("reference", prefix=in_b),
                ros_command(
                    "cdpr_bringup.orchestration.recorder_node", {"mode": "realtime", "output": str(bag)}, prefix=in_b
                ),
            ]
        ):
            logs_b.append(tmp_path / f"b{i}.log")
            procs.append(start(cmd, env, logs_b[-1]))
        assert wait_for_lines(logs_b[:4], "ready", 30.0) and wait_for_lines(logs_b[4:], "recording", 30.0), (
            "host B nodes did not start: " + " | ".join(log.read_text()[-300:] for log in logs_b)
        )
        plant_log = tmp_path / "a_plant.log"
        plant = start(plant_command("reference", RUN_LIMIT, prefix=in_a), env, plant_log)
        procs.append(plant)
        # the plant's participant exists (and would map shared memory) once it logs "plant ready"
        assert wait_for_lines([plant_log], "plant ready", 60.0) or plant.poll() is not None, plant_log.read_text()[
            -800:
        ]
        for proc, log in ((plant, plant_log), (procs[2], logs_b[2])):  # the plant (host A), the controller (host B)
            assert proc.poll() is None, f"{proc.args[-8:]} exited with {proc.returncode}: {log.read_text()[-800:]}"
            segments = shm_segments(proc.pid)
            assert segments == [], f"pid {proc.pid} maps Fast DDS shared memory: {segments}"
        deadline = time.monotonic() + RUN_LIMIT
        while plant.poll() is None and time.monotonic() < deadline and not tracked_long_enough(bag):
            time.sleep(0.5)
        assert plant.poll() is None, f"plant exited with {plant.returncode}: {plant_log.read_text()[-800:]}"
        assert tracked_long_enough(bag), f"host B never held {DURATION:g} s of tracking: {plant_log.read_text()[-800:]}"
        stop([plant])
        assert plant.returncode == 0, plant_log.read_text()[-800:]
        stop(procs)
        assert all(p.returncode == 0 for p in procs[:-1]), [log.read_text()[-300:] for log in logs_b]
        states, references, command_stamps, plant_counts = {}, {}, [], []
        topics = ["/cdpr/state", "/cdpr/reference", "/cdpr/tension_cmd", "/diagnostics"]
        for topic, _, _, msg in read_messages(bag, topics):
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if topic == "/cdpr/state":
                p = msg.pose.position
                states[stamp] = np.array([p.x, p.y, p.z])
            elif topic == "/cdpr/reference":
                references[stamp] = np.asarray(msg.pose[:3], dtype=float)
            elif topic == "/cdpr/tension_cmd":
                command_stamps.append(stamp)
            elif topic == "/diagnostics":
                for status in msg.status:
                    if status.name == "/cdpr/plant":
                        values = {kv.key: kv.value for kv in status.values}
                        plant_counts.append(
                            (stamp, int(values.get("count.commands", 0)), int(values.get("count.steps", 0)))
                        )
        assert states and references and plant_counts, (
            f"{len(states)} states, {len(references)} references, "
            f"{len(plant_counts)} plant diagnostics recorded on host B"
        )
        # commands crossing B -> A: the plant's count in the last of its reports that reached host B,
        # against the tension_cmd host B published up to that report's stamp (no wait for the last one)
        report_stamp, plant_commands, _ = max(plant_counts)
        commands = len(command_stamps)
        sent_before_report = sum(1 for s in command_stamps if s <= report_stamp)
        stamps = np.array(sorted(states), dtype=np.int64)
        span = (stamps[-1] - stamps[0]) * 1e-9
        tracked = (max(references) - min(references)) * 1e-9
        # the window starts once host B has it all (controller, allocator and recorder matched the
        # plant: cross-host discovery may take a few seconds, DISCOVERY, by participant pair)
        window_start = max(min(references), min(states), min(command_stamps))
        late = (window_start - min(references)) * 1e-9
        in_window = [s for s in references if 0 <= s - window_start <= DURATION * 1e9]
        common = sorted(s for s in set(states) & set(in_window))
        errors = np.array([np.linalg.norm(references[s] - states[s]) for s in common])
        # states crossing A -> B: received on B between two plant reports in the window, against the
        # plant's published count between them (count.steps; stamps within one period of a report)
        reports = [(s, n) for s, _, n in sorted(plant_counts) if s >= window_start]
        (first_report, first_steps), (last_report, last_steps) = reports[0], reports[-1]
        received = sum(1 for s in stamps if first_report < s <= last_report)
        published = last_steps - first_steps
        ticks_states = sum(1 for s in stamps if window_start <= s <= report_stamp)
        summary = (
            f"states {len(states)} over {span:.2f} s (longest gap {np.max(np.diff(stamps)) * 1e-6:.0f} ms), "
            f"controller tracked {tracked:.2f} s, {commands} tension_cmd on host B ({sent_before_report} up "
            f"to the plant's last report received), the plant counted {plant_commands}, "
            f"max error over {DURATION:g} s {errors.max() * 1e3:.2f} mm, window from {late:.2f} s after the "
            f"controller's start"
        )
        summary += f"; states between the plant's reports: {received} received on B of {published} published"
        print(f"two hosts: {summary}")
        assert len(reports) >= 2 and published > 0 and received >= 0.9 * published, summary  # A -> B
        assert tracked >= DURATION, summary  # the controller ran for the whole window
        sent_in_window = sum(1 for s in command_stamps if window_start <= s <= report_stamp)
        assert sent_in_window >= 0.9 * ticks_states / 2, summary  # a command on every second state (50 of 100 Hz)
        assert plant_commands >= 0.9 * sent_before_report, summary  # tension_cmd crosses B -> A
        assert len(common) >= 0.9 * len(in_window) and errors.max() < MAX_ERROR, summary
    finally:
        stop(procs)
        remove_hosts()
        assert NS_A not in ip("netns", "list").stdout
