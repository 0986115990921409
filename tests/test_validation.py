"""Scenario validation at load (issue 17, items 2 and 6): way-points and the sampled path inside
the frame and the static wrench-feasible workspace, unknown YAML keys refused naming the closest
valid key, and the same pure checks for runtime goals."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from cdpr_model.description import DescriptionError, bundled_config, description_from_dict
from cdpr_model.feasibility import can_produce, hold_wrench
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.scenario import load_scenario
from cdpr_model.workspace import frame_box, goal_violation, minimum_jerk_position, pose_violation

REFERENCE = yaml.safe_load(bundled_config("scenarios/reference.yaml").read_text())
ROBOT = load_scenario("reference").robot


def write(tmp_path, data, name="scenario.yaml"):
    data = dict(data)
    data["robot"] = str(bundled_config("craft.yaml"))
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_bundled_scenarios_pass():
    for name in ("reference", "withdraw", "push", "free"):
        load_scenario(name)


def test_w3_outside_the_frame_stops_the_load_naming_the_waypoint_time_and_reason(tmp_path):
    bad = yaml.safe_load(yaml.safe_dump(REFERENCE))
    bad["trajectory"]["waypoints"][2] = [9.5, 3.0, 0.6]
    with pytest.raises(DescriptionError) as info:
        load_scenario(write(tmp_path, bad))
    message = str(info.value)
    assert "way-point W3 (9.500, 3.000, 0.600) m" in message and "outside the" in message, message
    time = float(message.split("at t = ")[1].split(" s")[0])
    assert 6.08 < time <= 9.12  # during the segment W2 -> W3 (starts at 2 x 3.04 s)
    assert "outside the frame: x = 9.500" in pose_violation(ROBOT, np.array([9.5, 3.0, 0.6]), np.zeros(3))


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_cdpr_run_refuses_the_w3_scenario_with_exit_status_2(tmp_path):
    bad = yaml.safe_load(yaml.safe_dump(REFERENCE))
    bad["trajectory"]["waypoints"][2] = [9.5, 3.0, 0.6]
    res = subprocess.run(
        [sys.executable, "-m", "cdpr_bringup", "run", str(write(tmp_path, bad)), "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "W3" in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert not (tmp_path / "run" / "bag").exists()


def test_a_waypoint_inside_the_frame_but_statically_infeasible_is_refused(tmp_path):
    high = np.array([2.5, 3.0, 2.7])  # under the exit points: the cables cannot hold 98 N there
    delta = 0.05 * (ROBOT.tension_max - ROBOT.tension_min)
    w = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, high, np.zeros(3))
    assert not can_produce(w, hold_wrench(ROBOT.gravity_wrench), ROBOT.tension_min + delta, ROBOT.tension_max - delta)
    assert np.all(frame_box(ROBOT)[:, 0] + 0.05 <= high) and np.all(high <= frame_box(ROBOT)[:, 1] - 0.05)
    bad = yaml.safe_load(yaml.safe_dump(REFERENCE))
    bad["trajectory"]["waypoints"][2] = high.tolist()
    with pytest.raises(DescriptionError, match=r"W3.*wrench-feasible"):
        load_scenario(write(tmp_path, bad))


def test_the_path_is_sampled_in_time_and_the_first_violating_sample_is_reported():
    start = np.array([1.784, 2.230, 0.869])
    assert goal_violation(ROBOT, start, start + [0.3, 0.2, -0.1], 1.0) is None  # a runtime goal inside
    far = np.array([1.784, 2.230, 2.70])  # inside the frame box, not statically feasible
    violation = goal_violation(ROBOT, start, far, 2.0, sample_period=0.05)
    assert violation is not None and violation.waypoint == 1
    assert 0.0 < violation.time < 2.0 and violation.position[2] < far[2]  # before the goal
    tau = violation.time / 2.0
    assert violation.position[2] == pytest.approx(start[2] + minimum_jerk_position(tau) * (far[2] - start[2]))
    previous = start + minimum_jerk_position(tau - 0.025) * (far - start)  # the sample before is admissible
    assert pose_violation(ROBOT, previous, np.zeros(3)) is None


@pytest.mark.parametrize(
    "section, key, closest",
    [
        (None, "obstacel", "obstacle"),
        (None, "durration", "duration"),
        (None, "payload_mas", "payload_mass"),
        ("obstacle", "raduis", "obstacle.radius"),
        ("trajectory", "waypionts", "trajectory.waypoints"),
        ("rates", "plant_rate", None),
    ],
)
def test_unknown_scenario_keys_are_errors_naming_the_closest_valid_key(tmp_path, section, key, closest):
    data = yaml.safe_load(yaml.safe_dump(REFERENCE))
    target = data if section is None else data[section]
    target[key] = 1.0
    with pytest.raises(DescriptionError) as info:
        load_scenario(write(tmp_path, data))
    message = str(info.value)
    assert f"'{key}'" in message or f".{key}'" in message, message
    if closest:
        assert f"did you mean '{closest}'" in message, message


def test_unknown_robot_description_keys_are_errors():
    data = yaml.safe_load(bundled_config("craft.yaml").read_text())
    description_from_dict(data)
    with pytest.raises(DescriptionError, match="did you mean 'tension_max'"):
        description_from_dict({**data, "tension_maxx": 80.0})
    with pytest.raises(DescriptionError, match=r"did you mean 'assumed\.mass'"):
        description_from_dict({**data, "assumed": {**data["assumed"], "mas": 12.0}})
    with pytest.raises(DescriptionError, match=r"frame\.zz"):
        description_from_dict({**data, "frame": {**data["frame"], "zz": [0, 1]}})
