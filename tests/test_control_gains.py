"""Effective closed-loop gains (cdpr_control.gains) against the controllers' own ticks, matched
baselines, and the disturbance observer against its closed-form response.

Analytic gains come from P, c3, eps, eps_bar (min-norm solution with the CLF row active) or the PID
gains; the numerical ones are central finite differences of the controller's tick (QP through
proxsuite + allocator) at rest on the reference start pose.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cdpr_control.allocator import TensionAllocator
from cdpr_control.clf import ResClf
from cdpr_control.controllers import CONTROLLER_NAMES, load_control_config, make_controller
from cdpr_control.gains import analytic_gains, clf_effective_gains, numerical_gains, relative_difference
from cdpr_control.trajectory import Trajectory
from cdpr_control.variants import AccelerationDisturbanceObserver, res_iss_effective_gains
from cdpr_model.scenario import load_scenario

SCENARIO = load_scenario("reference")
ROBOT = SCENARIO.robot
CONFIG = load_control_config()


def test_res_iss_gains_closed_form_per_axis():
    """k = c3 p11/(2 p12 eps^2) + 2 p12/(eps eps_bar), evaluated by hand from the per-axis CARE
    solution of the double integrator with Q = 25 I, R = 1: p12 = sqrt(q), p22 = sqrt(q + 2 p12),
    p11 = p12 p22."""
    q, eps, eps_bar = 25.0, 0.5, 1.7
    p12 = math.sqrt(q)
    p22 = math.sqrt(q + 2 * p12)
    p11 = p12 * p22
    lam_max = 0.5 * (p11 + p22 + math.sqrt((p11 - p22) ** 2 + 4 * p12**2))
    c3 = q / lam_max
    k = c3 * p11 / (2 * p12 * eps**2) + 2 * p12 / (eps * eps_bar)
    d = p12 / (eps * p22) + c3 / (2 * eps) + 2 * p22 / eps_bar
    gains = clf_effective_gains(ResClf(eps, q, 1.0), eps_bar)
    np.testing.assert_allclose(gains.stiffness, k, rtol=1e-10)
    np.testing.assert_allclose(gains.damping, d, rtol=1e-10)
    assert 21.3 < k < 21.5 and 9.4 < d < 9.5  # the 21.4 s^-2 and 9.5 s^-1


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_analytic_gains_match_numerical_linearisation(name):
    controller = make_controller(name, ROBOT, CONFIG)
    analytic = analytic_gains(controller, CONFIG)
    numerical = numerical_gains(
        controller, TensionAllocator(CONFIG.allocator), ROBOT, Trajectory.from_scenario(SCENARIO)
    )
    assert np.all(relative_difference(analytic.stiffness, numerical.stiffness) < 0.01), (analytic, numerical)
    assert np.all(relative_difference(analytic.damping, numerical.damping) < 0.01), (analytic, numerical)
    if name.startswith("pid") or name == "res_iss_clf_qp_do":
        # integral: one tick dt later (PID: rectangle rule; observer: k (1 - exp(-L T)) / T)
        scale = np.maximum(analytic.integral, 1.0)
        assert np.all(np.abs(analytic.integral - numerical.integral) / scale < 0.01), (analytic, numerical)


@pytest.mark.parametrize("epsilon", [1.0, 0.5, 0.2])
def test_matched_baselines_follow_epsilon(epsilon):
    config = replace(CONFIG, res_iss_clf_qp=replace(CONFIG.res_iss_clf_qp, epsilon=epsilon))
    target = res_iss_effective_gains(config)
    for name in ("pid_matched", "clf_qp_matched"):
        gains = analytic_gains(make_controller(name, ROBOT, config), config)
        np.testing.assert_allclose(gains.natural_frequency, target.natural_frequency, rtol=1e-8)
        np.testing.assert_allclose(gains.damping_ratio, target.damping_ratio, rtol=1e-8)


def _observe(bandwidth, dt, disturbance, steps):
    """Observer on y_ddot = a_k + d(t) with a known model acceleration a_k held over each tick;
    y_dot integrated exactly (the tick's velocity increment T a_k + integral of d)."""
    obs = AccelerationDisturbanceObserver(bandwidth)
    rng = np.random.default_rng(3)
    y_dot = np.zeros(6)
    estimates = []
    for k in range(steps + 1):
        t = k * dt
        estimates.append(obs.update(t, y_dot).copy())
        a = rng.normal(size=6)
        obs.commit(a)
        y_dot = y_dot + dt * a + disturbance(t, t + dt)
    return np.array(estimates)


def test_observer_constant_disturbance_closed_form():
    """d constant: d_hat(t_k) = d (1 - exp(-L t_k)) exactly at the ticks."""
    d = np.array([0.3, -0.2, 1.0, 0.5, -0.7, 0.05])
    bw, dt, n = 20.0, 0.02, 60
    est = _observe(bw, dt, lambda t0, t1: d * (t1 - t0), n)
    t = np.arange(n + 1) * dt
    np.testing.assert_allclose(est, d[None, :] * (1 - np.exp(-bw * t))[:, None], atol=1e-12)


def test_observer_ramp_disturbance_closed_form():
    """d = rho t: continuous response rho (t - (1 - exp(-L t))/L); the sampled observer sees each
    tick's mean disturbance one tick late, so it lags the continuous one by at most rho T."""
    rho = np.array([1.0, -2.0, 0.5, 0.1, 3.0, -1.0])
    bw, dt, n = 20.0, 0.02, 150
    est = _observe(bw, dt, lambda t0, t1: rho * 0.5 * (t1**2 - t0**2), n)
    t = np.arange(n + 1) * dt
    closed = rho[None, :] * (t - (1 - np.exp(-bw * t)) / bw)[:, None]
    assert np.all(np.abs(est - closed) <= np.abs(rho) * dt + 1e-12)
    # steady state: lag rho / L (+ the sampling lag, between 0 and rho T)
    lag = rho * t[-1] - est[-1]
    assert np.all(np.abs(lag - rho / bw) <= np.abs(rho) * dt)
    # exact sampled steady state: d_hat_k sums beta exp(-L T j) times the tick means rho (t - T/2 - j T),
    # a lag rho (T / beta - T / 2) (-> rho / L as T -> 0)
    beta = 1 - math.exp(-bw * dt)
    np.testing.assert_allclose(lag, rho * (dt / beta - dt / 2), rtol=1e-9)


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_cdpr_gains_cli_prints_the_table():
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-m", "cdpr_bringup", "gains", "--controller", "pid_matched"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    x_row = next(line for line in res.stdout.splitlines() if line.strip().startswith("x "))
    k, d = (float(v) for v in x_row.split()[1:3])
    assert abs(k - 21.43) < 0.01 and abs(d - 9.468) < 0.001, res.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "cdpr_bringup", "gains", "--controller", "nope"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "invalid choice" in bad.stderr
