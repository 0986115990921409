"""The realtime controller's reference clock (cdpr_control.reference_clock, docs/design.md §9):
a paused reference is a hold of its pose (zero velocity and acceleration), it resumes through a
time scaling whose reference is the exact derivative of the scaled path, and in a closed loop a
controller stall that makes the plant's safe hold engage no longer locks the pause in."""

from __future__ import annotations

import numpy as np
import pytest
from stalled_loop import LIMIT, stalled_loop

from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import TickResult, load_control_config, make_controller
from cdpr_control.reference_clock import RESUME_TIME, ReferenceClock, resume_integral
from cdpr_control.trajectory import Trajectory, minimum_jerk_profile
from cdpr_model.scenario import load_scenario

FAST = 4.5  # s, reference time in segment 2, where the path moves at about 0.7 m/s


@pytest.fixture(scope="module")
def trajectory() -> Trajectory:
    return Trajectory.from_scenario(load_scenario("free"))


def test_at_full_rate_the_reference_is_the_trajectorys_own_sample(trajectory):
    clock = ReferenceClock(-0.5)
    for _ in range(300):
        before = clock.time
        assert clock.advance(0.02, 0.001, LIMIT) is False
        assert clock.time == before + 0.02
    assert clock.rate() == (1.0, 0.0)
    for got, want in zip(clock.reference(trajectory), trajectory.sample(clock.time)):
        np.testing.assert_array_equal(got, want)
    never = ReferenceClock(1.0)  # error_limit 0: never pause
    assert never.advance(0.02, 10.0, 0.0) is False and never.time == pytest.approx(1.02)


def test_a_paused_reference_holds_its_pose_at_rest(trajectory):
    clock = ReferenceClock(FAST)
    _, velocity, _ = trajectory.sample(FAST)
    assert np.linalg.norm(velocity[0:3]) > 0.5  # paused at speed: the case that locked in
    for _ in range(10):
        assert clock.advance(0.02, 0.02, LIMIT) is True
    assert clock.time == FAST and clock.rate() == (0.0, 0.0)
    y_d, yd_dot, yd_ddot = clock.reference(trajectory)
    np.testing.assert_array_equal(y_d, trajectory.sample(FAST)[0])
    assert not yd_dot.any() and not yd_ddot.any()


def test_the_resume_integral_is_the_integral_of_the_minimum_jerk_profile():
    grid = np.linspace(0.0, 1.0, 20_001)
    profile = np.array([minimum_jerk_profile(u)[0] for u in grid])
    cumulative = np.concatenate(([0.0], np.cumsum((profile[1:] + profile[:-1]) / 2 * np.diff(grid))))
    for u in (0.1, 0.37, 0.5, 0.9, 1.0):
        assert resume_integral(u) == pytest.approx(float(np.interp(u, grid, cumulative)), abs=1e-9)
    assert resume_integral(1.0) == 0.5 and resume_integral(2.5) == 2.0 and resume_integral(-1.0) == 0.0


def test_the_resumed_reference_starts_at_rest_and_is_the_derivative_of_its_path(trajectory):
    """Pause at speed, resume: tau covers resume_time / 2 over the ramp, then runs at full rate; the
    reference's velocity and acceleration equal the finite differences of its pose and velocity
    (computed independently), the velocity rising continuously from 0."""
    dt = 0.001
    clock = ReferenceClock(FAST)
    clock.advance(dt, 0.02, LIMIT)
    samples = [clock.reference(trajectory)]
    steps = int(round(1.5 * RESUME_TIME / dt))
    for _ in range(steps):
        clock.advance(dt, 0.0, LIMIT)
        samples.append(clock.reference(trajectory))
    assert clock.time == pytest.approx(FAST + RESUME_TIME / 2 + 0.5 * RESUME_TIME, abs=1e-9)
    pose, velocity, acceleration = (np.array([s[i] for s in samples]) for i in range(3))
    assert not velocity[0].any()  # paused: at rest
    assert np.linalg.norm(velocity[1]) < 1e-6 * np.linalg.norm(trajectory.sample(FAST)[1])  # resumes from rest
    # central differences: O(dt^2) errors, 1e-5 of the peak velocity (0.66 m/s) and acceleration (2.5 m/s^2)
    np.testing.assert_allclose(np.gradient(pose, dt, axis=0)[1:-1], velocity[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(velocity, dt, axis=0)[1:-1], acceleration[1:-1], atol=1e-4)
    full = trajectory.sample(clock.time)
    np.testing.assert_array_equal(velocity[-1], full[1])  # back at full rate: the path's own velocity
    # a new pause during the ramp holds again, and the next resume starts from rest
    clock = ReferenceClock(FAST)
    clock.advance(dt, 0.02, LIMIT)
    for _ in range(100):
        clock.advance(dt, 0.0, LIMIT)
    assert 0.0 < clock.rate()[0] < 1.0
    assert clock.advance(dt, 0.02, LIMIT) and clock.rate() == (0.0, 0.0)
    clock.advance(dt, 0.0, LIMIT)
    assert clock.rate()[0] < 1e-6


def test_resume_time_must_be_positive():
    with pytest.raises(ValueError, match="resume_time"):
        ReferenceClock(0.0, resume_time=0.0)


class VelocityKeepingClock(ReferenceClock):
    """The rule before the hold: the clock pauses, but the reference keeps the paused instant's
    velocity and acceleration (the sample of tau unscaled)."""

    def rate(self) -> tuple[float, float]:
        return 1.0, 0.0


def stalled_run(clock: ReferenceClock, duration: float, stall: tuple[float, float] = (4.0, 4.3)) -> dict:
    """The in-process realtime-like loop on the free scenario (tests/helpers/stalled_loop.py: plant
    at 100 Hz behind the plant's safety layer, watchdog 0.1 s -> SAFE_HOLD) with the
    res_iss_clf_qp controller + allocator at 50 Hz ticking on `clock`; the controller sends
    nothing during `stall` [s] (a stalled process)."""
    scenario = load_scenario("free")
    config = load_control_config(None)
    controller = make_controller("res_iss_clf_qp", scenario.robot, config)
    out: dict = {"error": [], "tau": [], "paused": [], "velocity": []}

    def record(_t: float, tick: TickResult, paused: bool) -> None:
        out["error"].append(float(np.linalg.norm(tick.step.output.error[0:3])))
        out["tau"].append(clock.time)
        out["paused"].append(paused)
        out["velocity"].append(tick.step.yd_dot)

    safe_hold = stalled_loop(scenario, controller, TensionAllocator(config.allocator), clock, duration, stall, record)
    run = {k: np.asarray(v) for k, v in out.items()}
    run["safe_hold"] = np.asarray(safe_hold)
    return run


def test_a_stall_that_engages_the_safe_hold_no_longer_locks_the_pause_in():
    """A 0.3 s controller stall at 0.56 m/s: the plant's safe hold stops the platform, the reference
    jumps 0.3 s ahead at the next tick and the clock pauses. With the hold the platform returns
    to the paused pose, the clock resumes and the trajectory ends with the platform at its end.
    With the paused instant's velocity kept the pause locks in (the reference never gets past
    the stall; the error stays far above the limit)."""
    end = 9.12
    run = stalled_run(ReferenceClock(0.0), end + 4.0)
    assert run["safe_hold"] and run["paused"].any()
    assert not np.concatenate([v for v, p in zip(run["velocity"], run["paused"]) if p]).any()  # paused: at rest
    assert run["tau"][-1] > end and run["error"][-1] < 1e-3
    assert run["paused"][-50:].sum() == 0  # the pause ended
    kept = stalled_run(VelocityKeepingClock(0.0), 8.0)
    assert kept["safe_hold"] and kept["tau"][-1] < 4.4 and kept["error"][-25:].min() > 10 * LIMIT


@pytest.mark.ros
def test_the_realtime_controller_node_publishes_a_paused_reference_at_rest():
    """The node wiring (ControllerNode in this process, realtime, its ticks driven with states
    that follow its reference, then 2 cm off): the published `reference` moves at speed while
    followed; while paused it is the paused pose with zero velocity and acceleration, counted as
    `reference_paused`."""
    from geometry_msgs.msg import WrenchStamped
    from ros_harness import ros_peer, spin_until

    from cdpr_common import topics
    from cdpr_common.node import subscriber_qos
    from cdpr_control.controller_node import ControllerNode
    from cdpr_msgs.msg import PlatformReference

    scenario = load_scenario("free")
    robot = scenario.robot
    with ros_peer("reference_probe") as (peer, executor):
        node = ControllerNode(
            context=peer.context, cli_args=["--ros-args", "-p", "mode:=realtime", "-p", "scenario:=free"]
        )
        executor.add_node(node)
        received: list[PlatformReference] = []
        qos = subscriber_qos("lockstep")  # reliable, transient local: every reference the node published
        peer.create_subscription(PlatformReference, f"/cdpr/{topics.REFERENCE}", received.append, qos)
        peer.create_subscription(WrenchStamped, f"/cdpr/{topics.WRENCH_CMD}", lambda _m: None, qos)
        try:
            assert spin_until(executor, lambda: node.pub_wrench.get_subscription_count() > 0, 30.0)
            stamp, dt_ns = 1_000_000_000_000, 20_000_000
            bounds = (robot.tension_min.copy(), robot.tension_max.copy())
            following, offset = 280, 6  # ticks: start delay 0.5 s, then 5.1 s of reference time; paused ones
            for k in range(following + offset):
                t = max(0.0, node.reference_time + dt_ns * 1e-9)  # the tick's reference time if it advances
                y, v, _ = node.trajectory.sample(t)
                state = np.concatenate((y, v))
                if k >= following:
                    state[0] += 0.02
                node.realtime_tick(stamp + k * dt_ns, state, bounds)
            assert spin_until(executor, lambda: len(received) >= following + offset, 30.0)
        finally:
            executor.remove_node(node)
            node.destroy_node()
    velocity = np.array([m.velocity for m in received])
    pose = np.array([m.pose for m in received])
    assert np.linalg.norm(velocity[following - 1, 0:3]) > 0.5  # followed at speed
    assert node.counters["reference_paused"] == offset - 1  # the first offset tick still advanced
    paused = slice(following + 1, following + offset)
    assert not velocity[paused].any() and not np.array([m.acceleration for m in received])[paused].any()
    np.testing.assert_array_equal(pose[paused], np.repeat(pose[following : following + 1], offset - 1, axis=0))
