"""Safety layer core (cdpr_sim.safety, issue 7): clamp, rate limit, validation, watchdog, e-stop
state machine against hand computations; SAFE_HOLD tensions within bounds, holding the pose
(independent W tau vs. the hold wrench) and damping the motion in the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdpr_model.scenario import load_scenario
from cdpr_sim.safety import (
    ESTOP,
    NORMAL,
    SAFE_HOLD,
    SafetyConfig,
    SafetyLayer,
    orientation_error,
    rate_limit,
    safe_hold_tensions,
)
from cdpr_sim.simulator import PlantSimulator, initial_state

SCENARIO = load_scenario("free")
ROBOT = SCENARIO.robot
DT = 10_000_000  # plant step [ns]
MS = 1_000_000  # [ns]
X0 = initial_state(SCENARIO)


def layer(rate: float = 100.0, watchdog: int | None = 100 * MS, initial: float = 10.0) -> SafetyLayer:
    return SafetyLayer(ROBOT, SafetyConfig(max_tension_rate=rate, watchdog_timeout_ns=watchdog), np.full(8, initial))


def hand_wrench(state: np.ndarray, tensions: np.ndarray) -> np.ndarray:
    """sum_i tau_i u_i and sum_i (R b_i) x tau_i u_i, u_i = (A_i - B_i)/|A_i - B_i| (written here
    without cdpr_model.kinematics)."""
    r, p, y = state[3:6]
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    lever = ROBOT.anchors @ (rz @ ry @ rx).T
    cables = ROBOT.exit_points - (state[0:3] + lever)
    forces = cables / np.linalg.norm(cables, axis=1)[:, None] * tensions[:, None]
    return np.concatenate((forces.sum(axis=0), np.cross(lever, forces).sum(axis=0)))


def test_accepted_commands_are_clamped_to_the_description_bounds_and_counted():
    s = layer(rate=math.inf)
    s.update(0, X0, DT)
    cmd = np.array([0.0, 0.5, 1.0, 50.0, 100.0, 120.0, -5.0, 7.25])
    s.submit(cmd, 0)
    out = s.update(0, X0, DT)
    np.testing.assert_array_equal(out, [1.0, 1.0, 1.0, 50.0, 100.0, 100.0, 1.0, 7.25])
    assert s.counts["clamped_commands"] == 1 and s.state == NORMAL
    inside = np.linspace(2.0, 90.0, 8) + 1e-3 / 3  # arbitrary floats inside the bounds pass bit for bit
    s.submit(inside, 10 * MS)
    assert s.update(10 * MS, X0, DT).tobytes() == inside.tobytes()
    assert s.counts["clamped_commands"] == 1


def test_rate_limit_moves_at_most_rate_times_dt_per_step_then_reaches_the_target_exactly():
    s = layer(rate=100.0, initial=10.0)  # 1 N per 10 ms step
    s.update(0, X0, DT)  # SAFE_HOLD step before the first command (moves towards the hold)
    s.output = np.full(8, 10.0)
    before = s.counts["rate_limited_steps"]
    target = np.array([10.0, 12.5, 7.0, 10.4, 10.0, 13.0, 10.0, 9.2])
    s.submit(target, 0)
    history = [s.update(k * DT, X0, DT) for k in range(4)]
    np.testing.assert_allclose(history[0], [10.0, 11.0, 9.0, 10.4, 10.0, 11.0, 10.0, 9.2], atol=1e-12)
    np.testing.assert_allclose(history[1], [10.0, 12.0, 8.0, 10.4, 10.0, 12.0, 10.0, 9.2], atol=1e-12)
    np.testing.assert_allclose(history[2], [10.0, 12.5, 7.0, 10.4, 10.0, 13.0, 10.0, 9.2], atol=1e-12)
    assert history[3].tobytes() == target.tobytes()
    assert s.counts["rate_limited_steps"] - before == 2
    out, limited = rate_limit(np.array([0.0, 1.0]), np.array([0.3, -1.0]), 0.5)
    np.testing.assert_allclose(out, [0.3, 0.5])
    assert limited


def test_malformed_commands_are_rejected_counted_and_never_applied():
    s = layer(rate=math.inf)
    s.update(0, X0, DT)
    good = np.full(8, 20.0)
    s.submit(good, 0)
    for bad in ([10.0] * 7, [float("nan")] + [10.0] * 7, [float("inf")] * 8, "tensions", [[1.0] * 8]):
        tensions, reason = s.validate(bad)
        assert tensions is None and reason
    assert s.counts["rejected_commands"] == 5
    np.testing.assert_array_equal(s.update(10 * MS, X0, DT), good)
    tensions, reason = s.validate([3.0] * 8)
    assert reason == "" and tensions.shape == (8,)


def test_watchdog_trips_after_the_timeout_and_holds_the_pose_of_the_last_valid_command():
    s = layer(rate=math.inf, watchdog=100 * MS)
    x_cmd = X0.copy()
    s.update(0, x_cmd, DT)
    s.submit(np.full(8, 20.0), 0)
    moved = X0.copy()
    moved[0] += 0.004
    assert s.update(50 * MS, moved, DT)[0] == 20.0 and s.state == NORMAL
    assert s.update(100 * MS, moved, DT)[0] == 20.0 and s.state == NORMAL  # age = timeout: not yet
    assert s.update(100 * MS + 1, moved, DT)[0] != 20.0  # 1 ns over the timeout: SAFE_HOLD
    assert s.state == SAFE_HOLD and s.counts["watchdog_trips"] == 1
    np.testing.assert_array_equal(s.hold_pose, x_cmd[0:6])  # not the pose at the trip
    assert s.command_age_at_engage_ns == 100 * MS + 1 and s.command_age_ns(110 * MS) == 110 * MS
    events = s.take_events()
    assert [(e.previous, e.state) for e in events] == [(SAFE_HOLD, NORMAL), (NORMAL, SAFE_HOLD)]
    assert events[1].time_ns == 100 * MS + 1 and "watchdog" in events[1].reason
    s.submit(np.full(8, 25.0), 200 * MS)  # commands resume
    assert s.state == NORMAL and s.update(200 * MS, moved, DT)[0] == 25.0
    assert s.counts["watchdog_trips"] == 1


def test_watchdog_off_never_trips():
    s = layer(rate=math.inf, watchdog=None)
    s.update(0, X0, DT)
    s.submit(np.full(8, 20.0), 0)
    assert s.update(10**6 * 10**9, X0, DT)[0] == 20.0 and s.state == NORMAL  # 11.6 days later


def test_emergency_stop_latches_safe_hold_until_released_and_then_waits_for_a_command():
    s = layer(rate=math.inf, watchdog=None)
    s.update(0, X0, DT)
    s.submit(np.full(8, 20.0), 0)
    stopped = X0.copy()
    stopped[1] += 0.01
    s.update(10 * MS, stopped, DT)
    assert s.emergency_stop(True, 20 * MS) and s.state == ESTOP and s.counts["estops"] == 1
    assert s.engaged_at_ns == 20 * MS
    np.testing.assert_array_equal(s.hold_pose, stopped[0:6])  # pose at engagement
    assert not s.emergency_stop(True, 30 * MS)  # already engaged
    s.submit(np.full(8, 30.0), 40 * MS)  # validated, not applied
    out = s.update(40 * MS, stopped, DT)
    np.testing.assert_allclose(out, safe_hold_tensions(ROBOT, stopped, stopped[0:6], s.config), atol=1e-9)
    assert s.state == ESTOP
    assert s.emergency_stop(False, 50 * MS) and s.state == SAFE_HOLD  # released: hold until a command
    assert s.update(60 * MS, stopped, DT)[0] != 30.0
    s.submit(np.full(8, 30.0), 70 * MS)
    assert s.state == NORMAL and s.update(70 * MS, stopped, DT)[0] == 30.0
    assert not s.emergency_stop(False, 80 * MS)  # release without an engaged stop: no change
    states = [e.state for e in s.take_events()]
    assert states == [NORMAL, ESTOP, SAFE_HOLD, NORMAL]


def test_layer_starts_in_safe_hold_of_the_first_measured_pose():
    s = layer(rate=math.inf)
    out = s.update(0, X0, DT)
    assert s.state == SAFE_HOLD and s.counts["watchdog_trips"] == 0
    np.testing.assert_allclose(hand_wrench(X0, out), -ROBOT.gravity_wrench, atol=1e-4)


def test_safe_hold_tensions_within_bounds_hold_the_pose_and_oppose_the_motion():
    config = SafetyConfig()
    rng = np.random.default_rng(3)
    for _ in range(5):
        pose = X0[0:6] + np.concatenate((rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.05, 0.05, 3)))
        at_rest = np.concatenate((pose, np.zeros(6)))
        tau = safe_hold_tensions(ROBOT, at_rest, pose, config)
        assert np.all(tau >= ROBOT.tension_min) and np.all(tau <= ROBOT.tension_max)
        np.testing.assert_allclose(hand_wrench(at_rest, tau), [0, 0, ROBOT.mass * 9.81, 0, 0, 0], atol=1e-4)
        twist = np.concatenate((rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)))
        moving = np.concatenate((pose, twist))
        extra = hand_wrench(moving, safe_hold_tensions(ROBOT, moving, pose, config)) - hand_wrench(at_rest, tau)
        assert extra @ twist < 0  # damping power is negative
        omega_n = 2 * math.pi * config.hold_frequency
        np.testing.assert_allclose(extra[0:3], -ROBOT.mass * 2 * omega_n * twist[0:3], rtol=1e-3, atol=1e-3)
        displaced = at_rest.copy()
        displaced[0:3] += [0.01, -0.01, 0.005]
        push = hand_wrench(displaced, safe_hold_tensions(ROBOT, displaced, pose, config)) - (-ROBOT.gravity_wrench)
        np.testing.assert_allclose(
            push[0:3], -ROBOT.mass * omega_n**2 * np.array([0.01, -0.01, 0.005]), rtol=1e-2, atol=1e-3
        )


def test_infeasible_hold_wrench_stays_within_bounds():
    at_rest = X0.copy()
    fast = at_rest.copy()
    fast[6:9] = [5.0, -5.0, 5.0]  # asks for ~2 kN of damping
    tau = safe_hold_tensions(ROBOT, fast, at_rest[0:6], SafetyConfig())
    assert np.all(tau >= ROBOT.tension_min - 1e-12) and np.all(tau <= ROBOT.tension_max + 1e-12)
    assert hand_wrench(fast, tau)[0:3] @ fast[6:9] < 0


def test_orientation_error_is_the_small_rotation_vector():
    theta = np.array([0.01, -0.02, 0.3])
    np.testing.assert_allclose(orientation_error(theta + [0, 0, 0.001], theta), [0, 0, 0.001], atol=1e-8)
    np.testing.assert_allclose(orientation_error(theta, theta), 0.0, atol=1e-15)


def test_safe_hold_brings_the_simulated_platform_to_rest_near_the_held_pose():
    """Platform moving at 0.1 m/s (and 0.1 rad/s) when SAFE_HOLD starts: rest within 1 s, within
    20 mm, tensions in bounds, rate limit respected."""
    sim = PlantSimulator(SCENARIO)
    sim.state = X0.copy()
    sim.state[6:9] = [0.06, -0.05, 0.06]
    sim.state[9:12] = [0.0, 0.0, 0.1]
    s = SafetyLayer(ROBOT, SafetyConfig(max_tension_rate=500.0), sim.hold_tensions())
    previous = s.output.copy()
    speeds, distances = [], []
    for k in range(150):
        tau = s.update(k * DT, sim.true_measurement().state, DT)
        assert np.all(tau >= ROBOT.tension_min) and np.all(tau <= ROBOT.tension_max)
        assert np.max(np.abs(tau - previous)) <= 5.0 + 1e-9
        previous = tau
        sim.step(tau)
        speeds.append(np.linalg.norm(sim.state[6:9]))
        distances.append(np.linalg.norm(sim.state[0:3] - X0[0:3]))
    assert s.state == SAFE_HOLD
    speeds = np.array(speeds)
    assert np.all(speeds[100:] < 1e-3), f"not at rest after 1 s: {speeds[100:].max():.4f} m/s"
    assert max(distances) < 0.02 and distances[-1] < 1e-3
    assert np.linalg.norm(sim.state[9:12]) < 1e-2


def test_invalid_config_is_refused():
    for bad in (
        {"max_tension_rate": 0.0},
        {"watchdog_timeout_ns": -1},
        {"watchdog_timeout_ns": 0.1},  # seconds where nanoseconds are expected
        {"watchdog_timeout_ns": 0},
        {"hold_frequency": math.inf},
        {"hold_damping_ratio": float("nan")},
    ):
        with pytest.raises(ValueError):
            SafetyConfig(**bad)
