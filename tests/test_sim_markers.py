"""The plant's markers as CDR bytes (cdpr_sim.markers.marker_array_cdr): what rclpy's serialize_message
writes for the MarkerArray message object with the same content (same length, same bytes but for
the padding, which rclpy leaves uninitialised; decoding gives the equal message), on the
reference scenario wrapped and unwrapped, without an obstacle, and for straight cable paths."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_model.scenario import load_scenario
from cdpr_sim.backends import SimBackend
from cdpr_sim.markers import frame_edges, marker_array_cdr, quaternion_z_to, quaternion_z_to_cached, tension_colour
from cdpr_sim.plant_node import marker_array_msg, marker_specs


def _specs(backend: SimBackend, straight: bool = False):
    sim = backend.sim
    robot = sim.scenario.robot
    meas = backend.read()
    paths = (
        [np.vstack((robot.exit_points[i], sim.anchors_world()[i])) for i in range(robot.cable_count)]
        if straight
        else backend.cable_paths()
    )
    frame = frame_edges(robot.frame_bounds).ravel().tolist()
    return marker_specs(robot, meas.state, meas.tensions, paths, sim.obstacle_at(sim.time), frame), sim


@pytest.mark.parametrize(
    ("scenario", "steps", "straight"), [("reference", 470, False), ("reference", 0, True), ("free", 50, False)]
)
def test_marker_cdr_is_serialize_message(scenario: str, steps: int, straight: bool) -> None:
    sc = load_scenario(scenario)
    backend = SimBackend(sc)
    backend.start()
    commands = ClosedLoop(sc).run(steps=steps).command if steps else []  # the closed loop's, replayed
    for k in range(steps):
        backend.write_tensions(commands[k // sc.control_decimation])
        backend.step(backend.sim.dt)
    specs, sim = _specs(backend, straight)
    if scenario == "reference" and steps:
        assert sim.memory.side.any(), "expected a wrapped cable (a helix of many points)"
    stamp = 1_234_567_890_123
    raw = marker_array_cdr(specs, stamp)
    msg = marker_array_msg(specs, stamp)
    back = deserialize_message(raw, MarkerArray)
    assert back == deserialize_message(serialize_message(msg), MarkerArray)  # (colours: float32 both)
    assert len(raw) == len(serialize_message(msg))
    assert [m.ns for m in back.markers][:2] == ["frame", "cables"]
    assert len(back.markers) == 1 + sim.scenario.robot.cable_count + 1 + (sim.scenario.obstacle is not None)
    assert back.markers[0].header.stamp.sec == 1234 and back.markers[0].header.stamp.nanosec == 567_890_123


def test_marker_cdr_empty_and_colours() -> None:
    assert marker_array_cdr([], 0) == serialize_message(MarkerArray())  # no padding to differ
    assert tension_colour(5.0, 10.0, 20.0) == (0.0, 1.0, 0.0)
    assert tension_colour(25.0, 10.0, 20.0) == (1.0, 0.0, 0.0)
    assert tension_colour(12.5, 10.0, 20.0) == (0.25, 0.75, 0.0)


def test_quaternion_cache_same_values() -> None:
    for axis in (np.array([0.0, 1.0, 0.2]), np.array([0.0, 0.0, -1.0]), np.array([0.3, -0.4, 0.5])):
        a = axis / np.linalg.norm(axis)
        assert quaternion_z_to_cached(a).tobytes() == quaternion_z_to(a).tobytes()
        assert quaternion_z_to_cached(a) is quaternion_z_to_cached(a.copy())
