"""cdpr_model against independent computations: description validation, kinematics,
output dynamics, QP polish, feasibility."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.optimize import linprog, minimize
from scipy.spatial.transform import Rotation

from cdpr_model.description import DescriptionError, description_from_dict, load_description
from cdpr_model.dynamics import output_dynamics, state_derivative
from cdpr_model.feasibility import (
    _CHECK_SETTINGS,
    can_produce,
    hold_wrench,
    line_certificate,
    lowest_feasible_upper_bound,
    wrench_feasibility,
)
from cdpr_model.kinematics import (
    euler_rate_to_omega,
    euler_to_quaternion,
    omega_to_euler_rate,
    omega_to_euler_rate_derivative,
    quaternion_to_euler,
    rotation_zyx,
    stacked_wrench_map,
    straight_wrench_matrix,
)
from cdpr_model.qp import solve_box_qp

RNG = np.random.default_rng(42)


PUBLISHED_CRAFT = Path(__file__).parent / "data" / "craft_published.yaml"


def test_bundled_description_matches_the_published_geometry():
    published = yaml.safe_load(PUBLISHED_CRAFT.read_text())
    robot = load_description()
    np.testing.assert_array_equal(robot.exit_points, published["exit_points"])
    np.testing.assert_array_equal(robot.anchors, published["anchors"])
    assert robot.mass == 10.0 and robot.cable_count == 8
    np.testing.assert_array_equal(np.diag(robot.inertia), [0.0987, 0.0987, 0.1307])


def _base():
    return yaml.safe_load(open(load_description().source))


@pytest.mark.parametrize(
    "mutate,field",
    [
        (lambda d: d.update(anchors=d["anchors"][:7]), "anchors"),
        (lambda d: d["assumed"].update(mass=-1.0), "mass"),
        (lambda d: d["assumed"].update(inertia_diag=[0.1, -0.1, 0.1]), "inertia"),
        (
            lambda d: (d["assumed"].pop("inertia_diag"), d.update(inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])),
            "inertia",
        ),
        (lambda d: d["assumed"].update(tension_min=100.0), "tension_min"),
        (lambda d: d.update(exit_points=[[0, 0, "x"]] * 8), "exit_points"),
        (lambda d: d.pop("exit_points"), "exit_points"),
        (lambda d: d.update(pulley_radius=0.02), "pulley_radius.*not modelled"),
        (lambda d: d.update(pulley_radius=-0.02), "pulley_radius"),
    ],
)
def test_invalid_description_names_the_field(mutate, field):
    data = _base()
    mutate(data)
    with pytest.raises(DescriptionError, match=field):
        description_from_dict(data)


def test_invalid_yaml_file_is_reported(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("exit_points: [[0, 0\n")
    with pytest.raises(DescriptionError, match="invalid YAML"):
        load_description(bad)


def test_rotation_and_euler_rates_against_scipy_and_finite_differences():
    for _ in range(20):
        th = RNG.uniform([-1, -1.2, -3], [1, 1.2, 3])
        scipy_r = Rotation.from_euler("ZYX", th[::-1]).as_matrix()
        np.testing.assert_allclose(rotation_zyx(th), scipy_r, atol=1e-14)
        np.testing.assert_allclose(omega_to_euler_rate(th) @ euler_rate_to_omega(th), np.eye(3), atol=1e-12)
        q = euler_to_quaternion(th)
        np.testing.assert_allclose(np.abs(q @ Rotation.from_matrix(scipy_r).as_quat()), 1.0, atol=1e-12)
        np.testing.assert_allclose(quaternion_to_euler(q), th, atol=1e-12)
        # omega from a finite difference of R(theta(t)) along theta_dot = T omega
        w = RNG.normal(size=3)
        thd = omega_to_euler_rate(th) @ w
        h = 1e-6
        r_dot = (rotation_zyx(th + h * thd) - rotation_zyx(th - h * thd)) / (2 * h)
        skew = r_dot @ rotation_zyx(th).T
        np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], w, atol=1e-7)
        t_dot_fd = (omega_to_euler_rate(th + h * thd) - omega_to_euler_rate(th - h * thd)) / (2 * h)
        np.testing.assert_allclose(omega_to_euler_rate_derivative(th, thd), t_dot_fd, atol=1e-7)


def test_stacked_wrench_map_gives_resultant_force_and_sum_of_cross_products():
    r, f = RNG.normal(size=(8, 3)), RNG.normal(size=(8, 3))
    wrench = stacked_wrench_map(r) @ f.ravel()
    np.testing.assert_allclose(wrench[:3], f.sum(0), atol=1e-13)
    np.testing.assert_allclose(wrench[3:], np.cross(r, f).sum(0), atol=1e-13)


def test_output_dynamics_equals_the_derivative_of_y_dot():
    """y_ddot = F_p + G_p u equals d/dt [v; T omega] along the dynamics (3)."""
    robot = load_description()
    for _ in range(10):
        x = np.concatenate([[1.8, 2.2, 0.9] + RNG.normal(0, 0.1, 3), RNG.normal(0, 0.2, 3), RNG.normal(0, 0.3, 6)])
        u = RNG.uniform(5, 50, 8)
        w = straight_wrench_matrix(robot.exit_points, robot.anchors, x[0:3], x[3:6])
        f_p, g_p, y_dot = output_dynamics(robot, x, w)
        xdot = state_derivative(robot, x, w @ u)
        h = 1e-6

        def y_dot_of(s: np.ndarray) -> np.ndarray:
            return np.concatenate([s[6:9], omega_to_euler_rate(s[3:6]) @ s[9:12]])

        y_ddot_fd = (y_dot_of(x + h * xdot) - y_dot_of(x - h * xdot)) / (2 * h)
        np.testing.assert_allclose(f_p + g_p @ u, y_ddot_fd, atol=1e-6)
        np.testing.assert_allclose(y_dot, y_dot_of(x), atol=1e-15)


def test_polished_qp_matches_an_independent_solver_and_is_deterministic():
    solved = 0
    for _ in range(15):
        n = 8
        a = RNG.normal(size=(6, n))
        lb, ub = np.full(n, 1.0), np.full(n, 40.0)
        x0 = lb + (RNG.uniform(5, 50, n) - 5) / 45 * (ub - lb)  # a point of the box (the same draws as before)
        c = RNG.normal(size=(1, n))
        if (c @ x0)[0] > (c @ (lb + ub) / 2)[0]:
            x0 = lb + ub - x0  # reflected through the box's centre: c x0 <= c (lb + ub) / 2, so feasible
        b = a @ x0
        h = np.eye(n) + 0.1 * np.diag(RNG.uniform(size=n))
        g = RNG.normal(size=n)
        res = solve_box_qp(h, g, lb, ub, a, b, c, np.array([-np.inf]), np.array([float((c @ (lb + ub) / 2)[0])]))
        # feasible by construction (before: 10 of the 15 had no solution and were skipped)
        assert res.solved, res.status
        solved += 1
        again = [
            solve_box_qp(h, g, lb, ub, a, b, c, np.array([-np.inf]), np.array([float((c @ (lb + ub) / 2)[0])])).x
            for _ in range(20)
        ]
        assert all(np.array_equal(res.x, x) for x in again)
        # (loop values bound as defaults: the callbacks run inside this iteration anyway)
        c_max = float((c @ (lb + ub) / 2)[0])
        ref = minimize(
            lambda x, h=h, g=g: 0.5 * x @ h @ x + g @ x,
            res.x + 0.01,
            jac=lambda x, h=h, g=g: h @ x + g,
            method="SLSQP",
            bounds=list(zip(lb, ub)),
            constraints=[
                {"type": "eq", "fun": lambda x, a=a, b=b: a @ x - b, "jac": lambda x, a=a: a},
                {"type": "ineq", "fun": lambda x, c=c, c_max=c_max: c_max - c @ x, "jac": lambda x, c=c: -c},
            ],
            options={"ftol": 1e-14, "maxiter": 500},
        )
        np.testing.assert_allclose(res.x, ref.x, atol=1e-5)
        # KKT: stationarity with proxsuite's sign convention
        np.testing.assert_allclose(h @ res.x + g + a.T @ res.y + c.T @ res.z + res.z_box, 0, atol=1e-8)
    assert solved == 15


def test_feasibility_against_linear_programming():
    robot = load_description()
    p = np.array([1.784, 2.23, 0.869])
    w = straight_wrench_matrix(robot.exit_points, robot.anchors, p, np.zeros(3))
    need = hold_wrench(robot.gravity_wrench)
    res = wrench_feasibility(w, need, robot.tension_min, robot.tension_max)
    assert res.feasible and np.linalg.norm(w @ res.tensions - need) < 1e-6
    lowest = lowest_feasible_upper_bound(w, need, robot.tension_min, robot.tension_max, 1)
    ref = linprog(np.eye(8)[1], A_eq=w, b_eq=need, bounds=list(zip(robot.tension_min, robot.tension_max)))
    assert lowest == pytest.approx(ref.fun, abs=1e-9)
    heavy = hold_wrench(replace(robot, mass=400.0).gravity_wrench)
    bad = wrench_feasibility(w, heavy, robot.tension_min, robot.tension_max)
    assert not bad.feasible and np.all(bad.tensions <= robot.tension_max) and np.all(bad.tensions >= robot.tension_min)


def test_line_certificate_against_linear_programming_and_stage_one():
    """The supervisor's check shape (one cable fixed at tau_min, 7 free, W 6 x 8) on random poses,
    upper bounds and wrench scales: a certificate is only given where HiGHS finds the box
    feasible, it is given wherever stage 1's QP says feasible with room to spare, and can_produce
    (certificate, else the QP) agrees with stage 1's QP on every problem; not decided for other
    shapes, an empty box or NaN."""
    from cdpr_model.distribution import distribute_tensions

    robot = load_description()
    rng = np.random.default_rng(7)
    need = hold_wrench(robot.gravity_wrench)
    counts = {"certified": 0, "infeasible": 0}
    for trial in range(300):
        p = np.array([1.784, 2.23, 0.869]) + rng.uniform(-0.5, 0.5, 3)
        w = straight_wrench_matrix(robot.exit_points, robot.anchors, p, rng.uniform(-0.1, 0.1, 3))
        i = trial % 8
        upper = robot.tension_min + (robot.tension_max - robot.tension_min) * rng.uniform(0.1, 1.0, 8)
        upper[i] = robot.tension_min[i]
        wrench = need * rng.uniform(0.5, 1.6)
        certified = line_certificate(w, wrench, robot.tension_min, upper)
        lp = linprog(np.zeros(8), A_eq=w, b_eq=wrench, bounds=list(zip(robot.tension_min, upper)), method="highs")
        stage1 = distribute_tensions(w, wrench, robot.tension_min, upper, settings=_CHECK_SETTINGS, fallback=False)
        if certified:
            counts["certified"] += 1
            last = (w, wrench, upper)
            assert lp.status == 0 and stage1.feasible
        else:
            counts["infeasible"] += lp.status != 0
        assert can_produce(w, wrench, robot.tension_min, upper) == stage1.feasible
    assert counts["certified"] >= 50 and counts["infeasible"] >= 20  # both kinds occurred
    w, wrench, upper = last  # a certified problem: the same problem with another shape, empty or NaN is not
    assert line_certificate(w, wrench, robot.tension_min, upper)
    free_all = upper.copy()
    free_all[free_all == robot.tension_min] = robot.tension_max[free_all == robot.tension_min]
    assert not line_certificate(w, wrench, robot.tension_min, free_all)  # 8 free tensions: two free directions
    empty = upper.copy()
    empty[3] = robot.tension_min[3] - 1.0  # upper < lower
    assert not line_certificate(w, wrench, robot.tension_min, empty)
    assert not line_certificate(w, wrench * np.nan, robot.tension_min, upper)


def test_anchor_velocities_are_v_plus_omega_cross_r():
    from cdpr_model.kinematics import anchor_velocities

    v, w, r = RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=(8, 3))
    np.testing.assert_allclose(anchor_velocities(v, w, r), v + np.cross(w, r), atol=1e-14)
