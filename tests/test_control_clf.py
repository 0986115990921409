"""cdpr_control core: CARE (15), RES-CLF terms, reference trajectory, CLF-QP (17)/(18) steps,
PID inverse dynamics and the control configuration (no ROS)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml

import cdpr_control.controllers as controllers
from cdpr_control.clf import ResClf, care_residual, care_solution, chain_matrices
from cdpr_control.controllers import (
    QP_INFEASIBLE,
    QP_MAX_ITER,
    QP_NOT_RUN,
    QP_SOLVED,
    ControlConfigError,
    control_config_from_dict,
    controller_step,
    inverse_output_dynamics,
    load_control_config,
    make_controller,
)
from cdpr_control.trajectory import Trajectory, minimum_jerk_profile
from cdpr_model.dynamics import platform_acceleration, world_inertia
from cdpr_model.kinematics import (
    euler_rate_to_omega,
    omega_to_euler_rate,
    omega_to_euler_rate_derivative,
    rotation_zyx,
    straight_wrench_matrix,
)
from cdpr_model.qp import STATUS_MAX_ITER, QPSettings
from cdpr_model.scenario import load_scenario

SCENARIO = load_scenario("free")
ROBOT = SCENARIO.robot


def closed_form_p(q: float = 25.0) -> np.ndarray:
    """Per-axis CARE of the double integrator with Q = q I, R = 1, assembled to 12x12."""
    p12 = math.sqrt(q)
    p22 = math.sqrt(q + 2.0 * p12)
    p11 = p12 * p22
    return np.kron(np.array([[p11, p12], [p12, p22]]), np.eye(6))


# ---- CARE (15) ------------------------------------------------------------------------------
def test_care_solution_matches_the_closed_form_and_the_design_check_values():
    p = care_solution(25.0, 1.0)
    assert np.max(np.abs(care_residual(p))) < 1e-9
    np.testing.assert_allclose(p, closed_form_p(), atol=1e-9)
    np.testing.assert_allclose(p[[0, 0, 6], [0, 6, 6]], [29.580, 5.000, 5.916], atol=5e-4)
    clf = ResClf(0.5)
    assert np.linalg.eigvalsh(clf.p)[-1] == pytest.approx(30.593, abs=5e-4)
    assert clf.c3 == pytest.approx(0.8172, abs=5e-5)
    assert np.all(np.linalg.eigvalsh(clf.p_eps) > 0)
    with pytest.raises(ValueError):
        ResClf(1.5)


def test_lyapunov_terms_match_finite_differences_along_the_linear_chain():
    rng = np.random.default_rng(4)
    f, g = chain_matrices()
    for epsilon in (1.0, 0.5, 0.2):
        clf = ResClf(epsilon)
        i_eps = np.diag(np.concatenate((np.full(6, 1.0 / epsilon), np.ones(6))))
        p_eps = i_eps @ closed_form_p() @ i_eps
        for _ in range(5):
            eta, mu = rng.normal(size=12) * 0.05, rng.normal(size=6)
            terms = clf.terms(eta)
            assert terms.value == pytest.approx(float(eta @ p_eps @ eta), rel=1e-9)
            h = 1e-6  # central difference of V(eta(t)) with eta(t) = eta + t (F eta + G mu)
            drift = f @ eta + g @ mu

            def v(s: float, eta: np.ndarray = eta, drift: np.ndarray = drift, p_eps: np.ndarray = p_eps) -> float:
                return float((eta + s * drift) @ p_eps @ (eta + s * drift))

            dv = (v(h) - v(-h)) / (2 * h)
            assert terms.lf + terms.lg @ mu == pytest.approx(dv, rel=1e-6, abs=1e-9)
            dv0 = v(h, drift=f @ eta) - v(-h, drift=f @ eta)  # mu = 0
            assert terms.lf == pytest.approx(dv0 / (2 * h), rel=1e-6, abs=1e-9)
            for j in range(6):  # L_GV column by column: dV/dt per unit mu_j
                unit = np.zeros(6)
                unit[j] = 1.0
                dvj = v(h, drift=g @ unit) - v(-h, drift=g @ unit)
                assert terms.lg[j] == pytest.approx(dvj / (2 * h), rel=1e-6, abs=1e-9)


def test_res_clf_nominal_feedback_decays_at_the_guaranteed_rate():
    clf = ResClf(0.5)
    rng = np.random.default_rng(1)
    for _ in range(20):
        eta = rng.normal(size=12)
        t = clf.terms(eta)
        rate = t.lf + t.lg @ clf.nominal_feedback(eta)
        assert rate <= -clf.decay_rate * t.value + 1e-9


# ---- reference ------------------------------------------------------------------------------
def test_minimum_jerk_reference_meets_the_waypoints_at_rest_and_is_consistent():
    traj = Trajectory.from_scenario(SCENARIO)
    assert traj.duration == pytest.approx(9.12)
    times = np.concatenate(([0.0], np.cumsum(SCENARIO.trajectory.segment_durations)))
    points = np.vstack((SCENARIO.start_position, SCENARIO.trajectory.waypoints))
    for t, p in zip(times, points):
        y, v, a = traj.sample(t)
        np.testing.assert_allclose(y[:3], p, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
        np.testing.assert_array_equal(y[3:], SCENARIO.trajectory.orientation)
    y_end, v_end, _ = traj.sample(20.0)
    np.testing.assert_array_equal(y_end[:3], points[-1])
    assert not np.any(v_end)
    h = 1e-6
    for t in np.linspace(0.05, 9.07, 37):  # derivatives against central differences
        yp, vp, _ = traj.sample(t + h)
        ym, vm, _ = traj.sample(t - h)
        _, v, a = traj.sample(t)
        np.testing.assert_allclose((yp - ym) / (2 * h), v, atol=1e-6)
        np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-5)
    s, ds, dds = minimum_jerk_profile(0.5)
    assert (s, ds, dds) == pytest.approx((0.5, 1.875, 0.0))
    # mid-segment speed of a quintic: 1.875 * distance / duration
    _, v_mid, _ = traj.sample(1.52)
    assert np.linalg.norm(v_mid[:3]) == pytest.approx(1.875 * np.linalg.norm(points[1] - points[0]) / 3.04)


# ---- CLF-QP controller steps ------------------------------------------------------------------
def perturbed_state(rng: np.random.Generator, t: float, scale: float = 1.0) -> np.ndarray:
    y, v, _ = Trajectory.from_scenario(SCENARIO).sample(t)
    x = np.zeros(12)
    x[0:3] = y[:3] + scale * rng.normal(scale=0.01, size=3)
    x[3:6] = scale * rng.normal(scale=0.01, size=3)
    x[6:9] = v[:3] + scale * rng.normal(scale=0.02, size=3)
    x[9:12] = scale * rng.normal(scale=0.02, size=3)
    return x


def output_acceleration(state: np.ndarray, tensions: np.ndarray) -> np.ndarray:
    """y_ddot from the rigid-body dynamics (3) (not from output_dynamics): [v_dot; T w_dot + T_dot w]."""
    theta, omega = state[3:6], state[9:12]
    W = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, state[0:3], theta)
    acc = platform_acceleration(ROBOT, rotation_zyx(theta), omega, W @ tensions)
    t = omega_to_euler_rate(theta)
    t_dot = omega_to_euler_rate_derivative(theta, t @ omega)
    return np.concatenate((acc[:3], t @ acc[3:] + t_dot @ omega))


def constraint_lhs(state, tensions, reference, epsilon, epsilon_bar):
    """L_FV + L_GV b + (c3/eps) V + (1/eps_bar)||L_GV||^2 from scratch (closed-form P)."""
    y_d, yd_dot, yd_ddot = reference
    eta = np.concatenate(
        (
            state[0:3] - y_d[:3],
            state[3:6] - y_d[3:],
            state[6:9] - yd_dot[:3],
            omega_to_euler_rate(state[3:6]) @ state[9:12] - yd_dot[3:],
        )
    )
    i_eps = np.diag(np.concatenate((np.full(6, 1.0 / epsilon), np.ones(6))))
    p = closed_form_p()
    p_eps = i_eps @ p @ i_eps
    c3 = 25.0 / np.linalg.eigvalsh(p)[-1]
    b = output_acceleration(state, tensions) - yd_ddot
    eta_dot = np.concatenate((eta[6:], b))  # chain: eta_dot = F eta + G b
    rate = 2.0 * eta @ p_eps @ eta_dot
    lg = 2.0 * p_eps[:, 6:].T @ eta
    iss = 0.0 if epsilon_bar is None else float(lg @ lg) / epsilon_bar
    decay = c3 / epsilon * float(eta @ p_eps @ eta) + iss
    return rate + decay, abs(rate) + decay


@pytest.mark.parametrize("name", ["res_iss_clf_qp", "clf_qp"])
def test_clf_qp_step_satisfies_its_constraint_and_bounds(name):
    config = load_control_config()
    controller = make_controller(name, ROBOT, config)
    gains = config.res_iss_clf_qp if name == "res_iss_clf_qp" else config.clf_qp
    traj = Trajectory.from_scenario(SCENARIO)
    rng = np.random.default_rng(7)
    lower = ROBOT.tension_min.copy()
    upper = ROBOT.tension_max.copy()
    upper[1] = 30.0  # a managed (reduced) upper bound
    binding = 0
    for k in range(40):
        t = 0.23 * k
        x = perturbed_state(rng, t)
        step = controller_step(controller, ROBOT, traj, t, x, lower, upper)
        out = step.output
        assert out.qp_status == QP_SOLVED
        u = out.tensions_proposal
        assert np.all(u >= lower) and np.all(u <= upper)
        np.testing.assert_allclose(out.wrench, step.wrench_matrix @ u, atol=1e-12)
        lhs, scale = constraint_lhs(x, u, (step.y_d, step.yd_dot, step.yd_ddot), gains.epsilon, gains.epsilon_bar)
        assert lhs <= out.slack + 1e-8 * scale + 1e-12
        assert out.lyapunov_rate <= out.lyapunov_bound + out.slack + 1e-8 * scale + 1e-12
        assert out.lyapunov_rate - out.lyapunov_bound == pytest.approx(lhs, abs=1e-7 * scale)
        binding += abs(lhs - out.slack) < 1e-6 * scale
    assert binding > 20  # the CLF row is the active feedback, not a vacuous check


def test_iss_term_tightens_the_constraint():
    """Kolathaya sign: (1/eps_bar)||L_GV||^2 on the left makes the decrease condition stricter."""
    config = load_control_config()
    iss = make_controller("res_iss_clf_qp", ROBOT, config)
    no_iss = replace(config, res_iss_clf_qp=replace(config.res_iss_clf_qp, epsilon_bar=None))
    plain = make_controller("res_iss_clf_qp", ROBOT, no_iss)
    traj = Trajectory.from_scenario(SCENARIO)
    x = perturbed_state(np.random.default_rng(3), 2.0)
    a = controller_step(iss, ROBOT, traj, 2.0, x, ROBOT.tension_min, ROBOT.tension_max).output
    b = controller_step(plain, ROBOT, traj, 2.0, x, ROBOT.tension_min, ROBOT.tension_max).output
    lg = 2.0 * iss.clf.p_eps[:, 6:].T @ a.error
    assert a.lyapunov == b.lyapunov
    assert a.lyapunov_bound == pytest.approx(b.lyapunov_bound - float(lg @ lg) / 1.7, rel=1e-12)
    assert a.lyapunov_rate < b.lyapunov_rate  # more damping


def test_qp_failure_falls_back_inside_the_bounds_and_is_flagged(monkeypatch):
    config = load_control_config()
    traj = Trajectory.from_scenario(SCENARIO)
    x = perturbed_state(np.random.default_rng(5), 1.0)
    lower, upper = ROBOT.tension_min, np.full(8, 60.0)
    # solver stopped at its iteration limit everywhere: gravity hold first, then previous tensions
    starved = replace(config, qp=QPSettings(eps_abs=1e-12, max_iter=1, polish=False))
    controller = make_controller("res_iss_clf_qp", ROBOT, starved)
    first = controller_step(controller, ROBOT, traj, 1.0, x, lower, upper).output
    assert first.qp_status == QP_MAX_ITER and first.fallback == "gravity_hold"
    second = controller_step(controller, ROBOT, traj, 1.02, x, lower, upper).output
    assert second.fallback == "previous_tensions"
    for out in (first, second):
        assert np.all(out.tensions_proposal >= lower) and np.all(out.tensions_proposal <= upper)
        assert np.all(np.isfinite(out.wrench))
        assert out.lyapunov_rate <= out.lyapunov_bound + out.slack + 1e-9
    # only the CLF QP fails: least squares of the RES-LQR nominal acceleration without the CLF row
    real = controllers.solve_box_qp
    calls = []

    def failing_once(*args, **kwargs):
        calls.append(kwargs.get("in_matrix") is not None)
        result = real(*args, **kwargs)
        return result._replace(status=STATUS_MAX_ITER) if len(calls) == 1 else result

    monkeypatch.setattr(controllers, "solve_box_qp", failing_once)
    controller = make_controller("res_iss_clf_qp", ROBOT, config)
    out = controller_step(controller, ROBOT, traj, 1.0, x, lower, upper).output
    assert calls == [True, False] and out.fallback == "nominal_least_squares" and out.qp_status == QP_MAX_ITER
    assert np.all(out.tensions_proposal >= lower) and np.all(out.tensions_proposal <= upper)

    # non-finite solution counts as a failure too
    def non_finite(*args, **kwargs):
        result = real(*args, **kwargs)
        return result._replace(x=np.full(args[1].shape[0], np.nan)) if "in_matrix" in kwargs else result

    monkeypatch.setattr(controllers, "solve_box_qp", non_finite)
    out = controller_step(make_controller("res_iss_clf_qp", ROBOT, config), ROBOT, traj, 1.0, x, lower, upper).output
    assert out.qp_status == QP_INFEASIBLE and np.all(np.isfinite(out.tensions_proposal))


# ---- PID --------------------------------------------------------------------------------------
def test_pid_wrench_inverts_the_output_dynamics():
    config = load_control_config()
    pid = make_controller("pid", ROBOT, config)
    traj = Trajectory.from_scenario(SCENARIO)
    rng = np.random.default_rng(11)
    for k in range(10):
        t = 0.9 * k
        x = perturbed_state(rng, t, scale=5.0)
        step = controller_step(pid, ROBOT, traj, t, x, ROBOT.tension_min, ROBOT.tension_max)
        out = step.output
        assert out.qp_status == QP_NOT_RUN and out.tensions_proposal.size == 0
        e, e_dot = out.error[:6], out.error[6:]
        g = config.pid
        a = step.yd_ddot - g.kd * e_dot - g.kp * e - g.ki * pid.integral
        # independent inverse: F = m (a_p + g e_z); tau = I_w (E th_dd + E_dot th_d) + w x I_w w
        theta, omega = x[3:6], x[9:12]
        i_w = world_inertia(ROBOT.inertia, rotation_zyx(theta))
        theta_dot = omega_to_euler_rate(theta) @ omega
        h = 1e-7
        e_dot_m = (euler_rate_to_omega(theta + h * theta_dot) - euler_rate_to_omega(theta - h * theta_dot)) / (2 * h)
        omega_dot = euler_rate_to_omega(theta) @ a[3:] + e_dot_m @ theta_dot
        expected = np.concatenate(
            (ROBOT.mass * (a[:3] + [0, 0, ROBOT.gravity]), i_w @ omega_dot + np.cross(omega, i_w @ omega))
        )
        np.testing.assert_allclose(out.wrench, expected, rtol=1e-6, atol=1e-6)
        # and the rigid-body dynamics with that wrench give back the commanded output acceleration
        theta_dd = (
            omega_to_euler_rate(theta) @ (platform_acceleration(ROBOT, rotation_zyx(theta), omega, out.wrench)[3:])
            + omega_to_euler_rate_derivative(theta, theta_dot) @ omega
        )
        np.testing.assert_allclose(theta_dd, a[3:], atol=1e-9)
        np.testing.assert_allclose(
            inverse_output_dynamics(ROBOT, x, a, np.r_[0, 0, -ROBOT.gravity, 0, 0, 0])[:3], expected[:3]
        )


def test_pid_integral_is_advanced_by_the_tick_period_and_clamped():
    config = load_control_config()
    pid = make_controller("pid", ROBOT, config)
    traj = Trajectory.from_scenario(SCENARIO)
    y, v, _ = traj.sample(0.0)
    x = np.concatenate((y[:3] + [0.001, 0, 0], y[3:], v[:3], v[3:]))
    controller_step(pid, ROBOT, traj, 0.0, x, ROBOT.tension_min, ROBOT.tension_max)
    assert not np.any(pid.integral)  # first tick: no elapsed time
    controller_step(pid, ROBOT, traj, 0.02, x, ROBOT.tension_min, ROBOT.tension_max)
    e = x[0] - traj.sample(0.02)[0][0]
    assert pid.integral[0] == pytest.approx(0.02 * e)
    g = config.pid
    band = g.ki[0] * g.integral_limit[0] / g.kp[0]  # 33 mm: Kp |e| = Ki z_max
    for k in range(2, 40):  # 0.9 band off the moving reference: inside the band, integrated until the clamp
        y, v, _ = traj.sample(0.02 * k)
        x = np.concatenate((y[:3] + [0.9 * band, 0, 0], y[3:], v[:3], v[3:]))
        controller_step(pid, ROBOT, traj, 0.02 * k, x, ROBOT.tension_min, ROBOT.tension_max)
    assert pid.integral[0] == g.integral_limit[0]


def test_pid_integrates_conditionally_and_bounds_the_step_after_a_gap():
    """Anti-windup (PidController): an axis whose error is beyond Ki z_max / Kp is not integrated
    (the others are), and a tick after a gap integrates at most MAX_INTEGRAL_STEP of its error."""
    config = load_control_config()
    g = config.pid
    band = g.ki * g.integral_limit / g.kp
    traj = Trajectory.from_scenario(SCENARIO)
    y, v, _ = traj.sample(0.0)
    pid = make_controller("pid", ROBOT, config)
    x = np.concatenate((y[:3] + [0.5 * band[0], 2.0 * band[1], 0], y[3:], v[:3], v[3:]))
    controller_step(pid, ROBOT, traj, 0.0, x, ROBOT.tension_min, ROBOT.tension_max)
    out = controller_step(pid, ROBOT, traj, 0.02, x, ROBOT.tension_min, ROBOT.tension_max).output
    e = out.error[:6]
    assert pid.integral[0] == pytest.approx(0.02 * e[0]) and pid.integral[0] != 0.0  # inside: integrated
    assert pid.integral[1] == 0.0  # outside the band: not integrated (before: 0.02 e_y)
    before = pid.integral.copy()
    out = controller_step(pid, ROBOT, traj, 0.02 + 0.32, x, ROBOT.tension_min, ROBOT.tension_max).output  # a stall
    assert pid.integral[0] - before[0] == pytest.approx(controllers.MAX_INTEGRAL_STEP * out.error[0])
    assert controllers.MAX_INTEGRAL_STEP < 0.32
    # the helper alone, against its equation
    rng = np.random.default_rng(3)
    for _ in range(50):
        z = rng.uniform(-1.0, 1.0, 6) * g.integral_limit
        err = rng.uniform(-2.0, 2.0, 6) * band
        got = controllers.integrate_conditionally(z, err, 0.02, g)
        inside = g.kp * np.abs(err) <= g.ki * g.integral_limit
        want = np.clip(z + np.where(inside, err * 0.02, 0.0), -g.integral_limit, g.integral_limit)
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("name", ["pid", "pid_matched"])
def test_the_pid_integration_step_bound_is_two_control_periods_of_the_scenario(name):
    """At 20 Hz (period 0.05 s) a regular tick integrates its whole period (a fixed 0.04 s bound
    would have cut the integral gain to 80 %), and a gap at most 2 x 0.05 s."""
    config = load_control_config()
    traj = Trajectory.from_scenario(SCENARIO)
    y, v, _ = traj.sample(0.0)
    x = np.concatenate((y[:3] + [0.001, 0, 0], y[3:], v[:3], v[3:]))
    assert make_controller(name, ROBOT, config).max_step == pytest.approx(0.04)  # the bundled 50 Hz default
    pid = make_controller(name, ROBOT, config, 0.05)
    assert pid.max_step == pytest.approx(0.1)
    if name == "pid_matched":
        return  # Ki = 0: nothing integrates
    controller_step(pid, ROBOT, traj, 0.0, x, ROBOT.tension_min, ROBOT.tension_max)
    out = controller_step(pid, ROBOT, traj, 0.05, x, ROBOT.tension_min, ROBOT.tension_max).output
    assert pid.integral[0] == pytest.approx(0.05 * out.error[0]) and pid.integral[0] != 0.0
    before = pid.integral.copy()
    out = controller_step(pid, ROBOT, traj, 0.05 + 0.4, x, ROBOT.tension_min, ROBOT.tension_max).output
    assert pid.integral[0] - before[0] == pytest.approx(0.1 * out.error[0])
    with pytest.raises(ControlConfigError, match="control_period"):
        make_controller(name, ROBOT, config, 0.0)


# ---- configuration ------------------------------------------------------------------------------
def bundled_dict() -> dict:
    return yaml.safe_load(controllers.bundled_control_config().read_text())


@pytest.mark.parametrize(
    "path, value, field",
    [
        (("res_iss_clf_qp", "epsilon"), 1.5, "res_iss_clf_qp.epsilon"),
        (("res_iss_clf_qp", "epsilon_bar"), -1.0, "res_iss_clf_qp.epsilon_bar"),
        (("clf_qp", "slack_weight"), "1.0e6", "clf_qp.slack_weight"),  # YAML 1.1 reads 1.0e6 as a string
        (("pid", "kp"), [1, 2, 3], "pid.kp"),
        (("qp", "max_iter"), 0, "qp.max_iter"),
        (("allocator", "wrench_tolerance"), float("nan"), "allocator.wrench_tolerance"),
    ],
)
def test_invalid_config_names_the_field(path, value, field):
    data = bundled_dict()
    data[path[0]][path[1]] = value
    with pytest.raises(ControlConfigError, match=field.replace(".", r"\.")):
        control_config_from_dict(data)
    data = bundled_dict()
    del data["pid"]
    with pytest.raises(ControlConfigError, match="'pid'"):
        control_config_from_dict(data)
    with pytest.raises(ControlConfigError, match="controller 'foo'"):
        make_controller("foo", ROBOT, load_control_config())


def test_bundled_config_values():
    config = load_control_config()
    assert (config.care_q, config.care_r) == (25.0, 1.0)
    g = config.res_iss_clf_qp
    assert (g.epsilon, g.epsilon_bar) == (0.5, 1.7) and g.slack_weight == 1e8
    assert config.clf_qp.epsilon == 1.0 and config.clf_qp.epsilon_bar is None
    assert issubclass(ControlConfigError, ValueError)


def test_status_constants_match_the_message():
    from cdpr_msgs.msg import ControllerStatus

    assert (
        controllers.QP_SOLVED,
        controllers.QP_MAX_ITER,
        controllers.QP_INFEASIBLE,
        controllers.QP_NOT_RUN,
        controllers.QP_STALE_INPUT,
    ) == (
        ControllerStatus.QP_SOLVED,
        ControllerStatus.QP_MAX_ITER,
        ControllerStatus.QP_INFEASIBLE,
        ControllerStatus.QP_NOT_RUN,
        ControllerStatus.QP_STALE_INPUT,
    )
