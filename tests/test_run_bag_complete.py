"""A lockstep bag is complete (docs/notes/s5-suite.md §3): every message of every contract topic.

The lockstep plant starts step 0 once `state` has its subscribers; the recorder subscribes to
`state` only after its subscriptions of the run's other publishers (recorder parameter
`await_publishers`, set by `cdpr run`) have matched, so nothing published after step 0 is lost to
discovery. Checked with a process per node and with every node in one container, for the topics
the plant does not publish (the ones found short on a loaded machine) and the plant's.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from shared_run import shared_run

from cdpr_bringup.orchestration.orchestrate import RunOptions, node_parameters
from cdpr_bringup.tools.bagio import read_messages
from cdpr_model.scenario import scenario_path

pytestmark = pytest.mark.ros  # node processes and DDS participants

DURATION = 3.0  # s of sim time: test_compose's runs (tests/helpers/shared_run.py)
PLANT_STEP_NS, CONTROL_STEP_NS = 10_000_000, 20_000_000  # reference scenario: 100 Hz plant, 50 Hz control
PLANT_RATE_TOPICS = ("state", "cable_states", "collision", "tension_bounds", "sim/wrap", "sim/external_wrench")
CONTROL_RATE_TOPICS = ("reference", "wrench_cmd", "controller_status", "tension_cmd")


def header_stamps(bag: Path, topic: str) -> list[int]:
    return [
        m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _t, _y, _l, m in read_messages(bag, [topic])
    ]


@pytest.mark.parametrize("compose", ["none", "all"])
def test_a_lockstep_bag_holds_every_message_of_every_topic(tmp_path_factory, compose):
    """The runs of test_compose with a process per node and with every node composed (made once
    per session)."""
    bag = (
        shared_run(tmp_path_factory, "reference", "--duration", str(DURATION), "--compose", compose, timeout=240)
        / "bag"
    )
    last = round(DURATION * 1e9)
    for topics, step in ((PLANT_RATE_TOPICS, PLANT_STEP_NS), (CONTROL_RATE_TOPICS, CONTROL_STEP_NS)):
        expected = list(range(0, last + 1, step))  # 301 at 100 Hz, 151 at 50 Hz: one per step, k = 0 included
        for topic in topics:
            assert header_stamps(bag, f"/cdpr/{topic}") == expected, f"/cdpr/{topic} (--compose {compose})"


def test_cdpr_run_gives_the_recorder_the_run_publishers_in_lockstep_only(tmp_path):
    scenario = str(scenario_path("reference").resolve())
    lockstep = node_parameters(RunOptions(scenario="reference", out=tmp_path), scenario)["recorder"]
    awaited = set(lockstep["await_publishers"])
    assert {"reference", "wrench_cmd", "controller_status", "tension_cmd", "collision", "tension_bounds"} <= awaited
    assert {"cable_states", "pose", "/clock"} <= awaited and "state" not in awaited
    realtime = node_parameters(RunOptions(scenario="reference", out=tmp_path, mode="realtime"), scenario)["recorder"]
    assert "await_publishers" not in realtime


def test_the_recorder_fails_naming_the_topic_without_a_publisher(tmp_path):
    """Lockstep, awaiting `reference` that nobody publishes: exit status 3 after start_timeout."""
    cmd = [sys.executable, "-m", "cdpr_bringup.orchestration.recorder_node", "--ros-args"]
    for param in (
        f"output:={tmp_path / 'bag'}",
        "mode:=lockstep",
        "await_publishers:=[reference]",
        "start_timeout:=1.0",
    ):
        cmd += ["-p", param]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 3, res.stderr[-2000:]
    assert "no publisher matched for /cdpr/reference" in res.stderr


def test_the_lockstep_recorder_subscribes_to_state_only_after_its_awaited_publishers_matched(tmp_path):
    """The mechanism itself, deterministic (no load needed): no `state` subscription while
    `reference` has no publisher; one once a reference publisher is matched."""
    from ros_harness import node_command, processes, ros_peer, spin_until

    from cdpr_common.node import publisher_qos
    from cdpr_msgs.msg import PlatformReference, PlatformState

    params = {"output": str(tmp_path / "bag"), "mode": "lockstep", "await_publishers": ["reference"]}
    with ros_peer() as (node, ex), processes(node_command("cdpr_bringup.orchestration.recorder_node", params)) as procs:
        state = node.create_publisher(PlatformState, "/cdpr/state", publisher_qos())
        assert spin_until(ex, lambda: node.count_subscribers("/cdpr/reference") >= 1, 120.0, procs), "no recorder"
        assert state.get_subscription_count() == 0, "state subscribed before reference had a publisher"
        assert node.count_subscribers("/cdpr/state") == 0
        reference = node.create_publisher(PlatformReference, "/cdpr/reference", publisher_qos())
        assert spin_until(ex, lambda: state.get_subscription_count() >= 1, 120.0, procs), "state never subscribed"
        assert reference.get_subscription_count() >= 1
