"""The PID-QP's feedback saturation through the real controller and allocator nodes over DDS
(lockstep): with control.yaml `pid.feedback_saturation: true`, a platform 115 mm behind its
reference (the stall's jump) gets the core's saturated wrench on `wrench_cmd`, the allocator (the
contract's least-squares fallback) produces it exactly on `tension_cmd`, and /diagnostics counts
the saturated ticks and reports the last s*."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from ros_graph import diagnostics_values, graph_ready, keep_by_stamp
from ros_harness import node_command, processes, ros_peer, spin_until

from cdpr_common.messages import bounds_to_msg, state_to_msg, wrench_from_msg
from cdpr_common.node import publisher_qos, subscriber_qos
from cdpr_control.allocator import ALLOCATION_EXACT, TensionAllocator
from cdpr_control.controllers import bundled_control_config, controller_step, load_control_config, make_controller
from cdpr_control.trajectory import Trajectory
from cdpr_model.scenario import load_scenario
from cdpr_model.types import straight_geometry
from cdpr_msgs.msg import CableTensions, PlatformState, TensionBounds

pytestmark = pytest.mark.ros  # starts DDS participants / node processes

SCENARIO = load_scenario("free")
ROBOT = SCENARIO.robot
PERIOD_NS = 10_000_000
TICKS = (0, 2, 4)  # control ticks (plant steps k)
JUMP = np.array([0.115, 0.0, 0.0])  # m, the platform behind its reference


def plant_state(k: int) -> np.ndarray:
    y, v, _ = Trajectory.from_scenario(SCENARIO).sample(k * 0.01)
    x = np.concatenate((y, v))
    x[:3] -= JUMP
    return x


def test_the_nodes_command_the_saturated_wrench_and_report_it(tmp_path: Path):
    data = yaml.safe_load(bundled_control_config().read_text())
    data["pid"]["feedback_saturation"] = True
    config_file = tmp_path / "control.yaml"
    config_file.write_text(yaml.safe_dump(data))
    config = load_control_config(config_file)
    # the in-process core on the same inputs
    controller = make_controller("pid", ROBOT, config)
    allocator = TensionAllocator.for_robot(ROBOT, config.allocator)
    assert allocator.hold_wrench is None  # the least-squares fallback
    trajectory = Trajectory.from_scenario(SCENARIO)
    expected = {}
    for k in TICKS:
        x, lower, upper = plant_state(k), ROBOT.tension_min, ROBOT.tension_max
        step = controller_step(controller, ROBOT, trajectory, k * PERIOD_NS / 1e9, x, lower, upper)
        allocation = allocator.allocate_at(ROBOT, x, step.output.wrench, lower, upper)
        expected[k * PERIOD_NS] = (step.output, allocation)
    assert all(out.fallback == "feedback_scaled" and 0.0 < out.feedback_scale < 1.0 for out, _ in expected.values())
    assert all(allocation.status == ALLOCATION_EXACT for _, allocation in expected.values())

    params = {"scenario": "free", "mode": "lockstep", "config": str(config_file)}
    wrenches: dict[int, np.ndarray] = {}
    tensions: dict[int, np.ndarray] = {}
    diags: list = []
    with (
        ros_peer("pid_saturation_peer") as (node, ex),
        processes(
            node_command("cdpr_control.controller_node", {**params, "controller": "pid"}),
            node_command("cdpr_control.allocator_node", params),
        ) as procs,
    ):
        qos = subscriber_qos("lockstep")
        keep_by_stamp(node, WrenchStamped, "/cdpr/wrench_cmd", wrenches, qos, lambda m: wrench_from_msg(m.wrench))
        keep_by_stamp(node, CableTensions, "/cdpr/tension_cmd", tensions, qos, lambda m: np.array(m.tension))
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        pub_state = node.create_publisher(PlatformState, "/cdpr/state", publisher_qos())
        pub_bounds = node.create_publisher(TensionBounds, "/cdpr/tension_bounds", publisher_qos())
        ready = graph_ready(node, matched={pub_state: 2, pub_bounds: 2}, subscribers={"/cdpr/wrench_cmd": 2})
        assert spin_until(ex, ready, 30.0, procs), "nodes did not come up"
        for k in TICKS:
            stamp = k * PERIOD_NS
            pub_state.publish(state_to_msg(plant_state(k), stamp))
            pub_bounds.publish(
                bounds_to_msg(ROBOT.tension_min, ROBOT.tension_max, stamp, 0, TensionBounds.NOMINAL, 0.0)
            )

        def reported() -> bool:
            values = diagnostics_values(diags, "/cdpr/controller")
            return int(values.get("count.fallback.feedback_scaled", 0)) >= len(TICKS)

        assert spin_until(ex, lambda: set(tensions) >= set(expected) and reported(), 20.0, procs), (
            sorted(tensions),
            diagnostics_values(diags, "/cdpr/controller"),
        )
    values = diagnostics_values(diags, "/cdpr/controller")
    last_out, _ = expected[max(expected)]
    assert values["last_feedback_scale"] == f"{last_out.feedback_scale:.6f}"
    for stamp, (out, allocation) in expected.items():
        np.testing.assert_array_equal(wrenches[stamp], out.wrench)  # the core's saturated wrench, bit for bit
        np.testing.assert_array_equal(tensions[stamp], allocation.tensions)
        W = straight_geometry(ROBOT, plant_state(stamp // PERIOD_NS)).wrench_matrix
        assert np.linalg.norm(W @ tensions[stamp] - out.wrench) <= config.allocator.wrench_tolerance  # exact
