"""Closed-loop tracking of the obstacle-free reference and ISS under a constant push.

A minimal local loop (no simulator package): RK4 on cdpr_model.dynamics.state_derivative at the
plant step with straight cables (W from the true pose at every stage), the controller and the
allocator at the control rate through cdpr_control.controllers.control_tick, zero-order hold of
the tensions. The CLF constraint (17) is re-evaluated independently with numpy at every tick.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import QP_SOLVED, TickResult, control_tick, load_control_config, make_controller
from cdpr_control.trajectory import Trajectory
from cdpr_model.dynamics import platform_acceleration, state_derivative
from cdpr_model.kinematics import (
    omega_to_euler_rate,
    omega_to_euler_rate_derivative,
    rotation_zyx,
    straight_wrench_matrix,
)
from cdpr_model.scenario import load_scenario

SCENARIO = load_scenario("free")
ROBOT = SCENARIO.robot
PUSH = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # N, constant external wrench on the platform


@dataclass
class Run:
    times: np.ndarray  # plant steps [s]
    errors: np.ndarray  # (n, 6) y - y_d at the plant steps
    states: list  # state at each control tick
    ticks: list  # TickResult per control tick

    @property
    def position_error(self) -> np.ndarray:
        return np.linalg.norm(self.errors[:, :3], axis=1)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.position_error**2)))

    @property
    def max(self) -> float:
        return float(np.max(self.position_error))


def simulate(name: str, config=None, external=None, duration=SCENARIO.duration, plant_dt=0.01, decimation=2) -> Run:
    config = config or load_control_config()
    controller = make_controller(name, ROBOT, config)
    allocator = TensionAllocator(config.allocator)
    traj = Trajectory.from_scenario(SCENARIO)
    lower, upper = ROBOT.tension_min, ROBOT.tension_max
    x = np.concatenate((SCENARIO.start_position, SCENARIO.start_orientation, np.zeros(6)))

    def f(state, tensions):
        W = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, state[0:3], state[3:6])
        return state_derivative(ROBOT, state, W @ tensions, external)

    steps = int(round(duration / plant_dt))
    times, errors, states, ticks = [], [], [], []
    tensions = None
    for k in range(steps + 1):
        t = k * plant_dt
        y_d = traj.sample(t)[0]
        times.append(t)
        errors.append(np.concatenate((x[0:3] - y_d[:3], x[3:6] - y_d[3:])))
        assert np.all(np.isfinite(x)) and np.linalg.norm(errors[-1][:3]) < 1.0, f"{name} diverged at t = {t:.2f} s"
        if k == steps:
            break
        if k % decimation == 0:
            tick = control_tick(controller, allocator, ROBOT, traj, t, x, lower, upper)
            states.append(x.copy())
            ticks.append(tick)
            tensions = tick.tensions
        k1 = f(x, tensions)
        k2 = f(x + 0.5 * plant_dt * k1, tensions)
        k3 = f(x + 0.5 * plant_dt * k2, tensions)
        k4 = f(x + plant_dt * k3, tensions)
        x = x + plant_dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return Run(np.array(times), np.array(errors), states, ticks)


def closed_form_p(q: float = 25.0) -> np.ndarray:
    p12 = math.sqrt(q)
    p22 = math.sqrt(q + 2.0 * p12)
    return np.kron(np.array([[p12 * p22, p12], [p12, p22]]), np.eye(6))


def clf_constraint(state, tensions, tick: TickResult, epsilon, epsilon_bar):
    """LHS of (17) at `tensions`, from the rigid-body dynamics (3) and the closed-form P:
    returns (lhs, scale, binding tolerance scale)."""
    step = tick.step
    theta, omega = state[3:6], state[9:12]
    t_mat = omega_to_euler_rate(theta)
    eta = np.concatenate(
        (state[0:3] - step.y_d[:3], theta - step.y_d[3:], state[6:9] - step.yd_dot[:3], t_mat @ omega - step.yd_dot[3:])
    )
    W = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, state[0:3], theta)
    acc = platform_acceleration(ROBOT, rotation_zyx(theta), omega, W @ tensions)
    y_ddot = np.concatenate((acc[:3], t_mat @ acc[3:] + omega_to_euler_rate_derivative(theta, t_mat @ omega) @ omega))
    b = y_ddot - step.yd_ddot
    i_eps = np.concatenate((np.full(6, 1.0 / epsilon), np.ones(6)))
    p = closed_form_p()
    p_eps = i_eps[:, None] * p * i_eps[None, :]
    c3 = 25.0 / np.linalg.eigvalsh(p)[-1]
    rate = 2.0 * eta @ p_eps @ np.concatenate((eta[6:], b))
    lg = 2.0 * p_eps[:, 6:].T @ eta
    decay = c3 / epsilon * float(eta @ p_eps @ eta) + (0.0 if epsilon_bar is None else float(lg @ lg) / epsilon_bar)
    return rate + decay, abs(rate) + decay, float(np.linalg.norm(lg))


def report(label: str, run: Run) -> None:
    rot = np.sqrt(np.mean(np.sum(run.errors[:, 3:] ** 2, axis=1)))
    print(f"\n{label}: position RMS {run.rms * 1e3:.3f} mm, max {run.max * 1e3:.3f} mm; orientation RMS {rot:.2e} rad")


@pytest.fixture(scope="module")
def free_runs() -> dict[str, Run]:
    return {name: simulate(name) for name in ("res_iss_clf_qp", "clf_qp", "pid")}


@pytest.mark.parametrize(
    "name, rms_bar, max_bar, angle_bar",
    [
        ("res_iss_clf_qp", 2e-3, 5e-3, 5e-3),
        ("pid", 2e-3, 5e-3, 5e-3),
        ("clf_qp", 1e-2, 1e-2, 2e-2),  # nominal CLF-QP: eps = 1, no ISS damping: tracks, loosely
    ],
)
def test_free_tracking(free_runs, name, rms_bar, max_bar, angle_bar):
    run = free_runs[name]
    report(f"free / {name}", run)
    assert run.rms <= rms_bar and run.max <= max_bar  # m
    assert np.max(np.abs(run.errors[:, 3:])) < angle_bar  # rad
    for tick in run.ticks:
        alloc = tick.allocation
        assert alloc.feasible and alloc.wrench_error <= 1e-6
        assert np.all(alloc.tensions >= ROBOT.tension_min) and np.all(alloc.tensions <= ROBOT.tension_max)
        if name != "pid":
            assert tick.step.output.qp_status == QP_SOLVED


def test_controllers_rank_as_expected(free_runs):
    """RES scaling and the ISS damping stiffen the CLF controller: RES-ISS tracks far better."""
    assert free_runs["res_iss_clf_qp"].rms < 0.25 * free_runs["clf_qp"].rms


@pytest.mark.parametrize("name", ["res_iss_clf_qp", "clf_qp"])
def test_clf_constraint_holds_at_every_tick(free_runs, name):
    config = load_control_config()
    gains = config.res_iss_clf_qp if name == "res_iss_clf_qp" else config.clf_qp
    run = free_runs[name]
    binding = 0
    worst_slack = 0.0
    for state, tick in zip(run.states, run.ticks):
        out = tick.step.output
        # at the controller's tensions u ...
        lhs, scale, lg_norm = clf_constraint(state, out.tensions_proposal, tick, gains.epsilon, gains.epsilon_bar)
        assert lhs <= out.slack + 1e-9 * scale + 1e-13, (lhs, out.slack)
        # ... and at the applied (allocated) tensions, W tau = W u to 1e-6
        lhs_applied, _, _ = clf_constraint(state, tick.tensions, tick, gains.epsilon, gains.epsilon_bar)
        assert lhs_applied <= out.slack + 1e-9 * scale + 1e-6 * lg_norm + 1e-13
        binding += lhs > -1e-6 * scale
        worst_slack = max(worst_slack, out.slack / max(scale, 1e-12))
    print(f"\n{name}: CLF row binding at {binding}/{len(run.ticks)} ticks, largest slack/scale {worst_slack:.2e}")
    assert binding > len(run.ticks) // 2  # the constraint is what produces the feedback
    assert max(tick.step.output.slack for tick in run.ticks) < 1e-7  # [1/s]: ~ z / (2 p_delta), negligible
    assert worst_slack < 1e-2


def steady(run: Run, window: float = 1.0) -> float:
    return float(np.max(run.position_error[run.times >= run.times[-1] - window]))


def iss_runs(epsilon_bars, duration, plant_dt, decimation):
    config = load_control_config()
    runs = {}
    for eb in epsilon_bars:
        cfg = replace(config, res_iss_clf_qp=replace(config.res_iss_clf_qp, epsilon_bar=eb))
        runs[eb] = simulate(
            "res_iss_clf_qp", cfg, external=PUSH, duration=duration, plant_dt=plant_dt, decimation=decimation
        )
    return runs


def check_iss(runs: dict[float, Run], label: str) -> None:
    print(f"\nISS, constant 10 N along x, {label}:")
    print("  eps_bar   max error [mm]   steady (last 1 s) [mm]   final V_eps   ISS bound eps*eps_bar*|d|^2/(4 c3)")
    c3 = 25.0 / np.linalg.eigvalsh(closed_form_p())[-1]
    d = np.linalg.norm(PUSH[:3]) / ROBOT.mass  # output-acceleration disturbance [m/s^2]
    for eb, run in runs.items():
        bound = 0.5 * eb * d**2 / (4.0 * c3)
        final_v = run.ticks[-1].step.output.lyapunov
        print(f"  {eb:7.2f}   {run.max * 1e3:14.3f}   {steady(run) * 1e3:22.3f}   {final_v:11.4f}   {bound:.4f}")
        assert run.max < 0.1
        assert final_v <= 1.05 * bound  # continuous-time ISS bound, 5 % allowance for sampling
    maxima = [run.max for run in runs.values()]
    steadies = [steady(run) for run in runs.values()]
    assert all(a > b for a, b in itertools.pairwise(maxima)), maxima
    assert all(a > b for a, b in itertools.pairwise(steadies)), steadies


def test_iss_error_shrinks_with_eps_bar_at_the_nominal_rate():
    """50 Hz control: eps_bar = 1.7, 0.5, 0.2. (eps_bar = 0.1 is beyond the sampled-data limit at
    50 Hz: the ISS damping 2 p22 / eps_bar = 118 1/s exceeds 2 / T_c = 100 1/s.)"""
    check_iss(iss_runs((1.7, 0.5, 0.2), SCENARIO.duration, 0.01, 2), "control 50 Hz, plant 100 Hz")


def test_iss_error_shrinks_with_eps_bar_down_to_0_1_at_a_fast_rate():
    """eps_bar = 1.7, 0.5, 0.1 with the loop sampled fast enough for eps_bar = 0.1 (control 200 Hz)."""
    check_iss(iss_runs((1.7, 0.5, 0.1), 4.0, 0.0025, 2), "control 200 Hz, plant 400 Hz, 4 s")
