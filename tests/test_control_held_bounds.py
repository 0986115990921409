"""No applied excess: the held-interval bound (cdpr_collision.bounds, upper_held) against its closed
form, and applied tensions never above the bound of any plant step in managed in-process runs of
every controller; matched PID vs paper PID on `free`; the disturbance-observer goals on `reference`.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from cdpr_bringup.evaluation.sweep import ControllerSpec, closed_loop_metrics
from cdpr_collision.bounds import ManagerConfig, TensionBoundManager, smoothstep
from cdpr_collision.detector import KIND_CABLE, KIND_NONE, DetectionOutput
from cdpr_control.controllers import CONTROLLER_NAMES
from cdpr_model.scenario import load_scenario
from cdpr_model.timebase import NS_PER_S, seconds_to_ns

REFERENCE = load_scenario("reference")
ROBOT = REFERENCE.robot
M = ROBOT.cable_count
DT = 0.01
HOLD = 0.02


def _contact(stamp_ns: int, on: bool, cable: int = 3) -> DetectionOutput:
    out = DetectionOutput.none(M, stamp_ns)
    return replace(out, in_collision=on, kind=KIND_CABLE if on else KIND_NONE, cable=cable if on else 0)


def test_held_bound_closed_form():
    """Detection at 0.13 s (between ticks of a 0.02 s grid): the ramp starts at the next tick 0.14 s,
    upper(t) = tau_max - sigma((t - 0.14)/T_r) span and upper_held(t) = tau_max - sigma((t + h - 0.14)/T_r) span
    while reducing; after the contact end (1.5 s) the bound holds, then rises (upper_held = upper)."""
    config = ManagerConfig(ramp_time=1.0, hold_time=0.5, feasibility_check=False)
    manager = TensionBoundManager(ROBOT, config, hold_horizon=HOLD)
    state = np.concatenate((REFERENCE.start_position, np.zeros(9)))
    t_d, t_g, t_e, j = 0.13, 0.14, 1.5, 2
    stamps = np.arange(0, 301) * seconds_to_ns(DT)
    times = stamps / NS_PER_S
    outs = [
        manager.update(int(k), _contact(int(k), t_d - 1e-9 <= t < t_e - 1e-9), state) for k, t in zip(stamps, times)
    ]
    upper = np.array([o.upper for o in outs])
    held = np.array([o.upper_held for o in outs])
    span = ROBOT.tension_max[j] - ROBOT.tension_min[j]
    reducing = (times >= t_d - 1e-9) & (times < t_e - 1e-9)
    s_now = smoothstep((times - t_g) / config.ramp_time)
    s_ahead = smoothstep((times + HOLD - t_g) / config.ramp_time)
    np.testing.assert_allclose(upper[reducing, j], ROBOT.tension_max[j] - s_now[reducing] * span, atol=1e-9)
    np.testing.assert_allclose(held[reducing, j], ROBOT.tension_max[j] - s_ahead[reducing] * span, atol=1e-9)
    assert np.all(upper[times < t_g - 1e-9, j] == ROBOT.tension_max[j])  # nothing lowered before the tick
    restoring = times >= t_e + config.hold_time + 1e-9
    assert upper[restoring, j][-1] > upper[restoring, j][0]  # rising
    np.testing.assert_array_equal(held[times >= t_e, j], upper[times >= t_e, j])
    others = np.arange(M) != j
    np.testing.assert_array_equal(held[:, others], upper[:, others])
    # the defining property: the bound of each tick is below every plant-step bound it is held through
    ticks = np.flatnonzero(np.isclose(np.mod(times + 1e-9, HOLD), 0.0, atol=1e-6))
    for k in ticks[:-1]:
        assert np.all(held[k] <= upper[k : k + 3].min(axis=0) + 1e-12)


@cache
def _reference_run(name: str, bandwidth: float | None = None, noise: float = 0.0) -> dict:
    """Managed in-process run on `reference`; noise scales the sensor noise of 0.1 mm / 0.1 mrad on
    the pose and 1 mm/s / 1 mrad/s on the twist (seeded)."""
    from cdpr_sim.simulator import PlantConfig, SensorModel

    plant = (
        PlantConfig(
            sensors=SensorModel(
                position_std=1e-4 * noise,
                angle_std=1e-4 * noise,
                velocity_std=1e-3 * noise,
                angular_velocity_std=1e-3 * noise,
                seed=7,
            )
        )
        if noise
        else PlantConfig()
    )
    return closed_loop_metrics(REFERENCE, ControllerSpec(name, observer_bandwidth=bandwidth), True, plant)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_no_applied_excess_managed(name):
    metrics = _reference_run(name)
    assert metrics["applied_max_excess_n"] == 0.0, metrics


def test_matched_pid_tracks_like_res_iss_on_free():
    free = load_scenario("free")
    rms = {
        n: closed_loop_metrics(free, ControllerSpec(n))["rms_position_error_mm"]
        for n in ("res_iss_clf_qp", "pid_matched", "pid")
    }
    ratio_matched = rms["pid_matched"] / rms["res_iss_clf_qp"]
    ratio_paper = rms["pid"] / rms["res_iss_clf_qp"]
    assert 1 / 1.5 <= ratio_matched <= 1.5, rms
    assert not (1 / 1.5 <= ratio_paper <= 1.5), rms


def _goals(do: dict, base: dict) -> dict[str, bool]:
    return {
        "max_position_error <= 3 mm": do["max_position_error_mm"] <= 3.0,
        "max_orientation_error <= 3 deg": do["max_orientation_error_deg"] <= 3.0,
        "peak arm force <= RES-ISS-CLF-QP's": do["peak_obstacle_force_n"] <= base["peak_obstacle_force_n"],
        "RMS tension rate <= 1.2 x RES-ISS-CLF-QP's": do["rms_tension_rate_n_per_s"]
        <= 1.2 * base["rms_tension_rate_n_per_s"],
    }


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_observer_controller_goals_met(noise):
    """The goals res_iss_clf_qp_do meets on `reference` (managed, eps = 0.5, eps_bar = 1.7), without
    and with a tenth of the sensor noise."""
    do, base = _reference_run("res_iss_clf_qp_do", noise=noise), _reference_run("res_iss_clf_qp", noise=noise)
    goals = _goals(do, base)
    assert goals["max_orientation_error <= 3 deg"], (do, base)
    assert goals["RMS tension rate <= 1.2 x RES-ISS-CLF-QP's"], (do, base)
    assert do["max_position_error_mm"] < base["max_position_error_mm"] / 2, (do, base)
    assert do["max_orientation_error_deg"] < base["max_orientation_error_deg"] / 3, (do, base)


def test_observer_controller_better_with_full_noise():
    """At full sensor noise the observer still cuts the errors (its tension rate goal is missed, below)."""
    do, base = _reference_run("res_iss_clf_qp_do", noise=1.0), _reference_run("res_iss_clf_qp", noise=1.0)
    assert do["max_position_error_mm"] < base["max_position_error_mm"] / 2, (do, base)
    assert do["max_orientation_error_deg"] < base["max_orientation_error_deg"] / 3, (do, base)
    assert do["applied_max_excess_n"] == 0.0


@pytest.mark.xfail(
    strict=True,
    reason="goal not met: RMS tension rate 10.23 N/s vs 8.45 N/s of RES-ISS-CLF-QP "
    "(1.211 x > 1.2 x) at full sensor noise: the velocity noise enters d_hat with RMS gain 9.47 1/s at the "
    "noise-matched bandwidth L = 9.96 rad/s (1.46 x at L = 20); see docs/notes/control_do.md",
)
def test_observer_controller_tension_rate_full_noise():
    do, base = _reference_run("res_iss_clf_qp_do", noise=1.0), _reference_run("res_iss_clf_qp", noise=1.0)
    assert _goals(do, base)["RMS tension rate <= 1.2 x RES-ISS-CLF-QP's"], (do, base)


def test_observer_controller_position_goal_met():
    """Max position error <= 3 mm on `reference` managed (1.57 mm; 3.55 mm with the single CLF row), also
    at full sensor noise (1.75 mm)."""
    for noise in (0.0, 1.0):
        do, base = _reference_run("res_iss_clf_qp_do", noise=noise), _reference_run("res_iss_clf_qp", noise=noise)
        assert _goals(do, base)["max_position_error <= 3 mm"], (noise, do, base)


@pytest.mark.xfail(
    strict=True,
    reason="goal not met: peak arm force 4.87 N vs 4.34 N of RES-ISS-CLF-QP: at the peak "
    "(5.34 s, both controllers) the hit cable carries the same ~17 N (min-norm distribution until the "
    "managed bound crosses it); the force per newton is larger because the platform is held 1.4 mm "
    "instead of 7.9 mm from the reference that presses the cable into the arm; "
    "see docs/notes/control_do.md",
)
def test_observer_controller_missed_goals():
    do, base = _reference_run("res_iss_clf_qp_do"), _reference_run("res_iss_clf_qp")
    assert _goals(do, base)["peak arm force <= RES-ISS-CLF-QP's"], (do, base)


def test_no_applied_excess_at_100_hz_control():
    """Controller rate 100 Hz (rates.control_hz; the hold horizon follows it): still no excess."""
    from cdpr_model.description import read_yaml
    from cdpr_model.scenario import scenario_from_dict, scenario_path

    path = scenario_path("reference")
    data = read_yaml(path, "scenario")
    data["rates"] = dict(data["rates"], control_hz=100.0)
    scenario = scenario_from_dict(data, source=str(path), base_dir=path.parent)
    assert scenario.control_decimation == 1
    metrics = closed_loop_metrics(scenario, ControllerSpec("res_iss_clf_qp"))
    assert metrics["applied_max_excess_n"] == 0.0, metrics
    assert metrics["max_position_error_mm"] < 20.0
