"""Recorder, bag play and topic tools as real processes over DDS, with real MCAP bags.

- crash recovery of the bag reader on files truncated anywhere (pure, no DDS);
- recorder process (lockstep stamps) stopped with SIGINT: complete bag, exact counts, stamps;
- recorder process (realtime) killed with SIGKILL: readable, at most the last ~second lost,
  repairable with `bag reindex`;
- `python -m cdpr_bringup.tools.bag_tools play` into a listener: same bytes in the same order per
  topic, recorded timing scaled by --rate, /clock from the bag time;
- `python -m cdpr_bringup.tools.topic_tools list/info/echo/hz` against a talker.
"""

from __future__ import annotations

import re
import select
import shutil
import signal
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path

import pytest
import yaml
from procs import stop_processes

HERE = Path(__file__).resolve().parent
TALKER = str(HERE / "helpers" / "bag_talker.py")
PY = sys.executable

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from std_msgs.msg import String

from cdpr_bringup.tools.bagio import BagWriter, bag_info, read_bag, reindex_bag
from cdpr_bringup.tools.topic_tools import rate_statistics
from cdpr_msgs.msg import CableTensions, PlatformState

STATE, TENSION, CHATTER = "/cdpr/state", "/cdpr/tension_cmd", "/talker/chatter"
TYPES = {STATE: "cdpr_msgs/msg/PlatformState", TENSION: "cdpr_msgs/msg/CableTensions", CHATTER: "std_msgs/msg/String"}
PERIOD_NS = 10_000_000  # talker at 100 Hz


class Procs:
    """Started child processes; every one is terminated in teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, cwd: Path | None = None) -> subprocess.Popen:
        proc = subprocess.Popen(
            [PY, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd
        )
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        stop_processes(self.procs, signal.SIGINT, timeout=5.0)


@pytest.fixture
def procs():
    group = Procs()
    try:
        yield group
    finally:
        group.close()


def wait_line(proc: subprocess.Popen, prefix: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.1)
        if ready:
            line = proc.stdout.readline()
            if line.startswith(prefix):
                return line.strip()
            if not line and proc.poll() is not None:
                break
    raise AssertionError(
        f"no '{prefix}' line within {timeout} s (rc={proc.poll()}): "
        f"{proc.stderr.read() if proc.poll() is not None else ''}"
    )


def finish(proc: subprocess.Popen, timeout: float = 15.0) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def recorder_args(output: Path, mode: str) -> list[str]:
    return [
        "-m",
        "cdpr_bringup.orchestration.recorder_node",
        "--ros-args",
        "-p",
        f"output:={output}",
        "-p",
        f"mode:={mode}",
        "-p",
        f"topics:=[state, tension_cmd, {CHATTER}]",
        "-p",
        "flush_period:=0.5",
    ]


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


# ---- pure: recovery of truncated files --------------------------------------------------------
@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_reader_recovers_every_flushed_message_from_a_file_cut_anywhere(tmp_path):
    path = tmp_path / "cut"
    writer = BagWriter(path, flush_period=-1)
    flushed: list[tuple[int, int]] = []  # (file size after flush, messages written so far)
    for k in range(60):
        msg = PlatformState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
        msg.pose.position.x = float(k)
        writer.write(STATE, TYPES[STATE], k * PERIOD_NS, serialize_message(msg))
        if k % 10 == 9:
            writer.flush()
            flushed.append((writer.mcap_path.stat().st_size, k + 1))
    snapshot = writer.mcap_path.read_bytes()  # what a SIGKILL now would leave
    writer.close()
    full = writer.mcap_path.read_bytes()
    assert full.startswith(snapshot) and len(snapshot) == flushed[-1][0]  # close only appends
    cuts = sorted(
        {*range(0, 200), *range(0, len(full), 97), len(full) - 1, *(s + d for s, _ in flushed for d in (-1, 0, 1))}
    )
    for cut in cuts:
        if cut > len(full):
            continue
        bag = tmp_path / f"c{cut}"
        bag.mkdir()
        (bag / "c.mcap").write_bytes(full[:cut])
        # everything flushed before the cut survives; a chunk whose record is complete but whose
        # trailing message indexes were cut may survive too
        at_least = max([n for size, n in flushed if size <= cut], default=0)
        at_most = min([n for size, n in flushed if size > cut], default=60)
        try:
            got = list(read_bag(bag))
        except Exception as exc:  # noqa: BLE001
            pytest.fail(f"cut at {cut} of {len(full)} bytes raised {exc!r}")
        assert at_least <= len(got) <= at_most and len(got) % 10 == 0, f"cut at {cut}: {len(got)}"
        xs = [deserialize_message(m.raw, PlatformState).pose.position.x for m in got]
        assert xs == [float(k) for k in range(len(got))]
        shutil.rmtree(bag)


# ---- recorder -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory):
    """Recorder (lockstep) + talker 200 steps at 100 Hz, recorder stopped with SIGINT."""
    group = Procs()
    output = tmp_path_factory.mktemp("record") / "lockstep"
    try:
        recorder = group.start(*recorder_args(output, "lockstep"))
        talker = group.start(TALKER, "--count", "200", "--wait-subscribers")
        wait_line(talker, "READY", 60)
        assert wait_line(talker, "DONE", 60) == "DONE 200"  # DONE after the recorder acknowledged all 320
        time.sleep(0.5)  # its callbacks take them from the reader (nothing to wait on from outside)
        stopped = time.monotonic()
        recorder.send_signal(signal.SIGINT)
        rc, _out, err = finish(recorder)
        assert rc == 0, err
        assert time.monotonic() - stopped < 30.0  # clean shutdown, no hang (generous: busy machine)
        return output, err
    finally:
        group.close()


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
@pytest.mark.ros
def test_recorder_sigint_writes_complete_bag_with_exact_counts_and_stamps(lockstep_bag):
    output, err = lockstep_bag
    assert (output / "metadata.yaml").exists()
    assert "wrote 320 messages" in err
    with Reader(output) as reader:  # rosbags' own reader: summary and metadata are valid
        assert reader.message_count == 320
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {STATE: 200, TENSION: 100, CHATTER: 20}
    messages = list(read_bag(output))
    by_topic = {t: [m for m in messages if m.topic == t] for t in TYPES}
    assert {t: m[0].msgtype for t, m in by_topic.items()} == TYPES
    # lockstep: log time = header stamp, k * 10 ms exactly; payload is the published one
    states = [deserialize_message(m.raw, PlatformState) for m in by_topic[STATE]]
    assert [m.t_ns for m in by_topic[STATE]] == [k * PERIOD_NS for k in range(200)]
    assert [s.pose.position.x for s in states] == [float(k) for k in range(200)]
    assert [stamp_ns(s.header) for s in states] == [k * PERIOD_NS for k in range(200)]
    tensions = [deserialize_message(m.raw, CableTensions) for m in by_topic[TENSION]]
    assert [m.t_ns for m in by_topic[TENSION]] == [k * PERIOD_NS for k in range(0, 200, 2)]
    assert [list(t.tension) for t in tensions] == [[float(k), k + 0.5] for k in range(0, 200, 2)]
    # a stampless topic gets the latest stamp seen (sim time), never wall-clock time
    chatter = [(m.t_ns, deserialize_message(m.raw, String).data) for m in by_topic[CHATTER]]
    assert [d for _, d in chatter] == [f"chatter {k}" for k in range(0, 200, 10)]
    assert all(0 <= t <= 199 * PERIOD_NS for t, _ in chatter)
    assert [t for t, _ in chatter] == sorted(t for t, _ in chatter)
    # flushed every 0.5 s: several chunks; the independent mcap_ros2 reader decodes them all
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with (output / "lockstep.mcap").open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert len(reader.get_summary().chunk_indexes) >= 3
        xs = [obj.pose.position.x for _s, channel, _m, obj in reader.iter_decoded_messages(topics=[STATE])]
    assert xs == [float(k) for k in range(200)]
    info = bag_info(output)
    assert info.complete and info.duration_ns == 199 * PERIOD_NS
    assert info.topic(STATE).frequency == pytest.approx(100.0, rel=1e-9)
    assert info.topic(TENSION).frequency == pytest.approx(50.0, rel=1e-2)
    text = subprocess.run(
        [PY, "-m", "cdpr_bringup.tools.bag_tools", "info", str(output)], capture_output=True, text=True, timeout=20
    )
    assert text.returncode == 0, text.stderr
    assert "Messages:          320" in text.stdout and "Complete:          yes" in text.stdout
    assert f"Topic: {STATE}" in text.stdout and "Count: 200 | Frequency: 100.00 Hz" in text.stdout


@pytest.mark.ros
def test_recorder_sigkill_loses_at_most_the_last_second(procs, tmp_path):
    output = tmp_path / "killed"
    recorder = procs.start(*recorder_args(output, "realtime"))
    talker = procs.start(TALKER, "--stamps", "wall", "--wait-subscribers")
    wait_line(talker, "READY", 60)

    def flushed_states() -> int:
        try:
            return sum(1 for _ in read_bag(output, [STATE]))
        except Exception:  # noqa: BLE001 (no file or no complete chunk yet)
            return 0

    deadline = time.monotonic() + 60.0  # the recorder has flushed a few hundred states (~1 s flush period)
    while flushed_states() < 150:
        assert time.monotonic() < deadline, "the recorder flushed fewer than 150 states in 60 s"
        time.sleep(0.2)
    killed_at = time.time_ns()
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(timeout=5)
    talker.send_signal(signal.SIGINT)
    talker.wait(timeout=10)
    assert not (output / "metadata.yaml").exists()
    info = bag_info(output)
    assert not info.complete
    states = [deserialize_message(m.raw, PlatformState) for m in read_bag(output, [STATE])]
    # a gap-free prefix of what was published, ending less than ~1 s before the kill
    assert [s.pose.position.x for s in states] == [float(k) for k in range(len(states))]
    assert len(states) >= 100
    lost_s = (killed_at - stamp_ns(states[-1].header)) * 1e-9
    assert lost_s < 1.0, f"lost the last {lost_s:.3f} s"
    # realtime: log time = receive time (after the publisher's stamp)
    times = [m.t_ns for m in read_bag(output, [STATE])]
    assert all(t >= stamp_ns(s.header) for t, s in zip(times, states))
    before = list(read_bag(output))
    repaired = reindex_bag(output)
    assert repaired.complete and (output / "metadata.yaml").exists()
    assert list(read_bag(output)) == before
    with Reader(output) as reader:
        assert reader.message_count == len(before)


# ---- bag play -----------------------------------------------------------------------------
@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
@pytest.mark.ros
def test_play_reproduces_bytes_order_and_scaled_timing(lockstep_bag):
    bag, _ = lockstep_bag
    recorded = {t: [m for m in read_bag(bag) if m.topic == t] for t in TYPES}
    rate, clock_hz = 2.0, 50.0
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("play_listener", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received: dict[str, list[tuple[float, bytes]]] = {t: [] for t in [*TYPES, "/clock"]}
    classes = {STATE: PlatformState, TENSION: CableTensions, CHATTER: String}
    from rosgraph_msgs.msg import Clock

    classes["/clock"] = Clock
    for topic, cls in classes.items():
        node.create_subscription(
            cls, topic, lambda raw, t=topic: received[t].append((time.monotonic(), raw)), qos, raw=True
        )
    player = subprocess.Popen(
        [
            PY,
            "-m",
            "cdpr_bringup.tools.bag_tools",
            "play",
            str(bag),
            "--rate",
            str(rate),
            "--clock",
            str(clock_hz),
            "--wait-for-subscribers",
            "60",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        stamps = [m.t_ns for m in recorded[STATE]]
        # /clock ticks: every clock period of the schedule up to the last message's due offset
        period_ns = round(1e9 / clock_hz)
        last_due = round(
            (max(m.t_ns for t in TYPES for m in recorded[t]) - min(m.t_ns for t in TYPES for m in recorded[t])) / rate
        )
        ticks = last_due // period_ns + 1
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not (
            player.poll() is not None
            and all(len(received[t]) >= len(recorded[t]) for t in TYPES)
            and len(received["/clock"]) >= ticks
        ):
            executor.spin_once(timeout_sec=0.01)
        rc, _out, err = finish(player, 10)
        assert rc == 0, err
    finally:
        if player.poll() is None:
            player.kill()
            player.wait()
        node.destroy_node()
        context.shutdown()
    for topic in TYPES:
        assert [raw for _, raw in received[topic]] == [m.raw for m in recorded[topic]], topic
    # timing, from the player's own clock (wall-clock lateness under load cannot fail it): the schedule
    # is the bag's log offsets divided by the rate (the last message due at last_due), and no message
    # went out before its due instant (a player without pacing takes ~0 s; 1x instead of 2x: twice
    # the schedule, which the pure test of due_offset_ns / clock_tick pins down)
    summary = re.search(
        r"published (\d+) messages .*\(scheduled ([\d.]+) s, taken ([\d.]+) s, at most ([\d.]+) ms late\)", err
    )
    assert summary, err
    count, scheduled, taken, late_ms = int(summary[1]), float(summary[2]), float(summary[3]), float(summary[4])
    print(f"\nplayback: scheduled {scheduled:.3f} s, taken {taken:.3f} s, at most {late_ms:.1f} ms late")
    assert count == sum(len(recorded[t]) for t in TYPES) == 320
    assert scheduled == pytest.approx(last_due * 1e-9, abs=1e-6)
    assert taken >= scheduled
    # /clock: the bag time of each tick of the schedule (exact), in order
    clocks = [deserialize_message(raw, Clock).clock for _, raw in received["/clock"]]
    values = [c.sec * 1_000_000_000 + c.nanosec for c in clocks]
    t0 = min(m.t_ns for t in TYPES for m in recorded[t])
    assert values == [t0 + round(k * period_ns * rate) for k in range(ticks)]
    assert values[0] == stamps[0] and values[-1] <= stamps[-1]


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_playback_schedule_is_the_bag_offsets_divided_by_the_rate():
    from cdpr_bringup.tools.bag_tools import clock_tick, due_offset_ns

    t0 = 1_700_000_000_123_456_789
    logged = [t0, t0 + 10_000_000, t0 + 10_000_001, t0 + 2_000_000_000]  # ns
    assert [due_offset_ns(t, t0, 2.0) for t in logged] == [0, 5_000_000, 5_000_000, 1_000_000_000]
    assert [due_offset_ns(t, t0, 0.5) for t in logged] == [0, 20_000_000, 20_000_002, 4_000_000_000]
    # a gap's due offset scales as 1 / rate, the order of the log is kept
    gaps = [due_offset_ns(b, t0, 4.0) - due_offset_ns(a, t0, 4.0) for a, b in pairwise(logged)]
    assert gaps == [2_500_000, 0, 497_500_000]
    # /clock at 50 Hz, rate 2: a tick every 20 ms of wall time carries 40 ms of bag time
    assert [clock_tick(k, 20_000_000, t0, 2.0) for k in range(3)] == [
        (0, t0),
        (20_000_000, t0 + 40_000_000),
        (40_000_000, t0 + 80_000_000),
    ]


# ---- topic tools --------------------------------------------------------------------------
@pytest.mark.ros
def test_topic_list_info_echo_hz_against_a_talker(procs):
    talker = procs.start(TALKER, "--rate", "50")
    wait_line(talker, "READY", 60)
    tool = ["-m", "cdpr_bringup.tools.topic_tools"]
    runs = {
        "list": procs.start(*tool, "list", "-t", "--spin-time", "4"),
        "info": procs.start(*tool, "info", CHATTER),
        "info_v": procs.start(*tool, "info", CHATTER, "--verbose"),  # nobody else subscribes it
        "echo": procs.start(*tool, "echo", STATE, "--once", "--timeout", "10"),
        "echo_rel": procs.start(
            *tool,
            "echo",
            "tension_cmd",
            "--count",
            "2",
            "--field",
            "tension",
            "--timeout",
            "10",
            "--ros-args",
            "-r",
            "__ns:=/cdpr",
        ),
        "hz": procs.start(*tool, "hz", STATE, "--window", "100", "--duration", "4"),
        "missing": procs.start(*tool, "echo", "/no/such/topic", "--spin-time", "0.5"),
    }
    results = {name: finish(proc, 60) for name, proc in runs.items()}
    for name, (rc, _out, err) in results.items():
        assert rc == (1 if name == "missing" else 0), f"{name}: {err}"
    listed = results["list"][1].splitlines()
    assert f"{STATE} [cdpr_msgs/msg/PlatformState]" in listed
    assert f"{TENSION} [cdpr_msgs/msg/CableTensions]" in listed
    assert f"{CHATTER} [std_msgs/msg/String]" in listed
    info = results["info"][1].splitlines()
    assert info == ["Type: std_msgs/msg/String", "Publisher count: 1", "Subscription count: 0"]
    verbose = results["info_v"][1]
    assert verbose.startswith("Type: std_msgs/msg/String\nPublisher count: 1\n")
    assert verbose.rstrip().endswith("Subscription count: 0")
    assert "Node name: bag_talker" in verbose and "Endpoint type: PUBLISHER" in verbose
    assert "Reliability: RELIABLE" in verbose and "Durability: TRANSIENT_LOCAL" in verbose
    echo = results["echo"][1]
    assert echo.rstrip().endswith("---") and echo.count("---") == 1
    doc = yaml.safe_load(echo.split("---")[0])
    assert list(doc) == ["header", "pose", "euler_zyx", "twist"]
    assert doc["header"]["frame_id"] == "world" and doc["pose"]["orientation"]["w"] == 1.0
    k = doc["pose"]["position"]["x"]
    assert float(k).is_integer() and doc["header"]["stamp"] == {
        "sec": int(k // 50),
        "nanosec": int(k % 50) * 20_000_000,
    }
    fields = [yaml.safe_load(part) for part in results["echo_rel"][1].split("---")[:2]]
    assert all(len(f) == 2 and f[1] == f[0] + 0.5 for f in fields)
    assert fields[1][0] == fields[0][0] + 2  # consecutive commands (every second step)
    rates = [line for line in results["hz"][1].splitlines() if line.startswith("average rate:")]
    assert len(rates) >= 2, results["hz"][1]
    # no latched burst: the talker's transient-local history (up to 1000 messages) delivered at once
    # reads as 10^4 Hz and more. The rate itself is wall clock (arrival times): a busy machine's late,
    # then bunched callbacks read as 146 Hz for this 50 Hz talker once, so it is not compared with 50;
    # the statistic's definition is tested on fixed stamps (test_rate_statistics_matches_...).
    assert all(0.0 < float(r.split(":")[1]) < 1000.0 for r in rates), rates
    assert "std dev:" in results["hz"][1] and "window: 100" in results["hz"][1]
    assert "Could not determine the type" in results["missing"][2]


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_rate_statistics_matches_ros2_topic_hz_definition():
    stamps = [0, 10, 30, 40, 60]  # periods 10, 20, 10, 20 ns
    rate, low, high, std, window = rate_statistics([s * 1_000_000 for s in stamps])
    assert (window, low, high) == (4, pytest.approx(0.010), pytest.approx(0.020))
    assert rate == pytest.approx(1 / 0.015) and std == pytest.approx(0.005)
    assert rate_statistics([5]) is None
