"""Lyapunov evidence along a recorded trajectory (cdpr_control.lyapunov_evidence) against the
controller's own V_eps and a known external push."""

from __future__ import annotations

import numpy as np

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_control.controllers import load_control_config, make_controller
from cdpr_control.lyapunov_evidence import clf_row_margin, lyapunov_evidence
from cdpr_control.trajectory import Trajectory
from cdpr_model.scenario import load_scenario

PUSH = load_scenario("push")
ROBOT = PUSH.robot


def _run():
    loop = ClosedLoop(PUSH, "res_iss_clf_qp", management=False)
    rec = loop.run(int(round(6.0 / PUSH.plant_period))).arrays()
    traj = Trajectory.from_scenario(PUSH)
    refs = [traj.sample(t) for t in rec["time"]]
    y_d = np.array([r[0] for r in refs])
    yd_dot = np.array([r[1] for r in refs])
    tensions = np.vstack((rec["applied"][1:], rec["applied"][-1:]))  # tensions applied over [t_k, t_k+1]
    controller = make_controller("res_iss_clf_qp", ROBOT, load_control_config())
    ev = lyapunov_evidence(
        controller.clf, controller.gains.epsilon_bar, ROBOT, rec["time"], rec["true_state"], y_d, yd_dot, tensions
    )
    return rec, ev


def test_recorded_v_equals_controller_v_and_push_is_recovered():
    rec, ev = _run()
    ticks = np.searchsorted(rec["time"], rec["tick_time"])
    # V from the recorded state and reference = the controller's V_eps (noise-free measurement)
    np.testing.assert_allclose(ev.value[ticks], rec["lyapunov"], rtol=1e-9, atol=1e-15)
    # d_hat on the output acceleration during the 20 N push plateau (4.2 .. 4.8 s) = F / m along x
    plateau = (ev.time > 4.25) & (ev.time < 4.75)
    expected = 20.0 / ROBOT.mass
    np.testing.assert_allclose(ev.disturbance[plateau, 0], expected, rtol=0.03)
    before = (ev.time > 1.0) & (ev.time < 3.9)
    assert np.all(np.abs(ev.disturbance[before, 0]) < 0.05 * expected)
    # the measured rate is the finite difference of V
    np.testing.assert_allclose(ev.rate[:-1], np.diff(ev.value) / np.diff(ev.time))
    # the row margin of the model terms is >= 0 (slack included) at every tick
    assert np.all(clf_row_margin(rec["lyapunov_rate"], rec["lyapunov_bound"], rec["slack"]) >= -1e-9)


def test_iss_bound_is_the_comparison_solution():
    """V_bar solves V_bar_dot = -l V_bar + (eps_bar/4)|d_hat|^2 exactly for the piecewise-constant
    |d_hat|: check against scipy's zero-order-hold discretisation of that first-order system."""
    from scipy.signal import cont2discrete

    _, ev = _run()
    controller = make_controller("res_iss_clf_qp", ROBOT, load_control_config())
    lam, eps_bar, T = controller.clf.decay_rate, controller.gains.epsilon_bar, PUSH.plant_period
    a, b, *_ = cont2discrete((np.array([[-lam]]), np.array([[eps_bar / 4]]), np.eye(1), np.zeros((1, 1))), T)
    bound = [ev.value[0]]
    for k in range(ev.time.size - 1):
        bound.append(a[0, 0] * bound[-1] + b[0, 0] * ev.disturbance_norm[k] ** 2)
    np.testing.assert_allclose(ev.iss_bound, bound, rtol=1e-9)
