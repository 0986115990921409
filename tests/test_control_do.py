"""res_iss_clf_qp_do design (cdpr_control.variants): the per-axis CLF rows against the single RES-ISS
row they sum to, the row inequalities in a closed-loop run, and the observer's velocity-noise gain
against a Monte-Carlo estimate and the noise-matched bandwidth rule behind control.yaml's value."""

from __future__ import annotations

import numpy as np

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_control.controllers import QP_SOLVED, load_control_config, make_controller
from cdpr_control.variants import (
    AccelerationDisturbanceObserver,
    noise_matched_bandwidth,
    observer_noise_gain,
    res_iss_effective_gains,
)
from cdpr_model.scenario import load_scenario

CONFIG = load_control_config(None)
REFERENCE = load_scenario("reference")


def test_axis_rows_sum_to_the_single_row():
    """sum_i V_i, L_FV_i, decay_i = V_eps, L_FV, decay of ClfQpController; L_GV_i = (L_GV)_i."""
    controller = make_controller("res_iss_clf_qp_do", REFERENCE.robot, CONFIG)
    rng = np.random.default_rng(11)
    for _ in range(20):
        eta = rng.normal(scale=0.05, size=12)
        value, lf, lg, decay = controller.axis_terms(eta)
        v_single, lf_single, lg_single, decay_single = controller.constraint_terms(eta)
        np.testing.assert_allclose(
            [value.sum(), lf.sum(), decay.sum()], [v_single, lf_single, decay_single], rtol=1e-12, atol=1e-14
        )
        np.testing.assert_allclose(lg, lg_single, rtol=1e-12, atol=1e-14)
        assert np.all(value >= 0)


def test_axis_rows_hold_in_a_closed_loop_run():
    """On `reference` (managed, 6 s through the contact) every tick's total rate <= bound + slack, and the
    QP solved; the per-axis rows are what the controller used (V = sum of the axis values)."""
    loop = ClosedLoop(REFERENCE, "res_iss_clf_qp_do", True)
    rec = loop.run(round(6.0 / REFERENCE.plant_period)).arrays()
    assert np.all(rec["lyapunov_rate"] <= rec["lyapunov_bound"] + rec["slack"] + 1e-6), np.max(
        rec["lyapunov_rate"] - rec["lyapunov_bound"] - rec["slack"]
    )
    assert np.all(rec["qp_status"] == QP_SOLVED)
    values = np.array([loop.controller.axis_terms(eta)[0].sum() for eta in rec["error"]])
    np.testing.assert_allclose(rec["lyapunov"], values, rtol=1e-9, atol=1e-15)


def test_observer_noise_gain_monte_carlo():
    """White velocity noise sigma into the observer (model acceleration 0): std(d_hat) / sigma equals
    observer_noise_gain(L, T) = (beta/T) sqrt(2/(2 - beta)) within the Monte-Carlo error (2 %)."""
    rng = np.random.default_rng(5)
    for bandwidth in (5.0, 9.959, 20.0, 40.0):
        obs = AccelerationDisturbanceObserver(bandwidth)
        sigma, period = 1e-3, 0.02
        estimates = []
        for k in range(20001):
            estimates.append(obs.update(k * period, rng.normal(scale=sigma, size=6)).copy())
            obs.commit(np.zeros(6))
        measured = np.std(np.array(estimates[200:])) / sigma
        np.testing.assert_allclose(measured, observer_noise_gain(bandwidth, period), rtol=0.02)


def test_bundled_bandwidth_is_the_noise_matched_rule():
    """control.yaml's observer_bandwidth is the rule's value at 50 Hz (not a tuned number), and at that
    bandwidth the observer's noise gain equals the CLF damping."""
    damping = float(res_iss_effective_gains(CONFIG).damping[0])
    period = REFERENCE.plant_period * REFERENCE.control_decimation
    rule = noise_matched_bandwidth(damping, period)
    np.testing.assert_allclose(CONFIG.observer_bandwidth, rule, rtol=1e-4)
    np.testing.assert_allclose(observer_noise_gain(rule, period), damping, rtol=1e-10)
    assert noise_matched_bandwidth(damping, period / 2) < rule  # faster tick: slightly lower L (9.70 at 100 Hz)
