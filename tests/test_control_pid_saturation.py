"""The PID-QP's feedback saturation (cdpr_control.controllers.saturate_feedback, PidController;
docs/design.md §6 "PID-QP") and the LP it shares with the allocator's scaled fallback
(cdpr_model.distribution.largest_producible_scale), against independent computations: HiGHS's
linprog of the same LP, a bisection on s with HiGHS feasibility problems (no proxsuite), the
allocator's own verdict, and the output dynamics (12) of the commanded wrench."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from cdpr_control.allocator import ALLOCATION_EXACT, TensionAllocator
from cdpr_control.clf import ResClf
from cdpr_control.controllers import (
    SATURATION_FALLBACKS,
    ControlInputs,
    PidController,
    allocatable,
    inverse_output_dynamics,
    load_control_config,
    output_acceleration,
    output_error,
    saturate_feedback,
)
from cdpr_model.distribution import largest_producible_scale
from cdpr_model.dynamics import output_dynamics
from cdpr_model.feasibility import hold_wrench
from cdpr_model.scenario import load_scenario
from cdpr_model.types import straight_geometry

ROBOT = load_scenario("free").robot
M = ROBOT.cable_count
CONFIG = load_control_config(None)
SETTINGS = CONFIG.allocator
HOLD = hold_wrench(ROBOT.gravity_wrench)


def pose(p=(1.784, 2.230, 0.869), theta=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.concatenate([p, theta, v, omega]).astype(float)


def wrench_matrix(x: np.ndarray) -> np.ndarray:
    return straight_geometry(ROBOT, x).wrench_matrix


def highs_largest_scale(W, base, delta, lower, upper) -> float:
    """max s s.t. W tau - s delta = base, lower <= tau <= upper, 0 <= s <= 1 (HiGHS)."""
    cost = np.zeros(M + 1)
    cost[M] = -1.0
    res = linprog(
        cost, A_eq=np.hstack([W, -delta[:, None]]), b_eq=base, bounds=[*zip(lower, upper), (0.0, 1.0)], method="highs"
    )
    assert res.status == 0, res.message
    return float(res.x[M])


def highs_producible(W, w, lower, upper) -> bool:
    """Is there tau in [lower, upper] with W tau = w? (a HiGHS feasibility LP, zero cost)"""
    res = linprog(np.zeros(M), A_eq=W, b_eq=w, bounds=list(zip(lower, upper)), method="highs")
    return bool(res.status == 0)


def bisected_scale(W, base, delta, lower, upper, width=1e-7) -> float:
    """Brute force: bisection on s in [0, 1] with HiGHS feasibility (the producible s are an interval from 0)."""
    assert highs_producible(W, base, lower, upper)
    if highs_producible(W, base + delta, lower, upper):
        return 1.0
    low, high = 0.0, 1.0
    while high - low > width:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if highs_producible(W, base + middle * delta, lower, upper) else (low, middle)
    return low


CASES = [
    # (pose, feedback acceleration a_fb (6,) [m/s^2, rad/s^2], released cable or None)
    (pose(), [35.0, 0.0, 0.0, 0.0, 0.0, 0.0], None),  # the PID's ask after the stall (Kp 300 x 115 mm)
    (pose(), [20.0, -25.0, 10.0, 40.0, -30.0, 80.0], None),  # forces and torques together
    (pose(), [0.0, 0.0, -15.0, 0.0, 0.0, 0.0], None),  # faster than free fall: the cables would push
    (pose(theta=(0.2, -0.1, 0.3), v=(0.4, 0.0, -0.2), omega=(1.0, -2.0, 0.5)), [-30.0, 12.0, 6.0, 0, 0, 0], None),
    (pose(p=(1.5, 2.6, 1.0)), [12.0, 16.0, 0.0, 60.0, 0.0, 0.0], 1),  # cable 2 released (managed bound)
]


def case_wrenches(x, feedback, released):
    W = wrench_matrix(x)
    F_p, _G_p, _y_dot = output_dynamics(ROBOT, x, W)
    lower, upper = ROBOT.tension_min, ROBOT.tension_max.copy()
    if released is not None:
        upper[released] = lower[released]
    base = inverse_output_dynamics(ROBOT, x, np.zeros(6), F_p)  # no reference acceleration: compensation only
    wrench = inverse_output_dynamics(ROBOT, x, np.asarray(feedback, dtype=float), F_p)
    return W, F_p, lower, upper, base, wrench


@pytest.mark.parametrize(("x", "feedback", "released"), CASES)
def test_the_shared_lp_gives_the_largest_producible_scale(x, feedback, released):
    """largest_producible_scale (the scaled fallback's LP) against HiGHS's LP and a brute-force
    bisection with HiGHS feasibility problems."""
    W, _F_p, lower, upper, base, wrench = case_wrenches(x, feedback, released)
    delta = wrench - base
    found = largest_producible_scale(
        W, base, delta, lower, upper, tolerance=SETTINGS.wrench_tolerance, settings=SETTINGS.qp
    )
    assert found is not None
    s = found[0]
    assert 0.0 < s < 1.0
    assert s == pytest.approx(highs_largest_scale(W, base, delta, lower, upper), abs=2e-6)
    assert s == pytest.approx(bisected_scale(W, base, delta, lower, upper), abs=2e-6)


@pytest.mark.parametrize(("x", "feedback", "released"), CASES)
def test_saturate_feedback_keeps_the_base_and_scales_the_feedback_to_the_boundary(x, feedback, released):
    W, F_p, lower, upper, base, wrench = case_wrenches(x, feedback, released)
    assert not allocatable(W, wrench, lower, upper, SETTINGS)
    out = saturate_feedback(W, wrench, (base, HOLD), lower, upper, SETTINGS)
    assert out.base == 0 and 0.0 < out.scale < 1.0
    s = out.scale
    # w = w_base + s (w - w_base): the direction of the feedback from the base is kept ...
    assert np.allclose(out.wrench, base + s * (wrench - base), rtol=0.0, atol=1e-9)
    # ... i.e. the output acceleration (12) of the command is the feedback acceleration scaled by s
    assert np.allclose(output_acceleration(ROBOT, x, out.wrench, F_p), s * np.asarray(feedback), atol=1e-7)
    # s is the largest producible (independent LP)
    assert s == pytest.approx(highs_largest_scale(W, base, wrench - base, lower, upper), abs=2e-6)
    # and the allocator (the contract's default, least-squares fallback) produces it exactly
    allocation = TensionAllocator(SETTINGS).allocate(W, out.wrench, lower, upper)
    assert allocation.status == ALLOCATION_EXACT
    assert np.all(allocation.tensions >= lower) and np.all(allocation.tensions <= upper)
    assert np.linalg.norm(W @ allocation.tensions - out.wrench) <= SETTINGS.wrench_tolerance


def test_an_allocatable_wrench_is_returned_unchanged():
    x = pose()
    W, _F_p, lower, upper, base, wrench = case_wrenches(x, [1.0, -0.5, 0.3, 0.2, 0.1, -0.2], None)
    assert highs_producible(W, wrench, lower, upper)
    out = saturate_feedback(W, wrench, (base, HOLD), lower, upper, SETTINGS)
    assert out.wrench is wrench and out.scale == 1.0 and out.base == -1


def test_the_gravity_hold_is_the_base_when_the_compensation_is_not_producible():
    """A fast tumble (|omega| 22 rad/s): the gyroscopic part of w_ff = inverse_output_dynamics(0) is beyond
    the cables; the static hold -w_g still is producible and becomes the base."""
    x = pose(omega=(15.0, -15.0, 5.0))
    W, _F_p, lower, upper, base, wrench = case_wrenches(x, [10.0, 0.0, 0.0, 0.0, 0.0, 0.0], None)
    assert not highs_producible(W, base, lower, upper) and highs_producible(W, HOLD, lower, upper)
    out = saturate_feedback(W, wrench, (base, HOLD), lower, upper, SETTINGS)
    assert out.base == 1 and SATURATION_FALLBACKS[out.base] == "gravity_hold_scaled"
    assert out.scale == pytest.approx(highs_largest_scale(W, HOLD, wrench - HOLD, lower, upper), abs=2e-6)
    assert np.allclose(out.wrench, HOLD + out.scale * (wrench - HOLD), rtol=0.0, atol=1e-9)


def test_no_producible_base_leaves_the_wrench_to_the_allocator():
    x = pose()
    W, _F_p, lower, _upper, base, wrench = case_wrenches(x, [35.0, 0.0, 0.0, 0.0, 0.0, 0.0], None)
    upper = lower + 1.0  # far too weak to hold the platform
    assert not highs_producible(W, HOLD, lower, upper)
    out = saturate_feedback(W, wrench, (base, HOLD), lower, upper, SETTINGS)
    assert out.wrench is wrench and math.isnan(out.scale) and out.base == -1


def test_output_acceleration_inverts_the_inverse_output_dynamics():
    """output_acceleration(w) = F_p + D w and the PID's inverse_output_dynamics(a) = D^-1 (a - F_p),
    checked against G_p u = D W u of cdpr_model.dynamics.output_dynamics (an independent path)."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        x = pose(theta=rng.normal(scale=0.3, size=3), v=rng.normal(size=3), omega=rng.normal(size=3))
        W = wrench_matrix(x)
        F_p, G_p, _ = output_dynamics(ROBOT, x, W)
        u = rng.uniform(ROBOT.tension_min, ROBOT.tension_max)
        assert np.allclose(output_acceleration(ROBOT, x, W @ u, F_p), F_p + G_p @ u, rtol=1e-12, atol=1e-10)
        a = rng.normal(scale=5.0, size=6)
        w = inverse_output_dynamics(ROBOT, x, a, F_p)
        assert np.allclose(output_acceleration(ROBOT, x, w, F_p), a, rtol=1e-12, atol=1e-10)


def pid(saturation=SETTINGS) -> PidController:
    return PidController(
        ROBOT, CONFIG.pid, ResClf(CONFIG.lyapunov_epsilon, CONFIG.care_q, CONFIG.care_r), saturation=saturation
    )


def inputs_at(x: np.ndarray, t: float, y_d: np.ndarray, lower=None, upper=None) -> ControlInputs:
    W = wrench_matrix(x)
    F_p, G_p, y_dot = output_dynamics(ROBOT, x, W)
    lower = ROBOT.tension_min if lower is None else lower
    upper = ROBOT.tension_max if upper is None else upper
    return ControlInputs(t, x, lower, upper, y_d, np.zeros(6), np.zeros(6), W, F_p, G_p, y_dot)


def test_a_feasible_pid_tick_is_bit_identical_with_and_without_the_saturation():
    x = pose()
    y_d = x[:6] + np.array([2e-3, -1e-3, 5e-4, 1e-3, 0.0, -2e-3])
    on, off = pid(), pid(None)
    for k in range(3):
        a, b = on.compute(inputs_at(x, 0.02 * k, y_d)), off.compute(inputs_at(x, 0.02 * k, y_d))
        assert a.wrench.tobytes() == b.wrench.tobytes() and a.lyapunov_rate == b.lyapunov_rate
        assert a.feedback_scale == 1.0 and a.fallback == "" and on.integral.tobytes() == off.integral.tobytes()
    assert np.any(on.integral != 0.0)  # the integral did advance


def test_a_saturated_pid_tick_freezes_the_integral_and_scales_the_feedback():
    """A 115 mm position error (the stall's jump) with a small one in yaw: the wrench of Kp e is
    infeasible; the integral keeps its value, the command is the compensation plus s* times the
    feedback, and the logged rate is that of the commanded acceleration."""
    x = pose()
    controller = pid()
    small = x[:6] + np.array([1e-3, 0.0, 0.0, 0.0, 0.0, 2e-3])  # within the integrating band
    controller.compute(inputs_at(x, 0.0, small))
    controller.compute(inputs_at(x, 0.02, small))
    z_before = controller.integral.copy()
    assert np.any(z_before != 0.0)
    y_d = x[:6] + np.array([0.115, 0.0, 0.0, 0.0, 0.0, 2e-3])  # yaw still integrates (Kp e <= Ki z_max)
    tick = inputs_at(x, 0.04, y_d)
    out = controller.compute(tick)
    assert out.fallback == "feedback_scaled" and 0.0 < out.feedback_scale < 1.0
    assert controller.integral.tobytes() == z_before.tobytes()  # frozen on the saturated tick
    eta = output_error(x, tick.y_dot, y_d, tick.yd_dot)
    g = CONFIG.pid
    feedback = -g.kd * eta[6:] - g.kp * eta[:6] - g.ki * z_before
    base = inverse_output_dynamics(ROBOT, x, np.zeros(6), tick.F_p)
    full = inverse_output_dynamics(ROBOT, x, feedback, tick.F_p)
    s = highs_largest_scale(tick.W, base, full - base, tick.lower, tick.upper)
    assert out.feedback_scale == pytest.approx(s, abs=2e-6)
    assert np.allclose(out.wrench, base + out.feedback_scale * (full - base), rtol=0.0, atol=1e-6)
    terms = controller.clf.terms(eta)
    assert out.lyapunov_rate == pytest.approx(terms.lf + float(terms.lg @ (out.feedback_scale * feedback)), rel=1e-9)
    # without the saturation the same tick integrates yaw and commands the infeasible wrench
    plain = pid(None)
    plain.compute(inputs_at(x, 0.0, small))
    plain.compute(inputs_at(x, 0.02, small))
    raw = plain.compute(tick)
    assert not allocatable(tick.W, raw.wrench, tick.lower, tick.upper, SETTINGS)
    assert plain.integral[5] != z_before[5] and plain.integral[0] == z_before[0]


def test_the_saturation_is_off_in_the_bundled_config_and_uses_the_allocators_settings_when_on():
    from dataclasses import replace

    from cdpr_control.controllers import make_controller

    assert CONFIG.pid_feedback_saturation is False  # the bundled control.yaml: the paper's baseline
    on = replace(CONFIG, pid_feedback_saturation=True)
    for name in ("pid", "pid_matched"):
        assert make_controller(name, ROBOT, CONFIG).saturation is None
        controller = make_controller(name, ROBOT, on)
        assert isinstance(controller, PidController) and controller.saturation == CONFIG.allocator


def test_feedback_saturation_is_a_config_switch_naming_the_field(tmp_path):
    """control.yaml `pid.feedback_saturation`: absent or false -> off; true -> on with the
    allocator's settings; anything else -> an error naming the field."""
    import yaml

    from cdpr_control.controllers import ControlConfigError, bundled_control_config, make_controller

    data = yaml.safe_load(bundled_control_config().read_text())

    def load_with(value):
        data["pid"].pop("feedback_saturation", None)
        if value is not None:
            data["pid"]["feedback_saturation"] = value
        path = tmp_path / "control.yaml"
        path.write_text(yaml.safe_dump(data))
        return load_control_config(path)

    assert load_with(None).pid_feedback_saturation is False
    on = load_with(True)
    for name in ("pid", "pid_matched"):
        controller = make_controller(name, ROBOT, on)
        assert isinstance(controller, PidController) and controller.saturation == on.allocator
    with pytest.raises(ControlConfigError, match=r"'pid\.feedback_saturation'"):
        load_with("yes please")
