"""Realistic sensing (issue 13): sensor models, state estimator core, detection on the estimate.

Physics checked against independent computations: the FK against the forward model, the length
Jacobian against finite differences, the stretch against the closed form L0 = L EA / (EA + tau),
the winch friction direction against the torque balance, the twist against l_dot = J nu.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdpr_collision.estimation import EstimatorInputError, StateEstimator, forward_kinematics
from cdpr_collision.signature import encoder_signatures, signature_cosines
from cdpr_control.trajectory import Trajectory
from cdpr_model.cables import length_jacobian, stretched_length, twist_jacobian, unstretched_length
from cdpr_model.description import DescriptionError, description_from_dict, load_description
from cdpr_model.kinematics import rotation_zyx
from cdpr_model.scenario import load_scenario
from cdpr_sim.sensing import SensingConfig, SensingModel, sensing_config_from_dict, winch_measured_tension


@pytest.fixture(scope="module")
def robot():
    return load_description(None)


def lengths_at(robot, pose):
    """Independent forward model: ||A_i - p - R b_i||."""
    b = pose[0:3] + robot.anchors @ rotation_zyx(pose[3:6]).T
    return np.linalg.norm(robot.exit_points - b, axis=1)


POSES = [
    np.array([1.784, 2.230, 0.869, 0.0, 0.0, 0.0]),
    np.array([1.30, 2.30, 0.60, 0.02, -0.03, 0.05]),
    np.array([2.50, 3.00, 0.60, -0.04, 0.01, -0.06]),
    np.array([2.40, 2.40, 1.10, 0.05, 0.05, 0.1]),
]


@pytest.mark.parametrize("pose", POSES)
def test_fk_round_trip_noise_free(robot, pose):
    x, residual, _, converged = forward_kinematics(robot, lengths_at(robot, pose), pose + 1e-4)
    assert converged
    assert np.max(np.abs(x[:3] - pose[:3])) <= 1e-9
    assert np.max(np.abs(x[3:] - pose[3:])) <= 1e-9
    assert np.max(np.abs(residual)) <= 1e-12


@pytest.mark.parametrize("pose", POSES)
def test_fk_converges_from_5cm_5deg(robot, pose):
    start = pose + np.array([0.05, -0.05, 0.05, math.radians(5), -math.radians(5), math.radians(5)])
    x, _, iterations, converged = forward_kinematics(robot, lengths_at(robot, pose), start)
    assert converged and iterations <= 20
    assert np.max(np.abs(x - pose)) <= 1e-9


def test_length_jacobian_matches_finite_differences(robot):
    pose = POSES[1]
    lengths, jac = length_jacobian(robot.exit_points, robot.anchors, pose)
    assert np.allclose(lengths, lengths_at(robot, pose), atol=1e-14)
    h = 1e-6
    numeric = np.array(
        [(lengths_at(robot, pose + h * e) - lengths_at(robot, pose - h * e)) / (2 * h) for e in np.eye(6)]
    ).T
    assert np.allclose(jac, numeric, atol=1e-8)


def test_twist_from_rates_inverts_the_velocity_map(robot):
    pose = POSES[2]
    twist = np.array([0.1, -0.2, 0.05, 0.02, -0.01, 0.03])
    jac = twist_jacobian(robot.exit_points, robot.anchors, pose)
    # independent: l_dot_i = -u_i . (v + omega x R b_i)
    lever = robot.anchors @ rotation_zyx(pose[3:6]).T
    units = robot.exit_points - pose[:3] - lever
    units /= np.linalg.norm(units, axis=1)[:, None]
    rates = -np.einsum("ij,ij->i", units, twist[:3] + np.cross(twist[3:], lever))
    assert np.allclose(jac @ twist, rates, atol=1e-14)
    estimator = StateEstimator(robot, pose)
    est = estimator.update(
        0.0,
        unstretched_length(lengths_at(robot, pose), np.full(8, 20.0), robot.cable_stiffness_ea),
        rates / (1 + 20.0 / robot.cable_stiffness_ea),
        np.full(8, 20.0),
    )
    assert np.allclose(est.state[6:], twist, atol=1e-12)
    assert np.allclose(est.state[:6], pose, atol=1e-9)


def test_stretch_sign_and_magnitude_against_closed_form(robot):
    length, tension, ea = np.array([2.5]), np.array([20.0]), np.array([1e5])
    paid_out = unstretched_length(length, tension, ea)
    stretch = length - paid_out
    assert stretch[0] > 0  # the encoder reads less than the geometric length under tension
    assert stretch[0] == pytest.approx(2.5 * 20.0 / (1e5 + 20.0), rel=1e-12)
    assert stretch[0] == pytest.approx(20.0 * 2.5 / 1e5, rel=2e-4)  # ~0.5 mm, the number
    assert stretched_length(paid_out, tension, ea)[0] == pytest.approx(2.5, rel=1e-15)
    # the sensing model: noise-free encoder reads L0 exactly
    config = SensingConfig(
        mode="realistic",
        encoder_noise_std=0.0,
        encoder_resolution=0.0,
        encoder_rate_noise_std=0.0,
        tension_noise_std=0.0,
        tension_bias_std=0.0,
    )
    reading = SensingModel(robot, config, 100.0).cable_reading(np.full(8, 2.5), np.zeros(8), np.full(8, 20.0))
    assert np.allclose(reading.lengths, 2.5 - 2.5 * 20.0 / (1e5 + 20.0), atol=1e-15)


def test_estimator_compensates_stretch(robot):
    pose = POSES[1]
    tensions = np.linspace(5.0, 80.0, 8)
    paid_out = unstretched_length(lengths_at(robot, pose), tensions, robot.cable_stiffness_ea)
    compensated = StateEstimator(robot, pose).update(0.0, paid_out, np.zeros(8), tensions)
    raw = StateEstimator(
        robot,
        pose,
        config=__import__("cdpr_collision.estimation", fromlist=["EstimatorConfig"]).EstimatorConfig(
            compensate_stretch=False
        ),
    ).update(0.0, paid_out, np.zeros(8), tensions)
    assert np.max(np.abs(compensated.state[:3] - pose[:3])) <= 1e-9
    assert np.max(np.abs(raw.state[:3] - pose[:3])) > 1e-4  # uncompensated stretch: a pose error > 0.1 mm


def test_winch_friction_direction():
    config = SensingConfig(
        mode="realistic", drum_radius=0.04, winch_coulomb_torque=0.02, winch_viscous_coefficient=0.002
    )
    tension = np.full(3, 30.0)
    speed = np.array([5.0, 0.0, -5.0])  # rad/s: paying out, at rest, reeling in
    measured = winch_measured_tension(tension, speed, config)
    assert measured[0] < 30.0 < measured[2]  # paying out reads low, reeling in reads high
    assert measured[1] == pytest.approx(30.0)
    expected_low = 30.0 - (0.02 * math.tanh(5.0 / config.coulomb_smoothing_speed) + 0.002 * 5.0) / 0.04
    assert measured[0] == pytest.approx(expected_low, rel=1e-12)
    assert measured[2] - 30.0 == pytest.approx(30.0 - measured[0], rel=1e-12)  # odd in the speed


def test_tracker_latency_and_rate(robot):
    config = sensing_config_from_dict({"tracker_rate": 50.0, "tracker_latency": 0.015}, mode="realistic_tracker")
    model = SensingModel(robot, config, 100.0)
    stamps = {k: [s.stamp for s in model.tracker_samples(k, np.zeros(6))] for k in range(10)}
    delivered = [(k, s) for k, ss in stamps.items() for s in ss]
    assert delivered == [(2, 0.0), (4, 0.02), (6, 0.04), (8, 0.06)]  # 50 Hz, 15 ms rounded up to 20 ms


def test_sensing_config_errors_name_the_field():
    with pytest.raises(DescriptionError, match=r"sensing\.mode"):
        sensing_config_from_dict({"mode": "perfect"})
    with pytest.raises(DescriptionError, match=r"sensing\.encoder_noise"):
        sensing_config_from_dict({"encoder_noise": 1.0})
    with pytest.raises(DescriptionError, match=r"sensing\.tension_noise_std"):
        sensing_config_from_dict({"tension_noise_std": -1.0})
    with pytest.raises(DescriptionError, match="tracker_rate"):
        SensingModel(
            load_description(None), sensing_config_from_dict({"tracker_rate": 30.0}, "realistic_tracker"), 100.0
        )


def test_description_cable_stiffness_field():
    base = {
        "exit_points": [[0, 0, 3]] * 8,
        "anchors": [[0.1, 0, 0]] * 8,
        "mass": 10.0,
        "inertia_diag": [1, 1, 1],
        "tension_min": 1.0,
        "tension_max": 100.0,
    }
    assert np.all(description_from_dict(base).cable_stiffness_ea == 1e5)
    assert np.all(description_from_dict({**base, "cable_stiffness_ea": 2e5}).cable_stiffness_ea == 2e5)
    with pytest.raises(DescriptionError, match="cable_stiffness_ea"):
        description_from_dict({**base, "cable_stiffness_ea": 0.0})


def test_null_space_projection_of_cable_2_at_4_64s():
    """The issue's numbers: (I - J J^+) e_2 at the reference pose of 4.64 s, and the signature
    geometry: with lengths alone cable 2 and cable 6 have parallel signatures (cosine ~ +1)."""
    scenario = load_scenario("reference")
    pose = Trajectory.from_scenario(scenario).sample(4.64)[0]
    _, jac = length_jacobian(scenario.robot.exit_points, scenario.robot.anchors, pose)
    projection = (np.eye(8) - jac @ np.linalg.pinv(jac))[:, 1]
    assert np.allclose(projection, [0.008, 0.263, 0.0, -0.249, 0.002, 0.244, -0.001, -0.269], atol=2e-3)
    signatures, _ = encoder_signatures(scenario.robot, pose, 1.0)
    cos = signature_cosines(signatures)
    assert cos[1, 5] > 0.99 and cos[1, 3] < -0.99


def test_estimator_rejects_bad_input(robot):
    estimator = StateEstimator(robot, POSES[0])
    with pytest.raises(EstimatorInputError, match="lengths"):
        estimator.update(0.0, [1.0] * 7, np.zeros(8), np.zeros(8))
    with pytest.raises(EstimatorInputError, match="tensions"):
        estimator.update(0.0, np.ones(8), np.zeros(8), [math.nan] * 8)
    estimator.update(0.0, lengths_at(robot, POSES[0]), np.zeros(8), np.zeros(8))
    with pytest.raises(EstimatorInputError, match="stamp"):
        estimator.update(0.0, lengths_at(robot, POSES[0]), np.zeros(8), np.zeros(8))
    assert not estimator.add_tracker(-5.0, POSES[0])  # no FK pose of that stamp
    assert estimator.rejected_tracker == 1


def test_tracker_fusion_removes_a_constant_fk_bias(robot):
    """A constant FK error (e.g. a wrong cable length offset) is removed by the tracker bias filter
    with the delayed samples matched to the FK pose of their capture stamp."""
    pose = POSES[0]
    offset = np.zeros(8)
    offset[0] = 1e-3
    estimator = StateEstimator(robot, pose)
    for k in range(200):
        t = k * 0.01
        if k >= 2:
            estimator.add_tracker(t - 0.02, pose)
        est = estimator.update(t, lengths_at(robot, pose) + offset, np.zeros(8), np.zeros(8))
    fk_error = np.linalg.norm(est.fk_pose[:3] - pose[:3])
    assert fk_error > 2e-4
    assert np.linalg.norm(est.state[:3] - pose[:3]) < 1e-3 * fk_error


# ---- closed loop in-process (the same functions as the lockstep ROS graph) -------------------------
def sensed_run(name: str, mode: str, seed: int):
    from cdpr_bringup.evaluation.closed_loop import ClosedLoop

    scenario = load_scenario(name)
    return ClosedLoop(scenario, "res_iss_clf_qp", sensing=sensing_config_from_dict({"seed": seed}, mode)).run().arrays()


def first_flag(rec, cable=None):
    flagged = rec["in_collision"] & (rec["collision_kind"] == 1)
    if cable is not None:
        flagged &= rec["collision_cable"] == cable
    idx = np.flatnonzero(flagged)
    return rec["time"][idx[0]] if idx.size else None


@pytest.mark.slow
def test_detection_with_tracker_over_seeds_is_right_and_deterministic():
    """realistic_tracker on `reference`: cable 2 flagged within 100 ms of the geometric onset, no
    other cable ever flagged, for 3 seeds; a seed repeated gives the same run."""
    for seed in range(3):
        rec = sensed_run("reference", "realistic_tracker", seed)
        onset = rec["time"][np.argmax(rec["wrapped"][:, 1])]
        detected = first_flag(rec, 2)
        assert detected is not None and 0.0 <= detected - onset <= 0.100 + 1e-9, (seed, detected, onset)
        flagged = rec["in_collision"] & (rec["collision_kind"] == 1)
        assert set(rec["collision_cable"][flagged].tolist()) == {2}
    again = sensed_run("reference", "realistic_tracker", 2)
    np.testing.assert_array_equal(again["state"], rec["state"])
    np.testing.assert_array_equal(again["collision_cable"], rec["collision_cable"])


@pytest.mark.slow
def test_free_run_estimator_error_and_no_flag():
    """realistic on `free`: estimator RMS against the plant's truth <= 0.5 mm and 0.05 deg, and no
    cable flagged."""
    for seed in range(2):
        rec = sensed_run("free", "realistic", seed)
        error = rec["state"][:, :6] - rec["true_state"][:, :6]
        assert np.sqrt(np.mean(np.sum(error[:, :3] ** 2, axis=1))) <= 5e-4
        assert math.degrees(np.sqrt(np.mean(np.sum(error[:, 3:] ** 2, axis=1)))) <= 0.05
        assert first_flag(rec) is None


@pytest.mark.slow
def test_fk_only_cannot_tell_cable_2_from_cable_6():
    """realistic (no tracker) on `reference`: a contact is detected, but with lengths alone the
    signatures of cables 2 and 6 are parallel (test_null_space_projection_of_cable_2_at_4_64s), so
    the flagged cable is one of the pair {2, 6}: the identity is physically ambiguous."""
    rec = sensed_run("reference", "realistic", 0)
    onset = rec["time"][np.argmax(rec["wrapped"][:, 1])]
    detected = first_flag(rec)
    assert detected is not None and detected - onset <= 0.150
    flagged = rec["in_collision"] & (rec["collision_kind"] == 1)
    assert set(rec["collision_cable"][flagged].tolist()) <= {2, 6}


def test_ideal_sensing_is_the_default_and_unchanged():
    """Without a sensing section the loop is today's: no front end, measured = true state."""
    from cdpr_bringup.evaluation.closed_loop import ClosedLoop

    loop = ClosedLoop(load_scenario("reference"), "res_iss_clf_qp")
    assert loop.front_end is None
    rec = loop.run(30).arrays()
    np.testing.assert_array_equal(rec["state"], rec["true_state"])


def test_signature_detector_reports_the_ambiguous_pair_with_lengths_only():
    """A synthetic extra length on cable 2 (FK residual = its null-space projection): detected,
    reported as 2 or 6, and the other member of the pair listed as ambiguous; with the tracker
    innovation of the same contact (-J^+ delta e_2) the match is cable 2 with no ambiguity."""
    from cdpr_collision.signature import SignatureConfig, SignatureDetector

    scenario = load_scenario("reference")
    robot = scenario.robot
    pose = Trajectory.from_scenario(scenario).sample(4.64)[0]
    _, jac = length_jacobian(robot.exit_points, robot.anchors, pose)
    extra = np.zeros(8)
    extra[1] = 1e-3
    residual = extra - jac @ np.linalg.pinv(jac) @ extra
    innovation = -np.linalg.pinv(jac) @ extra
    fk_only = SignatureDetector(robot, SignatureConfig(warmup_samples=0))
    tracked = SignatureDetector(
        robot, SignatureConfig(tracker_position_std=2e-4, tracker_angle_std=math.radians(0.05), warmup_samples=0)
    )
    for k in range(3):
        a = fk_only.update(k * 0.01, pose, residual)
        b = tracked.update(k * 0.01, pose, residual, innovation)
    assert a.cable in (2, 6) and set(a.ambiguous) == {2, 6} - {a.cable}
    assert b.cable == 2 and b.ambiguous == ()
    assert b.extra_length[1] == pytest.approx(1e-3, rel=1e-6)
