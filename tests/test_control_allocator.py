"""Tension distribution (1): exactness, bounds, KKT optimality (independent numpy and scipy
checks), infeasible wrenches and solver failures."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog, lsq_linear, minimize

import cdpr_model.distribution as distribution_module
from cdpr_control.allocator import (
    ALLOCATION_CLIPPED,
    ALLOCATION_EXACT,
    ALLOCATION_LEAST_SQUARES,
    ALLOCATION_SCALED,
    AllocatorSettings,
    TensionAllocator,
)
from cdpr_control.controllers import load_control_config
from cdpr_model.feasibility import can_produce, hold_wrench
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.qp import STATUS_MAX_ITER
from cdpr_model.scenario import load_scenario

ROBOT = load_scenario("free").robot
M = ROBOT.cable_count


def random_pose(rng: np.random.Generator) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = [rng.uniform(1.2, 2.5), rng.uniform(1.8, 3.0), rng.uniform(0.5, 1.3)]
    x[3:6] = rng.normal(scale=0.03, size=3)
    return x


def kkt_certificate(W, w, tau, lower, upper, tol=1e-7):
    """Solve tau + W^T nu - mu_l + mu_u = 0 for the multipliers with numpy (least squares over the
    active set read off tau); returns (stationarity residual, mu_l, mu_u)."""
    at_lower = tau - lower <= tol
    at_upper = (upper - tau <= tol) & ~at_lower
    columns = [W.T, -np.eye(M)[:, at_lower], np.eye(M)[:, at_upper]]
    a = np.hstack(columns)
    mult, *_ = np.linalg.lstsq(a, -tau, rcond=None)
    residual = float(np.linalg.norm(a @ mult + tau))
    n_l = int(at_lower.sum())
    return residual, mult[6 : 6 + n_l], mult[6 + n_l :]


def feasible_cases(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for k in range(count):
        x = random_pose(rng)
        W = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, x[:3], x[3:6])
        lower = ROBOT.tension_min.copy()
        upper = ROBOT.tension_max.copy()
        if k % 3 == 1:
            upper[rng.integers(M)] = rng.uniform(1.0, 20.0)  # a managed (reduced) bound
        # a wrench produced by tensions inside the bounds, some at the bounds
        tau0 = rng.uniform(lower, upper)
        tau0[rng.integers(M)] = lower[0]
        yield x, W, W @ tau0, lower, upper


@pytest.mark.parametrize("configured", [False, True], ids=["default_settings", "bundled_allocator_settings"])
def test_feasible_wrench_is_reproduced_with_minimum_norm_and_kkt_holds(configured):
    # bundled: the allocator as the stack runs it (control.yaml: unpolished, cdpr_model.qp's defaults)
    alloc = TensionAllocator(load_control_config().allocator) if configured else TensionAllocator()
    active = 0
    for _x, W, w, lower, upper in feasible_cases(60):
        res = alloc.allocate(W, w, lower, upper)
        tau = res.tensions
        assert res.feasible and res.status == ALLOCATION_EXACT
        assert np.linalg.norm(W @ tau - w) <= 1e-6 and res.wrench_error <= 1e-6
        assert np.all(tau >= lower) and np.all(tau <= upper)
        residual, mu_l, mu_u = kkt_certificate(W, w, tau, lower, upper)
        assert residual < 1e-6
        assert np.all(mu_l >= -1e-6) and np.all(mu_u >= -1e-6)
        active += mu_l.size + mu_u.size
        # independent solver: SLSQP on the same problem, its optimum cannot be lower
        scale = 1e-3  # objective in kN^2 keeps SLSQP's line search well scaled
        ref = minimize(
            lambda t, s=scale: s * (t @ t),
            np.clip(np.linalg.pinv(W) @ w, lower, upper),
            jac=lambda t, s=scale: 2 * s * t,
            constraints=[{"type": "eq", "fun": lambda t, W=W, w=w: W @ t - w, "jac": lambda t, W=W: W}],
            bounds=list(zip(lower, upper)),
            method="SLSQP",
            options={"ftol": 1e-12, "maxiter": 500},
        )
        assert ref.success, ref.message
        assert np.linalg.norm(W @ ref.x - w) < 1e-6
        assert tau @ tau <= ref.x @ ref.x + 1e-6 * (1.0 + ref.x @ ref.x)
        np.testing.assert_allclose(tau, ref.x, atol=1e-3)
    assert active > 20  # bounds were active in many cases: the sign checks mattered


def test_kkt_certificate_rejects_a_non_optimal_point():
    """The certificate used above can fail: a feasible but non-minimal tension vector."""
    _x, W, w, lower, upper = next(feasible_cases(1, seed=3))
    tau = TensionAllocator().allocate(W, w, lower, upper).tensions
    null = np.linalg.svd(W)[2][-1]
    step = 0.5 * null / np.max(np.abs(null))
    worse = tau + step if np.all(tau + step >= lower) else tau - step
    residual, mu_l, mu_u = kkt_certificate(W, w, worse, lower, upper)
    assert residual > 1e-3 or np.any(mu_l < -1e-6) or np.any(mu_u < -1e-6)


def test_gravity_hold_on_the_path_is_feasible():
    alloc = TensionAllocator()
    rng = np.random.default_rng(8)
    for _ in range(10):
        x = random_pose(rng)
        res = alloc.allocate_at(ROBOT, x, hold_wrench(ROBOT.gravity_wrench), ROBOT.tension_min, ROBOT.tension_max)
        assert res.feasible and np.all(res.tensions >= ROBOT.tension_min)


@pytest.mark.parametrize(
    "wrench",
    [
        np.array([0.0, 0.0, 2000.0, 0.0, 0.0, 0.0]),  # far above what 8 x 100 N can lift
        np.array([0.0, 0.0, -50.0, 0.0, 0.0, 0.0]),  # pushing down: cables cannot push
        np.array([300.0, -200.0, 98.1, 20.0, 0.0, -15.0]),
    ],
)
def test_infeasible_wrench_is_flagged_and_stays_within_bounds(wrench):
    x = np.zeros(12)
    x[:3] = [1.784, 2.230, 0.869]
    W = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, x[:3], x[3:6])
    lower, upper = ROBOT.tension_min, ROBOT.tension_max.copy()
    upper[1] = lower[1]  # cable 2 fully released
    res = TensionAllocator().allocate(W, wrench, lower, upper)
    assert not res.feasible and res.status == ALLOCATION_LEAST_SQUARES
    assert np.all(res.tensions >= lower) and np.all(res.tensions <= upper) and np.all(np.isfinite(res.tensions))
    # the closest wrench within the bounds (independent bounded least squares, scipy)
    ref = lsq_linear(W, wrench, bounds=(lower, upper + 1e-12), tol=1e-12)
    assert res.wrench_error == pytest.approx(np.linalg.norm(W @ res.tensions - wrench))
    assert res.wrench_error <= np.linalg.norm(W @ ref.x - wrench) + 1e-6
    assert res.wrench_error > 1e-3


def test_solver_failure_still_returns_finite_tensions_within_bounds(monkeypatch):
    real = distribution_module.solve_box_qp
    monkeypatch.setattr(
        distribution_module,
        "solve_box_qp",
        lambda *a, **k: real(*a, **k)._replace(status=STATUS_MAX_ITER, x=np.full(a[1].shape[0], np.nan)),
    )
    _x, W, w, lower, upper = next(feasible_cases(1, seed=5))
    res = TensionAllocator().allocate(W, w, lower, upper)
    assert res.status == ALLOCATION_CLIPPED and np.all(np.isfinite(res.tensions))
    assert np.all(res.tensions >= lower) and np.all(res.tensions <= upper)
    assert res.feasible == (res.wrench_error <= 1e-6)


# ---- scaled fallback (w_hold + s dw) ------------------------------------------------------------


def reference_pose_matrix() -> np.ndarray:
    x = np.zeros(12)
    x[:3] = [1.784, 2.230, 0.869]
    return straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, x[:3], x[3:6])


def largest_scale_by_linprog(W, hold, delta, lower, upper) -> float:
    """Independent LP (HiGHS): max s s.t. W tau - s dw = w_hold, lower <= tau <= upper, 0 <= s <= 1."""
    cost = np.zeros(M + 1)
    cost[M] = -1.0
    res = linprog(
        cost,
        A_eq=np.hstack([W, -delta[:, None]]),
        b_eq=hold,
        bounds=[*zip(lower, upper), (0.0, 1.0)],
        method="highs",
    )
    assert res.status == 0, res.message
    return float(res.x[M])


@pytest.mark.parametrize(
    ("acceleration", "released"),
    [
        ([35.0, 0.0, 0.0, 0.0, 0.0, 0.0], False),  # the PID's ask after the stall (Kp 300 x 115 mm), in x
        ([20.0, -25.0, 10.0, 5.0, -3.0, 8.0], False),  # forces and torques together
        ([0.0, 0.0, -15.0, 0.0, 0.0, 0.0], False),  # faster than free fall: the cables would have to push
        ([3.0, 4.0, 0.0, 2.0, 0.0, 0.0], True),  # cable 2 released (managed bound)
    ],
)
def test_scaled_fallback_keeps_the_hold_and_the_largest_producible_part_of_the_rest(acceleration, released):
    W = reference_pose_matrix()
    lower, upper = ROBOT.tension_min, ROBOT.tension_max.copy()
    if released:
        upper[1] = lower[1]
    hold = hold_wrench(ROBOT.gravity_wrench)
    delta = ROBOT.mass * np.asarray(acceleration)
    wrench = hold + delta
    assert can_produce(W, hold, lower, upper) and not can_produce(W, wrench, lower, upper)
    res = TensionAllocator.holding(ROBOT).allocate(W, wrench, lower, upper)
    s = res.scale
    assert res.status == ALLOCATION_SCALED and not res.feasible and 0.0 <= s < 1.0
    assert np.all(res.tensions >= lower) and np.all(res.tensions <= upper)
    # W tau = w_hold + s dw: the hold is kept, the rest scaled (direction kept)
    assert np.linalg.norm(W @ res.tensions - (hold + s * delta)) <= 1e-6
    assert res.wrench_error == pytest.approx(np.linalg.norm(W @ res.tensions - wrench))
    # s is maximal to within 3e-6 (s* - 1e-6, or bisection's 1e-6 below it): s producible, s + 3e-6 not ...
    assert can_produce(W, hold + s * delta, lower, upper)
    assert not can_produce(W, hold + (s + 3e-6) * delta, lower, upper)
    # ... and it is the LP's optimum (independent solver)
    assert s == pytest.approx(largest_scale_by_linprog(W, hold, delta, lower, upper), abs=2e-6)
    # the tensions are the minimum-norm distribution (1) of the scaled wrench (the same to rounding:
    # the allocator's dw is w - w_hold, not the test's dw)
    ref = TensionAllocator().allocate(W, hold + s * delta, lower, upper)
    assert ref.feasible and np.allclose(res.tensions, ref.tensions, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("configured", [False, True], ids=["default_settings", "bundled_allocator_settings"])
def test_scaled_fallback_is_exact_at_its_scale_on_random_infeasible_wrenches(configured):
    """Random poses, random large asks, every other case with a released cable, with the default
    and the bundled (unpolished) solver settings: each scaled result reproduces w_hold + s dw to
    the tolerance, and s is within [s* - 3e-6, s*] of an independent LP (HiGHS). The LP's own
    optimum s* is a vertex on the boundary, where (1) can miss by more than the tolerance (it did
    in case 73 of seed 7 before s was backed off)."""
    settings = load_control_config().allocator if configured else AllocatorSettings()
    allocator = TensionAllocator.holding(ROBOT, settings)
    hold = hold_wrench(ROBOT.gravity_wrench)
    rng = np.random.default_rng(7)
    scaled = 0
    for k in range(160):
        x = np.zeros(6)
        x[:3] = [rng.uniform(1.2, 2.5), rng.uniform(1.8, 3.0), rng.uniform(0.5, 1.3)]
        x[3:6] = rng.normal(scale=0.1, size=3)
        W = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, x[:3], x[3:6])
        lower, upper = ROBOT.tension_min.copy(), ROBOT.tension_max.copy()
        if k % 2:
            upper[rng.integers(M)] = lower[0]
        delta = ROBOT.mass * rng.normal(scale=rng.choice([5, 30, 100]), size=6)
        res = allocator.allocate(W, hold + delta, lower, upper)
        if res.status != ALLOCATION_SCALED:
            continue
        scaled += 1
        s = res.scale
        assert np.linalg.norm(W @ res.tensions - (hold + s * delta)) <= settings.wrench_tolerance, k
        s_star = largest_scale_by_linprog(W, hold, delta, lower, upper)
        assert s_star - 3e-6 <= s <= s_star + 1e-9, k
    assert scaled >= 40  # the test exercises the stage (not skipped as exact or least squares)


def test_scaled_fallback_falls_back_to_least_squares_when_even_the_hold_is_infeasible():
    W = reference_pose_matrix()
    lower = ROBOT.tension_min
    upper = lower + 1.0  # far too weak to hold the platform
    hold = hold_wrench(ROBOT.gravity_wrench)
    assert not can_produce(W, hold, lower, upper)
    wrench = hold + ROBOT.mass * np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    res = TensionAllocator.holding(ROBOT).allocate(W, wrench, lower, upper)
    old = TensionAllocator().allocate(W, wrench, lower, upper)
    assert res.status == ALLOCATION_LEAST_SQUARES and np.isnan(res.scale)
    assert np.array_equal(res.tensions, old.tensions)


def test_a_feasible_wrench_is_allocated_bit_identically_with_or_without_a_hold_wrench():
    for _x, W, w, lower, upper in feasible_cases(6, seed=3):
        with_hold = TensionAllocator.holding(ROBOT).allocate(W, w, lower, upper)
        without = TensionAllocator().allocate(W, w, lower, upper)
        assert with_hold.status == ALLOCATION_EXACT and with_hold.scale == 1.0
        assert with_hold.tensions.tobytes() == without.tensions.tobytes()


def test_a_bad_hold_wrench_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="hold_wrench"):
        TensionAllocator(hold_wrench=np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="hold_wrench"):
        TensionAllocator(hold_wrench=np.zeros(3))


def test_infeasible_fallback_is_a_config_choice_defaulting_to_the_contracts_least_squares(tmp_path):
    """control.yaml `allocator.infeasible_fallback`: absent or least_squares -> no hold wrench (the
    least squares of docs/design.md §7); scaled -> the hold wrench -w_g; anything else -> an error
    naming the field."""
    import yaml

    from cdpr_control.allocator import TensionAllocator
    from cdpr_control.controllers import ControlConfigError, bundled_control_config

    bundled = load_control_config()
    assert bundled.allocator.infeasible_fallback == "least_squares"
    assert TensionAllocator.for_robot(ROBOT, bundled.allocator).hold_wrench is None
    data = yaml.safe_load(bundled_control_config().read_text())

    def load_with(value):
        data["allocator"].pop("infeasible_fallback", None)
        if value is not None:
            data["allocator"]["infeasible_fallback"] = value
        path = tmp_path / "control.yaml"
        path.write_text(yaml.safe_dump(data))
        return load_control_config(path)

    assert load_with(None).allocator.infeasible_fallback == "least_squares"
    scaled = TensionAllocator.for_robot(ROBOT, load_with("scaled").allocator)
    np.testing.assert_array_equal(scaled.hold_wrench, hold_wrench(ROBOT.gravity_wrench))
    with pytest.raises(ControlConfigError, match=r"allocator\.infeasible_fallback"):
        load_with("clip")


def test_allocator_settings_refuse_an_unknown_infeasible_fallback_naming_the_field():
    """Built directly (not from control.yaml), a typo must not silently give the least squares."""
    with pytest.raises(ValueError, match=r"infeasible_fallback.*least_squares, scaled.*'scaledd'"):
        AllocatorSettings(infeasible_fallback="scaledd")
