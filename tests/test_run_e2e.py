"""`cdpr run` end to end (issues 4, 6): every node a separate process over DDS, MCAP bag.

One module-scoped pair of lockstep runs of the reference scenario serves several checks:
message counts and stamps, determinism, equality with the in-process closed loop, replay of the
recorded states into a fresh controller node.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from cli import bag_play_command, cdpr, recorded_count

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_bringup.tools.bagio import read_bag, read_messages
from cdpr_model.scenario import load_scenario

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

PLANT_TOPICS = [
    "/cdpr/state",
    "/cdpr/cable_states",
    "/cdpr/tension_bounds",
    "/cdpr/collision",
    "/cdpr/sim/wrap",
    "/cdpr/sim/external_wrench",
    "/clock",
]
CONTROL_TOPICS = ["/cdpr/reference", "/cdpr/wrench_cmd", "/cdpr/controller_status", "/cdpr/tension_cmd"]
STEPS = 912


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    out = []
    for name in ("a", "b"):
        res = cdpr("run", "reference", "--out", str(base / name), "--quiet", timeout=240)
        assert res.returncode == 0, res.stderr[-3000:]
        out.append(base / name)
    return out


def stamps_by_topic(bag: Path) -> dict[str, list[int]]:
    out = defaultdict(list)
    for topic, _type, _t, msg in read_messages(bag, PLANT_TOPICS[:-1] + CONTROL_TOPICS):
        out[topic].append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    return out


@pytest.mark.workers  # lockstep, no wall-clock assertion: first stage (tests/conftest.py)
def test_bag_has_every_topic_with_the_expected_counts_and_stamps(runs):
    bag = runs[0] / "bag"
    topics = {t for t, *_ in read_bag(bag)}
    assert set(PLANT_TOPICS + CONTROL_TOPICS + ["/diagnostics", "/cdpr/markers"]) <= topics
    stamps = stamps_by_topic(bag)
    plant = [k * 10_000_000 for k in range(STEPS + 1)]
    control = plant[::2]
    for topic in PLANT_TOPICS[:-1]:
        assert stamps[topic] == plant, topic  # one per 10 ms, monotonic, nothing lost
    for topic in CONTROL_TOPICS:
        assert stamps[topic] == control, topic  # one per 20 ms, stamped with the state's stamp
    assert (runs[0] / "metrics.json").is_file() and (runs[0] / "config.yaml").is_file()


@pytest.mark.workers  # lockstep, no wall-clock assertion: first stage (tests/conftest.py)
def test_two_lockstep_runs_are_identical(runs):
    """Decoded messages and log times are equal (rclpy does not zero CDR padding bytes, so the
    raw bytes are not compared)."""
    from rclpy.serialization import deserialize_message

    from cdpr_bringup.tools.topic_tools import message_class

    def decoded(bag, topic):
        return [(t, deserialize_message(bytes(r), message_class(y))) for _tp, y, t, r in read_bag(bag, [topic])]

    for topic in (
        "/cdpr/state",
        "/cdpr/tension_cmd",
        "/cdpr/wrench_cmd",
        "/cdpr/tension_bounds",
        "/cdpr/collision",
        "/cdpr/cable_states",
        "/cdpr/sim/wrap",
        "/cdpr/reference",
    ):
        first, second = decoded(runs[0] / "bag", topic), decoded(runs[1] / "bag", topic)
        assert len(first) > 400 and first == second, topic


@pytest.mark.workers  # lockstep, no wall-clock assertion: first stage (tests/conftest.py)
def test_in_process_closed_loop_gives_the_same_numbers(runs):
    rec = ClosedLoop(load_scenario("reference"), "res_iss_clf_qp").run().arrays()
    cmds, states = {}, {}
    for topic, _y, _t, msg in read_messages(runs[0] / "bag", ["/cdpr/tension_cmd", "/cdpr/state"]):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if topic == "/cdpr/tension_cmd":
            cmds[stamp] = np.asarray(msg.tension)
        else:
            p, e = msg.pose.position, msg.euler_zyx
            states[stamp] = np.array([p.x, p.y, p.z, e.x, e.y, e.z])
    np.testing.assert_allclose(np.array([cmds[k] for k in sorted(cmds)]), rec["command"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([states[k] for k in sorted(states)]), rec["state"][:, :6], rtol=0, atol=1e-9)


@pytest.mark.workers  # lockstep, no wall-clock assertion: first stage (tests/conftest.py)
def test_recorded_states_replayed_into_a_fresh_controller_reproduce_wrench_cmd(runs, tmp_path):
    """Play state + tension_bounds (+ /clock) from the bag into a new controller process; its
    wrench_cmd must equal the recorded one bit for bit."""
    from geometry_msgs.msg import WrenchStamped
    from ros_harness import node_command, processes, ros_peer, spin_until

    from cdpr_common.node import subscriber_qos

    recorded = {}
    for _tp, _y, _t, raw in read_bag(runs[0] / "bag", ["/cdpr/wrench_cmd"]):
        recorded[_t] = bytes(raw)
    got = {}
    with ros_peer("replay_listener") as (node, ex):
        node.create_subscription(
            WrenchStamped,
            "/cdpr/wrench_cmd",
            lambda raw: got.__setitem__(len(got), bytes(raw)),
            subscriber_qos("lockstep"),
            raw=True,
        )
        ctrl = node_command(
            "cdpr_control.controller_node",
            {"scenario": "reference", "mode": "lockstep", "use_sim_time": True, "controller": "res_iss_clf_qp"},
        )
        # 5 x bag time (was 20): the comparison is rate-free; at 2 kHz of states a busy machine lost
        # wrench_cmd samples (378 of 457 in 30 s with -n 2 at load ~7)
        play = bag_play_command(runs[0] / "bag", rate=5, topics=("/cdpr/state", "/cdpr/tension_bounds", "/clock"))
        with processes(ctrl) as procs:
            # the controller process is up once its wrench_cmd publisher is discovered; the player then
            # waits until each of its publishers has a subscriber (--wait-for-subscribers)
            assert spin_until(ex, lambda: node.count_publishers("/cdpr/wrench_cmd") > 0, 60.0, procs), (
                "controller not up"
            )
            player = subprocess.run(play, capture_output=True, text=True, timeout=120)
            assert player.returncode == 0, player.stderr[-2000:]
            assert spin_until(ex, lambda: len(got) >= len(recorded), 30.0, procs), f"{len(got)} of {len(recorded)}"
    from rclpy.serialization import deserialize_message

    decode = lambda raw: deserialize_message(raw, WrenchStamped)  # noqa: E731 (padding bytes may differ)
    assert [decode(got[i]) for i in range(len(got))] == [decode(recorded[k]) for k in sorted(recorded)]


def test_sigint_mid_run_leaves_a_readable_bag_and_no_stray_processes(tmp_path):
    from ros_harness import ros_peer, spin_until

    from cdpr_common.node import subscriber_qos
    from cdpr_msgs.msg import PlatformState

    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cdpr_bringup",
            "run",
            "reference",
            "--out",
            str(out),
            "--quiet",
            "--mode",
            "realtime",
            "--domain",
            os.environ["ROS_DOMAIN_ID"],
            "--network",
            "subnet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    bag = out / "bag"
    seen = []
    with ros_peer("sigint_watch") as (
        node,
        ex,
    ):  # the run is in this test's ROS domain (--domain, the test's discovery settings)
        node.create_subscription(PlatformState, "/cdpr/state", lambda m: seen.append(1), subscriber_qos("realtime"))
        # mid-run: the stack has published a few hundred states and more than 50 of them are on disk
        # (the recorder flushes every 0.5 s; its subscriptions match the plant on their own time: under
        # load, seen after the test's own subscriber had 200 states, with none recorded yet)
        running = spin_until(ex, lambda: len(seen) >= 200 and recorded_count(bag) > 50, 120.0, [proc])
    assert running, f"run not under way: bag files {list(bag.glob('*'))}, {len(seen)} states seen"
    before = recorded_count(bag)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    states = [1 for topic, *_ in read_bag(bag, ["/cdpr/state"])]
    assert len(states) >= before, err.decode()[-2000:]  # the closed bag keeps what was on disk, readable
    leftover = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", "stray processes: " + leftover.stdout


@pytest.mark.workers  # lockstep, no wall-clock assertion: first stage (tests/conftest.py)
def test_lockstep_managed_run_has_no_applied_excess(runs):
    """Held-interval bound over ROS: no applied tension above the bound of its plant step."""
    import json

    metrics = json.loads((runs[0] / "metrics.json").read_text())
    assert metrics["applied_max_excess_n"] == 0.0 and metrics["applied_violations"] == 0, metrics
