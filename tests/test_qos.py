"""QoS (issue 15): `topic echo --once/--count` print the newest samples of a transient-local topic
(not the oldest of its backlog); realtime nodes accept a driver publishing state with the
sensor-data profile (best effort); bags store the publishers' QoS in metadata.yaml as rosbag2
does (offered_qos_profiles) and `cdpr bag play` publishes with it."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from cli import bag_play_command
from ros_harness import node_command, processes, ros_peer, spin_until

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

NS = 1_000_000_000


def _stamp(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _echo(*args: str) -> list[int]:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "cdpr_bringup",
            "topic",
            "echo",
            "/cdpr/state",
            *args,
            "--field",
            "header.stamp",
            "--timeout",
            "60",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    docs = [d for d in yaml.safe_load_all(res.stdout) if d]
    return [d["sec"] * NS + d["nanosec"] for d in docs]


@pytest.mark.workers  # functional (newer than a received sample; readiness waits only): first stage
def test_echo_once_and_count_print_the_newest_samples():
    from cdpr_msgs.msg import PlatformState

    plant = node_command("cdpr_sim.plant_node", {"scenario": "free", "mode": "realtime", "marker_decimation": 1000})
    with processes(plant) as procs, ros_peer("echo_probe") as (node, executor):
        stamps: list[int] = []
        node.create_subscription(PlatformState, "/cdpr/state", lambda m: stamps.append(_stamp(m)), 100)
        # 3 s of history in the plant's transient-local backlog (depth 1000 = 10 s at 100 Hz)
        assert spin_until(executor, lambda: len(stamps) > 1 and stamps[-1] - stamps[0] > 3 * NS, 60, procs)
        before = stamps[-1]
        (once,) = _echo("--once")
        assert once > before, f"--once printed a sample {(before - once) / NS:.2f} s older than the newest"
        three = _echo("--count", "3")
        assert len(three) == 3 and three[0] > before and np.all(np.diff(three) > 0)
        assert procs[0].poll() is None


def test_realtime_nodes_accept_a_sensor_data_state_publisher():
    from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data

    from cdpr_common.messages import state_to_msg
    from cdpr_common.node import publisher_qos
    from cdpr_model.scenario import load_scenario
    from cdpr_msgs.msg import CableTensions, PlatformState, TensionBounds

    scenario = load_scenario("free")
    robot = scenario.robot
    stack = [
        node_command(m, {"scenario": "free", "mode": "realtime"})
        for m in (
            "cdpr_control.controller_node",
            "cdpr_control.allocator_node",
            "cdpr_collision.detector_node",
            "cdpr_collision.manager_node",
        )
    ]
    with processes(*stack) as procs, ros_peer("sensor_driver") as (node, executor):
        pub_state = node.create_publisher(PlatformState, "/cdpr/state", qos_profile_sensor_data)  # a driver's profile
        pub_bounds = node.create_publisher(TensionBounds, "/cdpr/tension_bounds", publisher_qos())
        sent: set[int] = set()
        commands: list[int] = []
        node.create_subscription(CableTensions, "/cdpr/tension_cmd", lambda m: commands.append(_stamp(m)), 100)
        state = np.zeros(12)
        state[0:3] = scenario.start_position

        def publish() -> None:
            stamp = time.time_ns()
            stamp -= stamp % (10 * 1_000_000)
            bounds = TensionBounds(lower=robot.tension_min.tolist(), upper=robot.tension_max.tolist())
            bounds.header.stamp.sec, bounds.header.stamp.nanosec = divmod(stamp, NS)
            pub_bounds.publish(bounds)
            pub_state.publish(state_to_msg(state, stamp))
            sent.add(stamp)

        node.create_timer(0.01, publish)
        assert spin_until(executor, lambda: len(set(commands) & sent) >= 20, 90, procs), (
            f"{len(commands)} tension commands, none computed from the best-effort states"
        )
        stack_nodes = {"controller", "allocator", "collision_detector", "tension_manager"}
        assert spin_until(
            executor,
            lambda: stack_nodes <= {s.node_name for s in node.get_subscriptions_info_by_topic("/cdpr/state")},
            60,
            procs,
        )
        subscribers = node.get_subscriptions_info_by_topic("/cdpr/state")
        names = {s.node_name for s in subscribers} & stack_nodes
        assert all(
            s.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for s in subscribers if s.node_name in names
        )


@pytest.mark.workers  # QoS metadata and endpoints (readiness waits only): first stage
def test_bag_records_offered_qos_and_play_restores_it(tmp_path):
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data

    from cdpr_common.messages import state_to_msg
    from cdpr_common.node import publisher_qos
    from cdpr_msgs.msg import PlatformState, TensionBounds

    bag = tmp_path / "qos_bag"
    recorder = node_command(
        "cdpr_bringup.orchestration.recorder_node",
        {"output": str(bag), "mode": "realtime", "topics": ["state", "tension_bounds"]},
    )
    with processes(recorder) as procs, ros_peer("qos_source") as (node, executor):
        pub_state = node.create_publisher(PlatformState, "/cdpr/state", qos_profile_sensor_data)
        pub_bounds = node.create_publisher(TensionBounds, "/cdpr/tension_bounds", publisher_qos())
        assert spin_until(
            executor,
            lambda: pub_state.get_subscription_count() >= 1 and pub_bounds.get_subscription_count() >= 1,
            60,
            procs,
        )
        for k in range(30):
            pub_state.publish(state_to_msg(np.zeros(12), (k + 1) * 10_000_000))
            pub_bounds.publish(TensionBounds(lower=[1.0] * 8, upper=[100.0] * 8))
            spin_until(executor, lambda: False, 0.01)
        spin_until(executor, lambda: False, 0.5)
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    offered = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
        for t in metadata["topics_with_message_count"]
    }
    (state_qos,) = offered["/cdpr/state"]
    (bounds_qos,) = offered["/cdpr/tension_bounds"]
    assert (state_qos["reliability"], state_qos["durability"]) == ("best_effort", "volatile")
    assert (bounds_qos["reliability"], bounds_qos["durability"]) == ("reliable", "transient_local")
    assert {
        "history",
        "depth",
        "deadline",
        "lifespan",
        "liveliness",
        "liveliness_lease_duration",
        "avoid_ros_namespace_conventions",
    } <= set(state_qos)

    # the player waits for a subscriber on each topic before it publishes (and exits when done), so
    # its publishers are there to be inspected however long discovery takes on a busy machine
    play = bag_play_command(bag, rate=0.2)
    with processes(play) as procs, ros_peer("qos_probe") as (node, executor):
        for topic, msg_type in (("/cdpr/state", PlatformState), ("/cdpr/tension_bounds", TensionBounds)):
            node.create_subscription(msg_type, topic, lambda _m: None, qos_profile_sensor_data)  # matches any offer

        def player_endpoints():
            found = {}
            for topic in ("/cdpr/state", "/cdpr/tension_bounds"):
                pubs = [p for p in node.get_publishers_info_by_topic(topic) if p.node_name.startswith("_cdpr")]
                if pubs:
                    found[topic] = pubs[0].qos_profile
            return found

        assert spin_until(executor, lambda: len(player_endpoints()) == 2, 60, procs)
        found = player_endpoints()
    assert found["/cdpr/state"].reliability == ReliabilityPolicy.BEST_EFFORT
    assert found["/cdpr/state"].durability == DurabilityPolicy.VOLATILE
    assert found["/cdpr/tension_bounds"].reliability == ReliabilityPolicy.RELIABLE
    assert found["/cdpr/tension_bounds"].durability == DurabilityPolicy.TRANSIENT_LOCAL
