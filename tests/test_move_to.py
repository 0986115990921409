"""MoveTo action (issue 15): a realtime stack started with wait_for_goals holds its pose; a goal is
reached (platform measured on /cdpr/state), one outside the workspace is rejected, one is
cancelled (the reference then holds), one is preempted by another; `cdpr move` reaches a goal.
Also the pure segment and validation core."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cdpr_control.goals import GoalRejected, PoseSegment, validate_move_goal
from cdpr_model.scenario import load_scenario

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent / "helpers"))
from realtime_stack import Monitor, graph_ready, plant_command, stack_commands
from ros_harness import processes, ros_peer, spin_until

SCENARIO = load_scenario("free")
START = np.r_[SCENARIO.start_position, 0.0, 0.0, 0.0]


# ---- pure core ---------------------------------------------------------------------------------
@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_segment_is_minimum_jerk_between_start_and_target():
    target = START + np.r_[0.2, -0.1, 0.05, 0.0, 0.0, 0.3]
    seg = PoseSegment(START, target, t0=1.0, duration=2.0)
    assert np.allclose(seg.sample(0.0)[0], START) and np.allclose(seg.sample(5.0)[0], target)
    y, v, a = seg.sample(2.0)  # midpoint: s = 1/2, ds/dtau = 30/16, d2s = 0
    assert np.allclose(y, (START + target) / 2)
    assert np.allclose(v, (30 / 16) / 2.0 * (target - START)) and np.allclose(a, 0.0, atol=1e-12)
    h = 1e-6  # velocity is the derivative of the position (central difference)
    assert np.allclose((seg.sample(1.7 + h)[0] - seg.sample(1.7 - h)[0]) / (2 * h), seg.sample(1.7)[1], atol=1e-6)
    assert np.all(seg.sample(0.5)[1] == 0) and np.all(seg.sample(3.5)[1] == 0)


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_validation_names_the_reason():
    robot = SCENARIO.robot
    lo, hi = robot.tension_min, robot.tension_max
    validate_move_goal(robot, START, START + np.r_[0.1, 0, 0, 0, 0, 0], 2.0, lo, hi)
    with pytest.raises(GoalRejected, match="duration"):
        validate_move_goal(robot, START, START, 0.0, lo, hi)
    with pytest.raises(GoalRejected, match="static-feasible"):
        validate_move_goal(robot, START, START + np.r_[1.7, 0, 0, 0, 0, 0], 2.0, lo, hi)
    with pytest.raises(GoalRejected, match=r"position\.z"):
        validate_move_goal(robot, START, START + np.r_[0, 0, -2.0, 0, 0, 0], 2.0, lo, hi)
    with pytest.raises(GoalRejected, match="finite"):
        validate_move_goal(robot, START, START + np.nan, 2.0, lo, hi)
    # Narrow bounds make the start itself infeasible: the same goal is refused under them.
    with pytest.raises(GoalRejected, match="static-feasible"):
        validate_move_goal(robot, START, START + np.r_[0.1, 0, 0, 0, 0, 0], 2.0, lo, lo + 1.0)


# ---- against a running stack ---------------------------------------------------------------------
def _goal(target: np.ndarray, duration: float):
    from cdpr_msgs.action import MoveTo

    goal = MoveTo.Goal(duration=float(duration))
    goal.position.x, goal.position.y, goal.position.z = (float(v) for v in target[0:3])
    goal.euler_zyx.x, goal.euler_zyx.y, goal.euler_zyx.z = (float(v) for v in target[3:6])
    return goal


def _wait(executor, future, timeout, procs):
    assert spin_until(executor, future.done, timeout, procs), "no answer from the MoveTo server"
    return future.result()


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_move_to_goals_on_a_realtime_stack(tmp_path):
    from action_msgs.msg import GoalStatus
    from rclpy.action import ActionClient

    from cdpr_msgs.action import MoveTo

    commands = [
        *stack_commands("free", {"controller": {"wait_for_goals": True}}),
        plant_command("free", duration=600.0, params={"stop_at_end": False}),
    ]
    with processes(*commands, log_dir=tmp_path) as procs, ros_peer("move_to_test") as (node, executor):
        monitor = Monitor(node)
        client = ActionClient(node, MoveTo, "/cdpr/move_to")
        assert spin_until(executor, lambda: graph_ready(node) and client.server_is_ready(), 90, procs)
        assert spin_until(executor, lambda: monitor.tracked_for() > 1.0, 60, procs), "controller did not start"
        # Holding: the reference is the start pose, not the scenario's trajectory.
        held = monitor.references[max(monitor.references)]
        assert np.allclose(held, SCENARIO.start_position, atol=1e-3)

        # 1. reached
        target = START + np.r_[0.10, -0.05, 0.05, 0, 0, 0]
        feedback = []
        handle = _wait(
            executor, client.send_goal_async(_goal(target, 1.5), feedback_callback=feedback.append), 20, procs
        )
        assert handle.accepted
        result = _wait(executor, handle.get_result_async(), 60, procs)
        assert result.status == GoalStatus.STATUS_SUCCEEDED and result.result.reached
        assert (
            feedback
            and min(f.feedback.progress for f in feedback) >= 0
            and max(f.feedback.progress for f in feedback) == 1.0
        )
        last_ref = max(monitor.references)
        assert np.allclose(monitor.references[last_ref], target[0:3], atol=1e-9)
        t_done = max(monitor.states)
        assert spin_until(executor, lambda: max(monitor.states) > t_done + 1.0e9, 30, procs)
        assert np.linalg.norm(monitor.states[max(monitor.states)] - target[0:3]) < 0.005  # measured by the plant

        # 2. rejected: outside the static-feasible workspace
        handle = _wait(executor, client.send_goal_async(_goal(START + np.r_[1.7, 0, 0, 0, 0, 0], 2.0)), 20, procs)
        assert not handle.accepted

        # 3. cancelled mid-way: the reference holds where it was
        far = target + np.r_[-0.3, 0.2, 0.1, 0, 0, 0]
        progress = []
        handle = _wait(executor, client.send_goal_async(_goal(far, 8.0), feedback_callback=progress.append), 20, procs)
        assert handle.accepted
        assert spin_until(executor, lambda: progress and progress[-1].feedback.progress > 0.2, 60, procs)
        _wait(executor, handle.cancel_goal_async(), 20, procs)
        result = _wait(executor, handle.get_result_async(), 20, procs)
        assert result.status == GoalStatus.STATUS_CANCELED and not result.result.reached
        t_cancel = max(monitor.references)
        assert spin_until(executor, lambda: max(monitor.references) > t_cancel + 1.0e9, 30, procs)
        later = [p for s, p in monitor.references.items() if s > t_cancel]
        assert np.ptp(np.array(later), axis=0).max() < 1e-12, "the reference must hold after a cancel"
        stopped, line = later[-1] - target[0:3], far[0:3] - target[0:3]
        fraction = float(stopped @ line / (line @ line))  # held on the segment, part of the way
        assert 0.0 < fraction < 1.0 and np.linalg.norm(stopped - fraction * line) < 1e-9

        # 4. preempted by a new goal, which is reached
        first_feedback = []
        first = _wait(
            executor, client.send_goal_async(_goal(far, 8.0), feedback_callback=first_feedback.append), 20, procs
        )
        assert first.accepted
        assert spin_until(executor, lambda: bool(first_feedback), 20, procs), "the first goal did not start"
        second = _wait(executor, client.send_goal_async(_goal(target, 1.5)), 20, procs)
        assert second.accepted
        r1 = _wait(executor, first.get_result_async(), 20, procs)
        assert r1.status == GoalStatus.STATUS_ABORTED and "preempted" in r1.result.message
        r2 = _wait(executor, second.get_result_async(), 60, procs)
        assert r2.status == GoalStatus.STATUS_SUCCEEDED

        # 5. the CLI
        cli = subprocess.run(
            [sys.executable, "-m", "cdpr_bringup", "move", *map(str, START[0:3]), "--duration", "1.5"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert cli.returncode == 0, cli.stdout + cli.stderr
        assert "reached" in cli.stdout and "progress" in cli.stdout
        bad = subprocess.run(
            [sys.executable, "-m", "cdpr_bringup", "move", "9", "9", "9"], capture_output=True, text=True, timeout=120
        )
        assert bad.returncode == 1 and "rejected" in bad.stderr
        assert all(p.poll() is None for p in procs)
