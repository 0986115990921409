"""Plant dynamics against independent computations (issue 3)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from cdpr_model.dynamics import angular_momentum, kinetic_energy
from cdpr_model.scenario import load_scenario
from cdpr_sim.simulator import PlantConfig, PlantSimulator, SensorModel, plant_config_from_dict


def _free_scenario(gravity: float | None = None):
    sc = load_scenario("free")
    if gravity is not None:
        sc = replace(sc, robot=replace(sc.robot, gravity=gravity))
    return sc


def _rotation(theta):
    # independent of cdpr_model: scipy's intrinsic ZYX = Rz(yaw) Ry(pitch) Rx(roll)
    return Rotation.from_euler("ZYX", [theta[2], theta[1], theta[0]]).as_matrix()


def _independent_wrench_matrix(robot, p, theta):
    rot = _rotation(theta)
    lever = (rot @ robot.anchors.T).T
    vec = robot.exit_points - (p + lever)
    u = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    return np.vstack([u.T, np.cross(lever, u).T])


def test_free_fall_matches_closed_form():
    sc = _free_scenario()
    sim = PlantSimulator(sc)
    p0 = sim.state[0:3].copy()
    for _ in range(100):
        sim.step(np.zeros(8))
    t = sim.time
    expected = p0 + np.array([0.0, 0.0, -0.5 * 9.81 * t * t])
    np.testing.assert_allclose(sim.state[0:3], expected, atol=1e-10)
    np.testing.assert_allclose(sim.state[6:9], [0.0, 0.0, -9.81 * t], atol=1e-10)
    np.testing.assert_allclose(sim.state[3:6], 0.0, atol=1e-12)


def test_zero_gravity_spin_conserves_energy_and_momentum():
    sc = _free_scenario(gravity=0.0)
    x0 = np.concatenate([sc.start_position, [0.02, -0.01, 0.3], np.zeros(3), [0.15, -0.1, 1.2]])
    sim = PlantSimulator(sc, state=x0)
    e0 = kinetic_energy(sim.model, sim.state)
    h0 = angular_momentum(sim.model, sim.state)
    omegas, angles = [sim.state[9:12].copy()], [sim.state[3:6].copy()]
    for _ in range(300):
        sim.step(np.zeros(8))
        omegas.append(sim.state[9:12].copy())
        angles.append(sim.state[3:6].copy())
    assert abs(kinetic_energy(sim.model, sim.state) - e0) / e0 < 1e-7
    np.testing.assert_allclose(angular_momentum(sim.model, sim.state), h0, rtol=0, atol=1e-7 * np.linalg.norm(h0))
    # the platform really tumbled, so the conservation checks above were not trivial: omega (world
    # frame) is not constant and roll/pitch swing (here 3.9 deg and 0.14/0.21 rad; a plain spin
    # omega = (0, 0, 1.2) rad/s from the same pose gives 0.6 deg and 0.01/0.03 rad and fails this)
    directions = np.array(omegas) / np.linalg.norm(omegas, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(directions @ directions[0], -1.0, 1.0))).max() > 2.0
    assert np.all(np.ptp(np.array(angles)[:, 0:2], axis=0) > 0.1)


def test_matches_independent_rigid_body_integration():
    """Constant non-equilibrium tensions: compare with a rotation-matrix Newton-Euler model
    integrated by scipy (straight cables, no obstacle)."""
    sc = _free_scenario()
    robot = sc.robot
    x0 = np.concatenate([sc.start_position, [0.05, -0.03, 0.1], [0.1, -0.05, 0.02], [0.2, 0.1, -0.3]])
    tensions = np.array([30.0, 10.0, 25.0, 12.0, 28.0, 15.0, 22.0, 18.0])
    steps = 50
    finals = {}
    for substeps in (1, 2, 4):
        sim = PlantSimulator(sc, PlantConfig(substeps=substeps), state=x0)
        for _ in range(steps):
            sim.step(tensions)
        finals[substeps] = sim.state.copy()

    def rhs(_t, y):
        p, v, rot, w = y[0:3], y[3:6], y[6:15].reshape(3, 3), y[15:18]
        lever = (rot @ robot.anchors.T).T
        vec = robot.exit_points - (p + lever)
        u = vec / np.linalg.norm(vec, axis=1, keepdims=True)
        force = (u * tensions[:, None]).sum(0) + [0, 0, -robot.mass * 9.81]
        torque = np.cross(lever, u * tensions[:, None]).sum(0)
        iw = rot @ robot.inertia @ rot.T
        wdot = np.linalg.solve(iw, torque - np.cross(w, iw @ w))
        skew = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate([v, force / robot.mass, (skew @ rot).ravel(), wdot])

    y0 = np.concatenate([x0[0:3], x0[6:9], _rotation(x0[3:6]).ravel(), x0[9:12]])
    sol = solve_ivp(rhs, (0, steps * sc.plant_period), y0, rtol=1e-12, atol=1e-12, method="DOP853")
    y = sol.y[:, -1]
    # fourth order: halving the step divides the error by about 16
    err = {k: np.abs(v[0:3] - y[0:3]).max() for k, v in finals.items()}
    assert err[1] / err[2] > 10 and err[2] / err[4] > 10, err
    np.testing.assert_allclose(sim.state[0:3], y[0:3], atol=1e-7)
    np.testing.assert_allclose(sim.state[6:9], y[3:6], atol=1e-6)
    np.testing.assert_allclose(_rotation(sim.state[3:6]), y[6:15].reshape(3, 3), atol=1e-7)
    np.testing.assert_allclose(sim.state[9:12], y[15:18], atol=1e-6)


def test_static_equilibrium_from_independent_feasibility_solve():
    sc = _free_scenario()
    robot = sc.robot
    p, theta = sc.start_position + [0.2, -0.3, 0.1], np.array([0.02, -0.01, 0.05])
    w = _independent_wrench_matrix(robot, p, theta)
    hold = np.array([0, 0, robot.mass * 9.81, 0, 0, 0])
    res = linprog(np.ones(8), A_eq=w, b_eq=hold, bounds=[(1, 100)] * 8, method="highs")
    assert res.status == 0
    tensions = res.x + np.linalg.pinv(w) @ (hold - w @ res.x)  # remove the LP's round-off
    assert np.all(tensions >= 1 - 1e-9) and np.all(tensions <= 100 + 1e-9)
    sim = PlantSimulator(sc, state=np.concatenate([p, theta, np.zeros(6)]))
    # 0.5 s: the open-loop equilibrium of this crossed-cable layout is not asymptotically stable,
    # so round-off (1e-16) grows over longer holds
    for _ in range(50):
        sim.step(tensions)
    np.testing.assert_allclose(sim.state[0:3], p, atol=1e-9)
    np.testing.assert_allclose(sim.state[3:6], theta, atol=1e-9)
    np.testing.assert_allclose(sim.state[6:12], 0.0, atol=1e-9)


def test_negative_commands_slacken_and_are_counted():
    sim = PlantSimulator(_free_scenario())
    cmd = sim.hold_tensions()
    cmd[2] = -5.0
    sim.step(cmd)
    assert sim.slack_count == 1
    assert sim.applied_tensions[2] == 0.0
    with pytest.raises(ValueError):
        sim.step(np.full(8, np.nan))


def test_winch_lag_is_first_order():
    sc = _free_scenario()
    sim = PlantSimulator(sc, PlantConfig(winch_time_constant=0.05))
    target = sim.hold_tensions()
    sim.step(target)
    np.testing.assert_allclose(sim.applied_tensions, target * (1 - np.exp(-0.01 / 0.05)), rtol=1e-12)


def test_deterministic_with_seeded_noise():
    sc = load_scenario("reference")
    cfg = PlantConfig(sensors=SensorModel(length_std=1e-4, tension_std=0.2, position_std=1e-4, seed=7))
    runs = []
    for _ in range(2):
        sim = PlantSimulator(sc, cfg)
        seq = []
        rng = np.random.default_rng(3)
        for _ in range(60):
            sim.step(sim.hold_tensions() + rng.normal(0, 0.5, 8))
            m = sim.measure()
            seq.append(np.concatenate([sim.state, m.state, m.lengths, m.tensions]))
        runs.append(np.array(seq))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0][:, 0:12], runs[0][:, 12:24])  # noise is on


def test_sensor_latency_delays_measurements():
    sc = _free_scenario()
    sim = PlantSimulator(sc, PlantConfig(sensors=SensorModel(latency_steps=3)))
    states = []
    for _ in range(10):
        sim.step(np.zeros(8))
        states.append(sim.state.copy())
        meas = sim.measure()
    np.testing.assert_array_equal(meas.state, states[-4])


def test_length_rates_match_finite_differences():
    """Encoder rates against a central difference of the lengths along the state's velocity."""
    from cdpr_model.kinematics import omega_to_euler_rate

    sc = load_scenario("reference")
    x0 = np.concatenate([sc.start_position, [0.02, -0.01, 0.03], [0.1, -0.2, 0.15], [0.05, 0.02, -0.1]])
    xdot = np.concatenate([x0[6:9], omega_to_euler_rate(x0[3:6]) @ x0[9:12], np.zeros(6)])
    h = 1e-6
    lp = PlantSimulator(sc, state=x0 + h * xdot).true_measurement().lengths
    lm = PlantSimulator(sc, state=x0 - h * xdot).true_measurement().lengths
    np.testing.assert_allclose(PlantSimulator(sc, state=x0).length_rates(), (lp - lm) / (2 * h), atol=1e-8)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("substeps", 0, "substeps"),
        ("winch_time_constant", -1.0, "winch_time_constant"),
        ("sensors", {"length_sd": 1.0}, "sensors.length_sd"),
        ("sensors", {"latency_steps": 1.5}, "latency_steps"),
        ("bogus", 1, "unknown"),
    ],
)
def test_bad_plant_config_names_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        plant_config_from_dict({field: value})


_NO_WRENCH = np.zeros(6)  # default external wrench (read only)


def _newton_euler(robot, state, units, tensions, external=_NO_WRENCH):
    """Independent x_dot: world-frame Newton-Euler with scipy's rotation, forces tau_i u_i at
    B_i = p + R b_i, I_w = R I_b R^T, omega_dot = I_w^-1 (tau - omega x I_w omega)."""
    rot = _rotation(state[3:6])
    lever = (rot @ robot.anchors.T).T
    forces = units * tensions[:, None]
    force = forces.sum(0) + external[:3] + [0, 0, -robot.mass * robot.gravity]
    torque = np.cross(lever, forces).sum(0) + external[3:]
    w = state[9:12]
    iw = rot @ robot.inertia @ rot.T
    _roll, pitch, yaw = state[3:6]
    # omega = E theta_dot (docs/design.md §2), solved for theta_dot
    e = np.array(
        [
            [np.cos(yaw) * np.cos(pitch), -np.sin(yaw), 0],
            [np.sin(yaw) * np.cos(pitch), np.cos(yaw), 0],
            [-np.sin(pitch), 0, 1],
        ]
    )
    return np.concatenate(
        [state[6:9], np.linalg.solve(e, w), force / robot.mass, np.linalg.solve(iw, torque - np.cross(w, iw @ w))]
    )


@pytest.mark.parametrize("scenario_name,time", [("free", 2.0), ("reference", 4.70), ("push", 4.5)])
def test_stage_derivative_matches_independent_newton_euler(scenario_name, time):
    """The plant's Runge-Kutta stage (platform-frame evaluation, wrapped cables pulling along
    their free segment at B) against a world-frame Newton-Euler model built from the geometry's
    unit vectors, with a non-diagonal inertia and a tumbling state."""
    from cdpr_bringup.evaluation.closed_loop import ClosedLoop

    sc = load_scenario(scenario_name)
    inertia = np.array([[1.2, 0.15, -0.08], [0.15, 0.9, 0.05], [-0.08, 0.05, 1.5]])
    sc = replace(sc, robot=replace(sc.robot, inertia=inertia))
    loop = ClosedLoop(sc)
    loop.run(steps=int(round(time / sc.plant_period)))
    sim = loop.plant
    if scenario_name == "reference":
        assert sim.memory.side[1] != 0, "cable 2 should be wrapped at 4.70 s"
    state = sim.state + np.concatenate([np.zeros(3), [0.03, -0.02, 0.04], [0.1, -0.05, 0.02], [0.3, -0.2, 0.5]])
    sim.state = state
    sim._wrapped_cables = sim._wrapped_cable_list()
    geometry = sim._geometry_at(state, sim.time, sim.memory)
    assert geometry.wrapped.any() == (scenario_name == "reference")
    tensions = np.linspace(20.0, 60.0, 8)
    expected = _newton_euler(sim.model, state, geometry.unit_at_anchor, tensions, sim.external_wrench(sim.time))
    np.testing.assert_allclose(sim._derivative(state, sim.time, tensions), expected, rtol=1e-11, atol=1e-11)
