"""`cdpr run --compose` (issue 16): the stack's nodes in one node container (cdpr_common.container:
one process, one executor) give the same run as a process per node.

- Lockstep runs with the control nodes composed (control), the plant too (control_plant), and every
  node (all, the recorder too) record the same messages (decoded, every field but the wall-clock
  `solve_time`) with the same log times as a run with every node in its own process; the same
  topics, the same node names on /diagnostics.
- A bad parameter of one composed node stops the container with exit status 2 naming the node and
  the parameter; `cdpr run` fails naming the container, its nodes and the message.
- SIGINT of a composed run leaves a readable partial bag and no process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from cli import cdpr, run_args
from shared_run import shared_run

from cdpr_bringup.tools.bagio import read_bag, read_messages

pytestmark = pytest.mark.ros  # node processes and DDS participants

DURATION = "3.0"  # s of sim time: 301 states, 151 commands, the contact starts inside it
COMPARED = (
    "/cdpr/state",
    "/cdpr/cable_states",
    "/cdpr/collision",
    "/cdpr/tension_bounds",
    "/cdpr/reference",
    "/cdpr/wrench_cmd",
    "/cdpr/controller_status",
    "/cdpr/tension_cmd",
    "/cdpr/sim/wrap",
    "/cdpr/sim/external_wrench",
    "/clock",
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """compose -> run directory; the `none` and `all` runs are test_run_bag_complete's too, made
    once per session (tests/helpers/shared_run.py)."""
    return {
        compose: shared_run(tmp_path_factory, "reference", "--duration", DURATION, "--compose", compose, timeout=240)
        for compose in ("none", "control", "control_plant", "all")
    }


def decoded(bag: Path, topic: str) -> list[tuple[int, object]]:
    """(log time, rclpy message) of a topic (rclpy leaves CDR padding uninitialised: the raw bytes
    are not compared); ControllerStatus.solve_time (wall clock) set to 0."""
    from rclpy.serialization import deserialize_message

    from cdpr_bringup.tools.topic_tools import message_class

    out = []
    for _topic, msgtype, t, raw in read_bag(bag, [topic]):
        msg = deserialize_message(bytes(raw), message_class(msgtype))
        if hasattr(msg, "solve_time"):
            msg.solve_time = 0.0
        out.append((t, msg))
    return out


@pytest.mark.parametrize("compose", ["control", "control_plant", "all"])
def test_a_composed_lockstep_run_equals_the_run_with_a_process_per_node(runs, compose):
    separate, composed = runs["none"] / "bag", runs[compose] / "bag"
    for topic in COMPARED:
        first, second = decoded(separate, topic), decoded(composed, topic)
        assert len(first) > 100, topic
        assert first == second, f"{topic}: --compose {compose} differs from separate processes"
    topics = lambda bag: {(t, y) for t, y, *_ in read_bag(bag)}  # noqa: E731
    assert topics(composed) == topics(separate)
    reporters = lambda bag: {s.name for *_, m in read_messages(bag, ["/diagnostics"]) for s in m.status}  # noqa: E731
    assert (
        reporters(composed)
        == reporters(separate)
        >= {
            "/cdpr/collision_detector",
            "/cdpr/tension_manager",
            "/cdpr/controller",
            "/cdpr/allocator",
            "/cdpr/plant",
            "/cdpr/recorder",
        }
    )


def test_a_composed_run_keeps_a_log_and_a_params_file_per_node(runs):
    config = yaml.safe_load((runs["control_plant"] / "config.yaml").read_text())
    composed = ["collision_detector", "tension_manager", "controller", "allocator", "plant"]
    assert config["processes"] == {"recorder": ["recorder"], "container": composed}
    assert config["options"]["compose"] == "control_plant"
    logs = runs["control_plant"] / "logs"
    for name in composed:
        assert (logs / f"{name}.log").resolve() == (logs / "container.log").resolve(), name
        assert (runs["control_plant"] / "params" / f"{name}.yaml").is_file(), name
    assert "run complete" in (logs / "plant.log").read_text()
    assert "allocator ready" in (logs / "allocator.log").read_text()
    assert not (logs / "recorder.log").is_symlink()
    inside = yaml.safe_load((runs["all"] / "config.yaml").read_text())["processes"]
    assert inside == {"container": ["recorder", *composed]}
    assert (runs["all"] / "logs" / "recorder.log").is_symlink()


def _container_command(params: dict[str, Path]) -> list[str]:
    nodes = {
        "controller": "cdpr_control.controller_node:ControllerNode",
        "allocator": "cdpr_control.allocator_node:AllocatorNode",
    }
    words = [w for name, plugin in nodes.items() for w in ("--node", name, plugin, str(params[name]))]
    return [sys.executable, "-m", "cdpr_common.container", "--name", "pair", *words]


def test_a_bad_parameter_of_one_composed_node_stops_the_container_with_status_2(tmp_path):
    params = {}
    for name, extra in (("controller", {"controler": "pid"}), ("allocator", {})):
        params[name] = tmp_path / f"{name}.yaml"
        values = {"scenario": "reference", "mode": "lockstep", **extra}
        params[name].write_text(yaml.safe_dump({"/**": {"ros__parameters": values}}))
    res = subprocess.run(_container_command(params), capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "node 'controller'" in res.stderr and "'controler'" in res.stderr and "'controller'" in res.stderr
    # a bad value (not only an unknown name) of the second node
    params["controller"].write_text(yaml.safe_dump({"/**": {"ros__parameters": {"mode": "lockstep"}}}))
    params["allocator"].write_text(yaml.safe_dump({"/**": {"ros__parameters": {"mode": "fast"}}}))
    res = subprocess.run(_container_command(params), capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "node 'allocator'" in res.stderr and "'mode'" in res.stderr and "fast" in res.stderr


def test_cdpr_run_names_the_composed_node_with_a_bad_parameter(tmp_path):
    out = tmp_path / "bad"
    res = cdpr(*run_args("reference", out, "--compose", "control", "--param", "tension_manager:ramp_tme=2.0"))
    assert res.returncode == 1
    assert "container 'container' (nodes collision_detector, tension_manager" in res.stderr
    assert "exit status 2" in res.stderr and "node 'tension_manager'" in res.stderr and "'ramp_tme'" in res.stderr


def test_sigint_of_a_composed_run_leaves_a_readable_partial_bag(tmp_path):
    from ros_harness import ros_peer, spin_until

    from cdpr_common.node import subscriber_qos
    from cdpr_msgs.msg import PlatformState

    out = tmp_path / "interrupted"
    domain = ["--domain", os.environ["ROS_DOMAIN_ID"], "--network", "subnet"]  # this test's domain: it watches
    command = [sys.executable, "-m", "cdpr_bringup", *run_args("reference", out, "--compose", "all", *domain)]
    command += ["--duration", "60"]  # long enough to be under way whatever the machine's speed
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    seen = []
    with ros_peer("compose_sigint_watch") as (node, ex):
        node.create_subscription(PlatformState, "/cdpr/state", lambda m: seen.append(1), subscriber_qos("lockstep"))
        running = spin_until(ex, lambda: any((out / "bag").glob("*.mcap")) and len(seen) >= 200, 120.0, [proc])
    assert running, f"run not under way: {len(seen)} states seen"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()[-2000:]
    states = [m.header.stamp for *_, m in read_messages(out / "bag", ["/cdpr/state"])]
    assert 0 < len(states) < 6001, err.decode()[-2000:]  # a part of the 60 s run, readable
    assert (out / "bag" / "metadata.yaml").is_file()
    leftover = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", "stray processes: " + leftover.stdout
