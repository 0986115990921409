"""Plant node over real DDS (issue 3): lockstep determinism, command validation, outputs."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import node_command, processes, ros_peer, spin_until
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from cdpr_common.messages import stamp_to_ns, tensions_to_msg
from cdpr_common.node import publisher_qos, subscriber_qos
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CableTensions, PlatformState, WrapState
from cdpr_sim.simulator import PlantSimulator

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

STEPS = 40  # plant steps (0.4 s)


def command_stream(k: int, hold: np.ndarray) -> np.ndarray:
    return hold + 2.0 * np.sin(0.3 * k + np.arange(8))


def run_lockstep(bad_commands: bool = False):
    """Drive a plant process as the allocator would; returns states, diagnostics and counts."""
    scenario = load_scenario("reference")
    hold = PlantSimulator(scenario).hold_tensions()
    states: dict[int, np.ndarray] = {}
    seen = {"wrap": 0, "cables": 0, "clock": 0, "markers": 0}
    diags: list = []
    params = {"scenario": "reference", "mode": "lockstep", "duration": STEPS * 0.01, "expected_state_subscribers": 1}
    with ros_peer() as (node, ex), processes(node_command("cdpr_sim.plant_node", params)) as procs:
        pub = node.create_publisher(CableTensions, "/cdpr/tension_cmd", publisher_qos())

        def on_state(msg):
            stamp = stamp_to_ns(msg.header.stamp)
            e, p, t = msg.euler_zyx, msg.pose.position, msg.twist
            states[stamp] = np.array(
                [
                    p.x,
                    p.y,
                    p.z,
                    e.x,
                    e.y,
                    e.z,
                    t.linear.x,
                    t.linear.y,
                    t.linear.z,
                    t.angular.x,
                    t.angular.y,
                    t.angular.z,
                ]
            )
            k = round(stamp / 1e7)
            if k % 2 == 0:
                if bad_commands:
                    pub.publish(tensions_to_msg(np.full(7, 10.0), stamp))  # wrong size
                    bad = command_stream(k, hold)
                    bad[3] = float("nan")
                    pub.publish(tensions_to_msg(bad, stamp))  # non-finite
                pub.publish(tensions_to_msg(command_stream(k, hold), stamp))

        qos = subscriber_qos("lockstep")
        node.create_subscription(PlatformState, "/cdpr/state", on_state, qos)
        node.create_subscription(WrapState, "/cdpr/sim/wrap", lambda m: seen.__setitem__("wrap", seen["wrap"] + 1), qos)
        node.create_subscription(
            JointState, "/cdpr/cable_states", lambda m: seen.__setitem__("cables", seen["cables"] + 1), qos
        )
        node.create_subscription(Clock, "/clock", lambda m: seen.__setitem__("clock", seen["clock"] + 1), qos)
        node.create_subscription(
            MarkerArray, "/cdpr/markers", lambda m: seen.__setitem__("markers", seen["markers"] + 1), 10
        )
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        assert spin_until(ex, lambda: procs[0].poll() is not None, 60.0), "plant did not finish"
        assert procs[0].returncode == 0, procs[0].stderr.read().decode()
        spin_until(ex, lambda: len(states) > STEPS, 2.0)
    return states, seen, diags


def test_lockstep_runs_are_identical_and_match_the_core():
    first, seen, _ = run_lockstep()
    second, _, _ = run_lockstep()
    assert sorted(first) == [k * 10_000_000 for k in range(STEPS + 1)]
    assert all(np.array_equal(first[s], second[s]) for s in first)
    assert seen["wrap"] == seen["cables"] == STEPS + 1 and seen["clock"] >= STEPS + 1 and seen["markers"] >= 4
    sim = PlantSimulator(load_scenario("reference"))
    hold = sim.hold_tensions()
    for k in range(STEPS):
        if k % 2 == 0:
            cmd = command_stream(k, hold)
        sim.step(cmd)
    np.testing.assert_array_equal(first[STEPS * 10_000_000], sim.state)


def test_malformed_commands_are_rejected_counted_and_never_applied():
    good, _, _ = run_lockstep()
    states, _, diags = run_lockstep(bad_commands=True)
    assert sorted(states) == sorted(good) == [k * 10_000_000 for k in range(STEPS + 1)]  # every step ran
    assert all(np.array_equal(good[s], states[s]) for s in good), "a bad command changed the motion"
    values = {kv.key: kv.value for d in diags for st in d.status if st.name == "/cdpr/plant" for kv in st.values}
    assert int(values.get("rejected.tension_cmd", 0)) > 0


def test_bad_parameter_stops_the_node_naming_it():
    res = subprocess.run(node_command("cdpr_sim.plant_node", {"mode": "fast"}), capture_output=True, timeout=30)
    assert res.returncode == 2
    assert b"mode" in res.stderr
    res = subprocess.run(node_command("cdpr_sim.plant_node", {"substeps": 0}), capture_output=True, timeout=30)
    assert res.returncode == 2 and b"substeps" in res.stderr


def test_a_realtime_run_waits_for_its_peers_and_fails_naming_them_when_they_never_come():
    """A realtime run (stop_at_end, expected_nodes given: what `cdpr run` starts) starts its clock
    only once its stack is matched (a controller discovered late on a loaded machine once missed a
    whole 6 s run); without peers it exits 3 after start_timeout, naming what it waited for."""
    params = {
        "scenario": "free",
        "mode": "realtime",
        "duration": 1.0,
        "stop_at_end": True,
        "expected_state_subscribers": 0,
        "expected_nodes": ["nobody_here"],
        "start_timeout": 2.0,
    }
    res = subprocess.run(node_command("cdpr_sim.plant_node", params), capture_output=True, text=True, timeout=120)
    assert res.returncode == 3, res.stderr[-2000:]
    assert "realtime start timed out after 2 s waiting for" in res.stderr, res.stderr[-2000:]
    assert "run complete" not in res.stderr  # it never ran
