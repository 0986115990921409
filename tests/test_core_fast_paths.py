"""The hot-path rewrites of the cores (docs/notes/s5-core.md) against their definitions.

Each fast form is checked on random inputs against an independent evaluation of what it computes
(numpy's own routine or the textbook formula), bit for bit where the rewrite keeps the operations
and their order, and otherwise to rounding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdpr_collision.bounds import TensionBoundManager
from cdpr_collision.detector import DetectionOutput
from cdpr_common.topics import KIND_CABLE, NOMINAL
from cdpr_control.controllers import (
    ClfQpController,
    control_inputs,
    load_control_config,
    make_controller,
    output_error,
)
from cdpr_control.trajectory import Trajectory
from cdpr_model.dynamics import output_dynamics
from cdpr_model.kinematics import cross3, cross_rows, rotation_zyx
from cdpr_model.scenario import load_scenario
from cdpr_model.timebase import seconds_to_ns
from cdpr_sim.simulator import PlantSimulator
from cdpr_sim.wrapping import Cylinder, WrapMemory, _closed_form, _project, _segment_hits_cylinder, advance_wrap

REFERENCE = load_scenario("reference")
ROBOT = REFERENCE.robot
RNG = np.random.default_rng(20261215)


def test_cross_rows_and_cross3_equal_the_cross_product():
    for _ in range(300):
        a, b = RNG.standard_normal((8, 3)), RNG.standard_normal((8, 3)) * 10.0
        rows = cross_rows(a, b)
        assert rows.shape == (3, 8)
        componentwise = np.array([[x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]]
                                  for x, y in zip(a.tolist(), b.tolist())]).T  # fmt: skip
        assert np.array_equal(rows, componentwise)  # the same products and differences
        np.testing.assert_allclose(rows, np.cross(a, b).T, rtol=0, atol=1e-14)
        assert np.array_equal(cross3(a[0], b[0]), componentwise[:, 0])
        assert np.array_equal(cross3(tuple(a[0]), list(b[0])), componentwise[:, 0])


def test_output_error_equals_its_definition_across_the_angle_wrap():
    for _ in range(300):
        state = RNG.uniform(-4.0, 4.0, 12)
        y_d, y_dot, yd_dot = RNG.uniform(-4.0, 4.0, 6), RNG.standard_normal(6), RNG.standard_normal(6)
        eta = output_error(state, y_dot, y_d, yd_dot)
        angle = state[3:6] - y_d[3:6]
        wrapped = (angle + np.pi) % (2.0 * np.pi) - np.pi  # wrap_angle's definition
        expected = np.concatenate((state[:3] - y_d[:3], wrapped, y_dot - yd_dot))
        assert np.array_equal(eta, expected)
        assert np.all(eta[3:6] >= -np.pi) and np.all(eta[3:6] < np.pi)
        # independent of the modulo: the wrapped error differs from the raw one by whole turns
        np.testing.assert_allclose(np.sin(eta[3:6]), np.sin(angle), atol=1e-12)
        np.testing.assert_allclose(np.cos(eta[3:6]), np.cos(angle), atol=1e-12)


def test_output_dynamics_with_the_geometry_rotation_is_unchanged():
    for _ in range(100):
        state = np.concatenate((RNG.uniform(-0.3, 0.3, 3) + REFERENCE.start_position, RNG.uniform(-0.4, 0.4, 3)))
        state = np.concatenate((state, RNG.standard_normal(6)))
        w = RNG.standard_normal((6, ROBOT.cable_count))
        given = output_dynamics(ROBOT, state, w, rotation_zyx(state[3:6]))
        own = output_dynamics(ROBOT, state, w)
        for x, y in zip(given, own):
            assert np.array_equal(x, y)


def test_clf_qp_data_equal_the_definition(monkeypatch):
    """H = 2 blockdiag(G_p^T G_p + lambda I, 1), g = [2 G_p^T (F_p - yd_ddot); 0] reach the solver."""
    import cdpr_control.controllers as controllers

    config = load_control_config()
    controller = make_controller("res_iss_clf_qp", ROBOT, config)
    assert isinstance(controller, ClfQpController)
    seen = []
    real = controllers.solve_box_qp

    def spy(hessian, gradient, *args, **kwargs):
        seen.append((hessian.copy(), gradient.copy()))
        return real(hessian, gradient, *args, **kwargs)

    monkeypatch.setattr(controllers, "solve_box_qp", spy)
    trajectory = Trajectory.from_scenario(REFERENCE)
    m = ROBOT.cable_count
    for t in (0.3, 1.1, 2.7):
        state = np.concatenate((trajectory.sample(t)[0] + RNG.normal(0.0, 0.01, 6), RNG.normal(0.0, 0.05, 6)))
        inputs = control_inputs(ROBOT, t, state, ROBOT.tension_min, ROBOT.tension_max, trajectory.sample(t))
        seen.clear()
        controller.compute(inputs)
        hessian, gradient = seen[0]
        lam = config.res_iss_clf_qp.regularization
        expected_h = np.zeros((m + 1, m + 1))
        expected_h[:m, :m] = 2.0 * (np.einsum("ki,kj->ij", inputs.G_p, inputs.G_p) + lam * np.eye(m))
        expected_h[m, m] = 2.0
        expected_g = np.concatenate((2.0 * np.einsum("ki,k->i", inputs.G_p, inputs.F_p - inputs.yd_ddot), [0.0]))
        np.testing.assert_allclose(hessian, expected_h, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(gradient, expected_g, rtol=1e-13, atol=1e-13)
        assert np.array_equal(hessian, hessian.T)


def _random_cylinder() -> Cylinder:
    axis = RNG.standard_normal(3)
    return Cylinder(center=RNG.uniform(-0.5, 0.5, 3), axis=axis, radius=RNG.uniform(0.03, 0.3), length=1.5)


def test_projected_exit_points_give_the_same_closed_form_and_onset_test():
    for _ in range(200):
        cyl = _random_cylinder()
        a_pts = RNG.uniform(-2.0, 2.0, (8, 3))
        b_pts = RNG.uniform(-0.6, 0.6, (8, 3))
        projected = cyl.projected(a_pts)
        assert cyl.projected(a_pts) is projected  # memoised per point set
        for a_pt, b_pt, proj in zip(a_pts.tolist(), b_pts.tolist(), projected):
            # _project = coordinates along the cylinder's orthonormal basis (e1, e2, axis) about c
            np.testing.assert_allclose(proj, (np.asarray(a_pt) - cyl.center) @ cyl._basis, atol=1e-14)
            assert _segment_hits_cylinder(a_pt, b_pt, cyl, proj) == _segment_hits_cylinder(a_pt, b_pt, cyl)
            for side in (1, -1):
                assert _closed_form(a_pt, b_pt, cyl, side, 0.5, proj) == _closed_form(a_pt, b_pt, cyl, side, 0.5)
        assert _project(a_pts[0].tolist(), cyl) == projected[0]


def test_advance_wrap_with_a_reused_cylinder_equals_a_fresh_one():
    """The memo on a static obstacle is keyed by the point set: other exit points get their own."""

    def cylinder() -> Cylinder:  # from the same raw fields (a re-normalised axis could differ in its last bit)
        return Cylinder(center=np.array([0.0, 0.0, 1.0]), axis=np.array([0.0, 1.0, 0.2]), radius=0.05, length=0.6)

    cyl = cylinder()
    wraps = 0
    a_pts = np.array([[sx * 2.0, sy * 2.0, 3.0] for sx in (-1, 1) for sy in (-1, 1)] + [[-1.0, 0.0, 2.0]] * 4)
    for _ in range(50):
        b_pts = 0.3 * RNG.standard_normal((8, 3)) + np.array([0.0, 0.0, 0.6])
        memory = WrapMemory.unwrapped(8)
        for shifted in (a_pts, a_pts + 0.01):
            fresh = cylinder()
            mem_a, geo_a = advance_wrap(shifted, b_pts, cyl, memory)
            mem_b, geo_b = advance_wrap(shifted, b_pts, fresh, memory)
            assert np.array_equal(mem_a.side, mem_b.side) and np.array_equal(mem_a.arc, mem_b.arc)
            assert np.array_equal(geo_a.length, geo_b.length)
            assert np.array_equal(geo_a.unit_at_anchor, geo_b.unit_at_anchor)
            wraps += int(np.count_nonzero(mem_a.side))
    assert wraps > 0  # the onset test and the closed form were exercised


def test_plant_length_rates_follow_an_assigned_state():
    """The step-end lever arms are reused only while the state is the step's end state."""
    plant = PlantSimulator(REFERENCE)
    for _ in range(3):
        plant.step(plant.hold_tensions())
    x = plant.state

    def rates_from_scratch(state: np.ndarray) -> np.ndarray:
        lever = ROBOT.anchors @ rotation_zyx(state[3:6]).T
        anchor_velocity = state[6:9] + np.cross(state[9:12], lever)
        return -np.sum(plant._geometry.unit_at_anchor * anchor_velocity, axis=1)

    np.testing.assert_allclose(plant.length_rates(), rates_from_scratch(x), atol=1e-13)
    moved = x.copy()
    moved[3:6] += (0.1, -0.2, 0.3)
    moved[9:12] = (0.5, -0.4, 0.3)
    plant.state = moved
    np.testing.assert_allclose(plant.length_rates(), rates_from_scratch(moved), atol=1e-13)
    snapshot_anchors = moved[:3] + ROBOT.anchors @ rotation_zyx(moved[3:6]).T
    np.testing.assert_allclose(plant.anchors_world(), snapshot_anchors, atol=1e-15)


@pytest.mark.parametrize("horizon", [0.0, 0.02])
def test_manager_quiet_steps_are_nominal_and_leave_the_schedules_alone(horizon):
    """Steps with every cable nominal and no contact (the manager's short cut) give the nominal
    bounds and do not move any schedule; a contact after them ramps from phase 0 as usual."""
    manager = TensionBoundManager(ROBOT, hold_horizon=horizon)
    m = ROBOT.cable_count
    state = np.concatenate((REFERENCE.start_position, np.zeros(9)))
    dt = REFERENCE.plant_period
    none = DetectionOutput.none(m)
    on = DetectionOutput(0, True, 2, KIND_CABLE, 0, 0, np.zeros(m), np.zeros(6), np.zeros(m))
    quiet_seen = 0
    for k in range(700):
        t = k * dt
        in_contact = 1.0 <= t < 1.3
        idle_before = all(s.idle for s in manager.schedules)
        before = [(s.anchor_time, s.anchor_phase, s.direction, s.end_time, s.started) for s in manager.schedules]
        out = manager.update(seconds_to_ns(t), on if in_contact else none, state)
        if idle_before and not in_contact:
            quiet_seen += 1
            assert np.array_equal(out.upper, ROBOT.tension_max) and np.array_equal(out.upper_held, ROBOT.tension_max)
            assert np.array_equal(out.lower, ROBOT.tension_min) and np.array_equal(out.limits, ROBOT.tension_min)
            assert np.all(out.phases == NOMINAL) and np.all(out.schedules == 0.0) and out.cable == 0
            after = [(s.anchor_time, s.anchor_phase, s.direction, s.end_time, s.started) for s in manager.schedules]
            assert after == before
        if in_contact and math.isclose(t, 1.1):
            assert out.upper[1] < ROBOT.tension_max[1]  # the ramp started from the quiet steps' phase 0
    assert quiet_seen > 300  # before the contact and after the full restore (1.3 s + hold + ramp)
