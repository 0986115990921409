"""Two "hosts" (issue 7): the plant in one network namespace, collision detector + tension
manager + controller + allocator (+ a recorder) in another, joined by a veth pair; Fast DDS
over UDPv4 only (shared memory off by an XML profile: one UDPv4 user transport,
useBuiltinTransports false), discovery by multicast on the link. The reference scenario runs
in realtime mode (plant duration DURATION + DISCOVERY s, then the plant exits: the run
completes); the recorder's bag (host B) shows the plant's state crossing A -> B at 100 Hz, the
plant's /diagnostics shows the commands crossing B -> A at 50 Hz, and the platform tracks the
reference for DURATION s from the controller's start. Shared memory is verified off: neither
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
DISCOVERY = 4.0  # s more plant run time: cross-host discovery takes up to a few seconds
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
        plant = start(plant_command("reference", DURATION + DISCOVERY, prefix=in_a), env, plant_log)
        procs.append(plant)
        # the plant's participant exists (and would map shared memory) once it logs "plant ready"
        assert wait_for_lines([plant_log], "plant ready", 60.0) or plant.poll() is not None, plant_log.read_text()[
            -800:
        ]
        for proc, log in ((plant, plant_log), (procs[2], logs_b[2])):  # the plant (host A), the controller (host B)
            assert proc.poll() is None, f"{proc.args[-8:]} exited with {proc.returncode}: {log.read_text()[-800:]}"
            segments = shm_segments(proc.pid)
            assert segments == [], f"pid {proc.pid} maps Fast DDS shared memory: {segments}"
        try:
            plant.wait(timeout=DURATION + DISCOVERY + 30.0)
        except subprocess.TimeoutExpired:
            pytest.fail(f"plant did not complete: {plant_log.read_text()[-800:]}")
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
                        plant_counts.append((stamp, int(values.get("count.commands", 0))))
        assert states and references and plant_counts, (
            f"{len(states)} states, {len(references)} references, "
            f"{len(plant_counts)} plant diagnostics recorded on host B"
        )
        # commands crossing B -> A: the plant's count in the last of its reports that reached host B,
        # against the tension_cmd host B published up to that report's stamp (no wait for the last one)
        report_stamp, plant_commands = max(plant_counts)
        commands = len(command_stamps)
        sent_before_report = sum(1 for s in command_stamps if s <= report_stamp)
        stamps = np.array(sorted(states), dtype=np.int64)
        span = (stamps[-1] - stamps[0]) * 1e-9
        tracked = (max(references) - min(references)) * 1e-9
        # the window starts once host B has it all (controller, allocator and recorder matched the
        # plant: cross-host discovery may take a few seconds, DISCOVERY, by participant pair)
        window_start = max(min(references), min(states), min(command_stamps))
        late = (window_start - min(references)) * 1e-9
        common = sorted(s for s in set(states) & set(references) if 0 <= s - window_start <= DURATION * 1e9)
        errors = np.array([np.linalg.norm(references[s] - states[s]) for s in common])
        summary = (
            f"states {len(states)} over {span:.2f} s (longest gap {np.max(np.diff(stamps)) * 1e-6:.0f} ms), "
            f"controller tracked {tracked:.2f} s, {commands} tension_cmd on host B ({sent_before_report} up "
            f"to the plant's last report received), the plant counted {plant_commands}, "
            f"max error over {DURATION:g} s {errors.max() * 1e3:.2f} mm, window from {late:.2f} s after the "
            f"controller's start"
        )
        print(f"two hosts: {summary}")
        assert len(states) >= 0.9 * span * 100, summary  # state crosses A -> B at 100 Hz
        assert tracked >= DURATION, summary  # the controller ran for the whole scenario window
        assert late <= DISCOVERY, summary  # every node on B matched within the discovery allowance
        covered = (report_stamp - window_start) * 1e-9  # s of control ticks up to that report
        assert covered >= DURATION - 1.0, summary  # the report is one of the last (1 Hz)
        assert sent_before_report >= 0.9 * covered * 50, summary  # the controller + allocator ran at 50 Hz
        assert plant_commands >= 0.9 * sent_before_report, summary  # tension_cmd crosses B -> A
        assert len(common) >= 0.9 * DURATION * 50 and errors.max() < MAX_ERROR, summary
    finally:
        stop(procs)
        remove_hosts()
        assert NS_A not in ip("netns", "list").stdout
