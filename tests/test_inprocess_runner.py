"""The one in-process runner (cdpr_bringup.evaluation.inprocess): its metrics.py dict against numbers
computed directly from ClosedLoop's own LoopRecord of an identical run (a second, independent path
through the same loop), and the sweep / campaign rows built on it."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_bringup.evaluation.inprocess import LoopSpec, run_loop, run_scenario
from cdpr_bringup.evaluation.metrics import BOUND_TOLERANCE_N, METRIC_KEYS, SIM_STATE
from cdpr_bringup.evaluation.sweep import ControllerSpec, closed_loop_metrics
from cdpr_control.controllers import load_control_config
from cdpr_model.scenario import load_scenario
from cdpr_sim.sensing import sensing_config_from_dict

SECONDS = 2.0
WALL_CLOCK = {"solve_time_median_ms", "solve_time_p99_ms", "solve_time_max_ms", "deadline_misses"}


@pytest.fixture(scope="module")
def reference():
    return load_scenario("reference")


def _steps(scenario) -> int:
    return int(round(SECONDS / scenario.plant_period))


@pytest.fixture(scope="module")
def pair(reference):
    """(runner metrics, LoopRecord arrays) of the same managed res_iss_clf_qp run."""
    metrics = run_scenario(reference, LoopSpec("res_iss_clf_qp", True, steps=_steps(reference)))
    loop = ClosedLoop(reference, "res_iss_clf_qp", True)
    return metrics, loop.run(_steps(reference)).arrays()


def test_every_metric_is_present(pair):
    metrics, _ = pair
    assert set(METRIC_KEYS) <= set(metrics)


def test_tracking_error_equals_the_loop_record(pair):
    metrics, rec = pair
    pos_mm = np.linalg.norm(rec["error"][:, :3], axis=1) * 1e3
    ori_deg = np.degrees(np.linalg.norm(rec["error"][:, 3:6], axis=1))
    assert metrics["max_position_error_mm"] == pytest.approx(pos_mm.max(), rel=1e-12)
    assert metrics["rms_position_error_mm"] == pytest.approx(np.sqrt(np.mean(pos_mm**2)), rel=1e-12)
    assert metrics["max_orientation_error_deg"] == pytest.approx(ori_deg.max(), rel=1e-12)


def test_tension_rate_is_the_rms_command_increment_over_the_control_period(pair, reference):
    metrics, rec = pair
    period = reference.plant_period * reference.control_decimation
    rate = np.diff(rec["command"], axis=0) / period
    assert rate.shape[0] == int(SECONDS / period)
    assert metrics["rms_tension_rate_n_per_s"] == pytest.approx(np.sqrt(np.mean(rate**2)), rel=1e-12)
    assert metrics["rms_tension_rate_n_per_s"] > 0.0


def test_peak_arm_force_and_applied_excess_equal_the_loop_record(pair):
    metrics, rec = pair
    assert metrics["peak_obstacle_force_n"] == pytest.approx(
        np.linalg.norm(rec["obstacle_force"], axis=1).max(), rel=1e-12
    )
    excess = rec["applied"][1:] - rec["upper"][1:]  # after the first command, as metrics.py
    violations = excess > BOUND_TOLERANCE_N
    expected = float(excess[violations].max()) if violations.any() else 0.0
    assert metrics["applied_max_excess_n"] == pytest.approx(expected, abs=1e-12)
    assert metrics["applied_violations"] == int(violations.sum())


def test_sweep_row_is_the_runner_dict_plus_label_and_gains(reference):
    row = closed_loop_metrics(reference, ControllerSpec("pid_matched", 0.5, 1.7), True, duration=SECONDS)
    config = ControllerSpec("pid_matched", 0.5, 1.7).config(load_control_config(None))
    base = run_scenario(reference, LoopSpec("pid_matched", True, control_config=config, steps=_steps(reference)))
    for key in set(METRIC_KEYS) - WALL_CLOCK:
        assert row[key] == base[key], key
    assert row["epsilon"] == 0.5 and row["epsilon_bar"] == 1.7 and row["stiffness"] > 0


def test_estimated_pose_run_scores_the_truth(reference):
    """Realistic sensing: the runner records the plant's truth as sim/state, so the tracking error is
    truth - reference (as for a bag) and the estimator error is reported."""
    sensing = sensing_config_from_dict({"seed": 3}, "realistic")
    loop, data = run_loop(reference, LoopSpec("pid", True, sensing=sensing, steps=_steps(reference)))
    metrics = run_scenario(reference, LoopSpec("pid", True, sensing=sensing, steps=_steps(reference)))
    assert metrics["error_source"] == "sim/state-reference"
    assert metrics["estimator_rms_position_mm"] is not None and metrics["estimator_rms_position_mm"] > 0.0
    truth = data.topic(SIM_STATE)["pose"]
    state = data.state["pose"]
    assert truth.shape == state.shape and not np.array_equal(truth, state)  # the estimate is not the truth
    assert loop.front_end is not None
