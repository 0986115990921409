"""Collision detector and tension-bound manager cores (cdpr_collision.detector, cdpr_collision.bounds).

Measurements are built independently of the detector: poses along a minimum-jerk path written
here, straight lengths from the exit points/anchors, wrapped lengths from cdpr_sim.wrapping
with the scenario's obstacle (or a synthetic excess), and tensions that make the rigid-body
dynamics (3) hold exactly for the finite-difference acceleration (so an external wrench or a
payload change is the only unexplained wrench). One closed loop with the real plant simulator
and a small computed-torque controller checks the same claims on integrated dynamics.
Run with -s to see the latency / false-alarm statistics quoted in the README.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from scipy.optimize import linprog

from cdpr_collision.bounds import (
    NOMINAL,
    REDUCED,
    REDUCING,
    RESTORING,
    ManagerConfig,
    TensionBoundManager,
    smoothstep,
)
from cdpr_collision.detector import (
    KIND_CABLE,
    KIND_NONE,
    KIND_PAYLOAD,
    KIND_PLATFORM,
    CollisionConfigError,
    CollisionDetector,
    DetectionOutput,
    DetectorConfig,
    InvalidInput,
)
from cdpr_model.scenario import load_scenario
from cdpr_model.timebase import seconds_to_ns as ns

DT = 0.01
REFERENCE = load_scenario("reference")
ROBOT = REFERENCE.robot
M = ROBOT.cable_count
SPAN = ROBOT.tension_max - ROBOT.tension_min


# ---- independent measurement generator ------------------------------------------------------------
def min_jerk(scenario, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and velocity [m/s] of the scenario's quintic pick-and-place path at t [s]."""
    points = np.vstack((scenario.start_position, scenario.trajectory.waypoints))
    durations = scenario.trajectory.segment_durations
    start = 0.0
    for k, d in enumerate(durations):
        if t < start + d or k == len(durations) - 1:
            x = min(max((t - start) / d, 0.0), 1.0)
            s = x**3 * (10 - 15 * x + 6 * x * x)
            ds = 30 * x * x * (1 - x) ** 2 / d
            delta = points[k + 1] - points[k]
            return points[k] + s * delta, ds * delta
        start += d
    raise AssertionError


def anchors(p: np.ndarray) -> np.ndarray:
    return p + ROBOT.anchors  # theta = 0 along the path


def make_run(scenario=REFERENCE, excess=None, obstacle=None, push=None, mass=None, steps=None):
    """Samples (t, x, lengths, rates, tensions, truth_wrapped (m,) bool) along the path.

    excess(t) -> (m,) synthetic extra length [m]; obstacle: a cdpr_sim.wrapping.Cylinder, or a
    function of t returning one (moving obstacle), for real wrapped lengths; push: PushSpec
    (external wrench); mass(t) -> true platform mass [kg].
    Tensions: W_true tau = m_true a + 0 - w_g,true - w_e over each step (a = finite difference of v,
    W_true from the true cable directions at the mid-point), tau close to 20 N (null space)."""
    from cdpr_sim.wrapping import WrapMemory, cable_geometry, update_memory

    steps = scenario.step_count if steps is None else steps
    memory = WrapMemory.unwrapped(M)
    samples, prev_v, prev_p = [], None, None
    cylinder_at = obstacle if callable(obstacle) else (lambda t: obstacle)
    for k in range(steps + 1):
        t = k * DT
        p, v = min_jerk(scenario, t)
        b = anchors(p)
        geo = cable_geometry(ROBOT.exit_points, b, cylinder_at(t), memory)
        lengths = geo.length + (excess(t) if excess is not None else 0.0)
        units = (ROBOT.exit_points - b) / np.linalg.norm(ROBOT.exit_points - b, axis=1)[:, None]
        rates = -units @ v
        if excess is not None:
            rates = rates + (excess(t) - excess(t - DT)) / DT
        m_true = ROBOT.mass if mass is None else mass(t)
        if prev_v is None:
            accel, mid = np.zeros(3), p
        else:
            accel, mid = (v - prev_v) / DT, 0.5 * (p + prev_p)
        b_mid = anchors(mid)
        u_mid = cable_geometry(ROBOT.exit_points, b_mid, cylinder_at(t - 0.5 * DT), memory).unit_at_anchor
        w_true = np.vstack((u_mid.T, np.cross(ROBOT.anchors, u_mid).T))
        need = np.concatenate((m_true * (accel + [0, 0, ROBOT.gravity]), np.zeros(3)))
        if push is not None:
            need = need - push.wrench(t - 0.5 * DT)
        tau0 = np.full(M, 20.0)
        tensions = tau0 + np.linalg.pinv(w_true) @ (need - w_true @ tau0)
        x = np.concatenate((p, np.zeros(3), v, np.zeros(3)))
        samples.append((t, x, lengths, rates, tensions, geo.wrapped.copy()))
        memory = update_memory(ROBOT.exit_points, b, cylinder_at(t), memory)
        prev_v, prev_p = v, p
    return samples


def reference_cylinder(scenario=REFERENCE):
    from cdpr_sim.wrapping import Cylinder

    ob = scenario.obstacle
    return Cylinder(center=ob.center, axis=ob.axis, radius=ob.radius, length=ob.length)


def detect(samples, config=DetectorConfig(), seed=None, length_std=1e-4, tension_std=0.2):
    detector = CollisionDetector(ROBOT, config)
    rng = None if seed is None else np.random.default_rng(seed)
    outputs = []
    for t, x, lengths, rates, tensions, _ in samples:
        if rng is not None:
            lengths = lengths + rng.normal(0.0, length_std, M)
            tensions = tensions + rng.normal(0.0, tension_std, M)
        outputs.append(detector.update(ns(t), x, lengths, rates, tensions))
    return outputs


def first_detection(outputs):
    return next((o for o in outputs if o.in_collision), None)


@pytest.fixture(scope="module")
def reference_samples():
    return make_run(obstacle=reference_cylinder())


@pytest.fixture(scope="module")
def push_samples():
    scenario = load_scenario("push")
    return make_run(scenario, push=scenario.push)


@pytest.fixture(scope="module")
def free_samples():
    return make_run(load_scenario("free"))


# ---- configuration ------------------------------------------------------------------------------
def test_bundled_config_equals_documented_defaults():
    assert DetectorConfig.load() == DetectorConfig()
    assert ManagerConfig.load() == ManagerConfig()


@pytest.mark.parametrize(
    "section, text, field",
    [
        ("detector", "detector: {length_onset_threshold: -0.001}", "detector.length_onset_threshold"),
        ("detector", "detector: {onset_samples: 2.5}", "detector.onset_samples"),
        ("detector", "detector: {length_release_threshold: 0.002}", "detector.length_release_threshold"),
        ("detector", "detector: {onset_treshold: 0.001}", "detector.onset_treshold"),
        ("detector", "detector: {payload_adapt_mass: 3}", "detector.payload_adapt_mass"),
        ("manager", "manager: {ramp_time: 0}", "manager.ramp_time"),
        ("manager", "manager: {feasibility_margin: .nan}", "manager.feasibility_margin"),
        ("manager", "manger: {ramp_time: 1.0}", "manger"),
        ("manager", "manager: [1, 2]", "manager"),
        ("manager", "manager: {ramp_time: 1.0", "invalid YAML"),
    ],
)
def test_invalid_config_names_the_field(tmp_path, section, text, field):
    path = tmp_path / "collision.yaml"
    path.write_text(text)
    cls = DetectorConfig if section == "detector" else ManagerConfig
    with pytest.raises(CollisionConfigError, match=field.replace(".", r"\.")):
        cls.load(path)


def test_partial_config_keeps_defaults(tmp_path):
    path = tmp_path / "collision.yaml"
    path.write_text(yaml.safe_dump({"detector": {"onset_samples": 3}, "manager": {"hold_time": 0.5}}))
    assert DetectorConfig.load(path) == replace(DetectorConfig(), onset_samples=3)
    assert ManagerConfig.load(path).hold_time == 0.5


# ---- detector: evidence -----------------------------------------------------------------------------
def test_length_residual_equals_the_excess_and_wrench_residual_the_push():
    scenario = load_scenario("push")
    bump = lambda t: np.where(np.arange(M) == 4, 0.003 * max(0.0, t - 1.0), 0.0)  # noqa: E731
    samples = make_run(scenario, excess=bump, push=scenario.push, steps=600)
    outputs = detect(samples, replace(DetectorConfig(), wrench_filter_time_constant=1e-6))
    for (t, *_), out in zip(samples, outputs):
        np.testing.assert_allclose(out.residual, bump(t), atol=1e-12)
    for (t, *_), out in list(zip(samples, outputs))[1:]:
        np.testing.assert_allclose(out.wrench_residual, scenario.push.wrench(t - 0.5 * DT), atol=2e-3)


def test_input_validation_leaves_state_unchanged():
    detector = CollisionDetector(ROBOT)
    _t, x, lengths, rates, tensions, _ = make_run(steps=1)[0]
    detector.update(0, x, lengths, rates, tensions)
    for bad in (
        dict(state=np.full(12, np.nan)),
        dict(lengths=lengths[:-1]),
        dict(tensions=np.r_[tensions[:-1], np.inf]),
    ):
        args = dict(state=x, lengths=lengths, length_rates=rates, tensions=tensions) | bad
        with pytest.raises(InvalidInput):
            detector.update(ns(0.01), **args)
    with pytest.raises(InvalidInput, match="stamp"):
        detector.update(0, x, lengths, rates, tensions)
    assert detector.update(ns(0.01), x, lengths, rates, tensions).time == 0.01


# ---- detector: cable contact -------------------------------------------------------------------------
def wrap_like_excess(onset: float, cable: int = 1, final: float = 0.014, time_scale: float = 0.33):
    """Synthetic wrap: quadratic growth from `onset` like a real wrap (1.3 mm after 100 ms),
    saturating at `final` [m]: final (1 - exp(-((t - onset) / time_scale)^2))."""

    def excess(t):
        out = np.zeros(M)
        if t > onset:
            out[cable] = final * (1.0 - math.exp(-(((t - onset) / time_scale) ** 2)))
        return out

    return excess


def test_synthetic_wrap_detected_within_100ms_on_the_right_cable():
    onset = 4.56
    outputs = detect(make_run(excess=wrap_like_excess(onset)))
    first = first_detection(outputs)
    assert first is not None and first.kind == KIND_CABLE and first.cable == 2
    assert first.time - onset <= 0.1 + 1e-9
    assert first.onset_time == first.time
    assert all(not o.in_collision for o in outputs if o.time < onset)
    assert all(o.contact_cables == (2,) for o in outputs if o.in_collision)
    assert outputs[-1].in_collision and outputs[-1].cable == 2


def test_slow_linear_excess_detected_when_the_window_mean_crosses():
    """14 mm over 4.5 s (3.1 mm/s): cannot be seen within 100 ms of its start (0.3 mm after
    100 ms); detection when the mean of the last N residuals crosses the threshold, i.e. about
    (N - 1) / 2 samples after the residual itself crosses it."""
    onset, rate = 4.56, 0.014 / 4.5
    excess = lambda t: np.where(np.arange(M) == 1, rate * max(0.0, t - onset), 0.0)  # noqa: E731
    outputs = detect(make_run(excess=excess))
    config = DetectorConfig()
    n, threshold = config.onset_samples, config.length_onset_threshold
    r = np.array([o.residual[1] for o in outputs])
    window_mean = np.convolve(r, np.ones(n) / n)[: r.size]
    expected = outputs[int(np.argmax(window_mean > threshold))].time
    raw_crossing = outputs[int(np.argmax(r > threshold))].time
    first = first_detection(outputs)
    assert first.cable == 2 and first.time == pytest.approx(expected)
    assert raw_crossing <= first.time <= raw_crossing + (n - 1) * DT


def test_real_wrap_on_reference_path(reference_samples):
    truth_onset = next(t for t, *_, wrapped in reference_samples if wrapped.any())
    wrapped_cables = {int(i) + 1 for *_, w in reference_samples for i in np.flatnonzero(w)}
    assert wrapped_cables == {2}  # docs/design.md §10: cable 2 and no other cable
    outputs = detect(reference_samples)
    first = first_detection(outputs)
    latency = first.time - truth_onset
    print(
        f"\nreference (noise-free, kinematic): wrap onset {truth_onset:.2f} s, detected {first.time:.2f} s, "
        f"latency {latency * 1e3:.0f} ms"
    )
    assert first.kind == KIND_CABLE and first.cable == 2 and 0.0 <= latency <= 0.1 + 1e-9
    contact = [o for o in outputs if o.time >= first.time]
    assert all(o.in_collision and o.kind == KIND_CABLE and o.contact_cables == (2,) for o in contact)
    assert max(np.max(np.abs(np.delete(o.residual, 1))) for o in outputs) < 1e-9
    assert outputs[-1].residual[1] == pytest.approx(0.014, abs=0.001)  # docs/design.md §10: about 14 mm at 9.12 s


def test_withdraw_contact_ends_and_reports_end_time():
    scenario = load_scenario("withdraw")
    from cdpr_sim.wrapping import Cylinder

    spec = scenario.obstacle
    moving = lambda t: Cylinder(center=spec.center_at(t), axis=spec.axis, radius=spec.radius, length=spec.length)  # noqa: E731
    samples = make_run(scenario, obstacle=moving)
    wrapped_times = [s[0] for s in samples if s[5].any()]
    outputs = detect(samples)
    assert {o.kind for o in outputs} == {KIND_NONE, KIND_CABLE}
    ends = [o for prev, o in itertools.pairwise(outputs) if prev.in_collision and not o.in_collision]
    assert len(ends) == 1 and ends[0].end_time == ends[0].time
    geometric_end = wrapped_times[-1] + DT
    print(f"\nwithdraw: wrap {wrapped_times[0]:.2f}-{geometric_end:.2f} s, detected end {ends[0].time:.2f} s")
    assert abs(ends[0].time - geometric_end) <= 0.05
    assert all(o.end_time == ends[0].time and o.onset_time < ends[0].time for o in outputs[outputs.index(ends[0]) :])


# ---- detector: platform contact and payload change -----------------------------------------------------
def test_push_is_platform_never_cable(push_samples):
    push = load_scenario("push").push
    outputs = detect(push_samples)
    flagged = [o for o in outputs if o.in_collision]
    assert flagged and all(o.kind == KIND_PLATFORM and o.cable == 0 for o in flagged)
    assert push.start_time < flagged[0].time < push.start_time + 0.2
    assert push.start_time + push.duration - 0.2 < flagged[-1].time < push.start_time + push.duration + 0.2
    plateau = [o for o in outputs if push.start_time + 0.4 <= o.time <= push.start_time + 0.8]
    np.testing.assert_allclose([o.wrench_residual for o in plateau], [[20, 0, 0, 0, 0, 0]] * len(plateau), atol=0.05)


def test_payload_change_is_payload_and_mass_is_adopted():
    picked = 1.5  # kg, grasped at t = 2 s
    samples = make_run(load_scenario("free"), mass=lambda t: ROBOT.mass + (picked if t >= 2.0 else 0.0), steps=500)
    outputs = detect(samples)
    flagged = [o for o in outputs if o.in_collision]
    kinds = [o.kind for o in flagged]
    assert flagged and KIND_CABLE not in kinds and kinds[-1] == KIND_PAYLOAD
    assert 2.0 < flagged[0].time < 2.1
    payload_at = next(o.time for o in flagged if o.kind == KIND_PAYLOAD)
    assert payload_at == pytest.approx(2.0 + DetectorConfig().payload_samples * DT, abs=0.06)
    assert outputs[-1].mass_estimate == pytest.approx(ROBOT.mass + picked, abs=0.05)
    assert not outputs[-1].in_collision and np.linalg.norm(outputs[-1].wrench_residual) < 0.5


def test_cable_evidence_wins_over_wrench_evidence():
    scenario = load_scenario("push")
    samples = make_run(scenario, excess=wrap_like_excess(4.3, cable=6), push=scenario.push, steps=700)
    outputs = detect(samples)
    kinds = [(round(o.time, 2), o.kind, o.cable) for o in outputs if o.in_collision]
    assert kinds[0][1] == KIND_PLATFORM  # the push starts first
    after = [k for k in kinds if k[0] >= 4.3 + 0.1]
    assert after and all(k[1:] == (KIND_CABLE, 7) for k in after)


# ---- detector: noise study ---------------------------------------------------------------------------------
@pytest.mark.slow  # noise statistics / closed loops: outside the fast tier
@pytest.mark.slow  # noise statistics over 20 seeds: outside the fast tier
def test_noise_latency_distribution_and_false_alarms(reference_samples, push_samples, free_samples):
    truth_onset = next(t for t, *_, wrapped in reference_samples if wrapped.any())
    latencies, misidentified, false_cable, false_any_free, push_detected = [], 0, 0, 0, 0
    for seed in range(20):
        ref = detect(reference_samples, seed=seed)
        first = first_detection(ref)
        latencies.append(first.time - truth_onset)
        misidentified += int(first.cable != 2 or any(o.contact_cables not in ((), (2,)) for o in ref))
        push = detect(push_samples, seed=100 + seed)  # seeded: one detection serves both counts
        false_cable += sum(o.kind == KIND_CABLE for o in push)
        push_detected += any(o.kind == KIND_PLATFORM for o in push)
        false_any_free += sum(o.in_collision for o in detect(free_samples, seed=200 + seed))
        false_cable += sum(o.in_collision for o in ref if o.time < truth_onset)
    ms = np.array(latencies) * 1e3
    values, counts = np.unique(np.round(ms).astype(int), return_counts=True)
    print(
        f"\nnoise study (20 seeds, lengths 0.1 mm, tensions 0.2 N): latency ms min {ms.min():.0f} "
        f"median {np.median(ms):.0f} max {ms.max():.0f}; histogram {dict(zip(values.tolist(), counts.tolist()))}; "
        f"misidentified {misidentified}; false CABLE alarms (push + pre-contact) {false_cable}; "
        f"alarms on free runs {false_any_free}; push runs detected as PLATFORM {push_detected}/20"
    )
    assert ms.max() <= 100.0 + 1e-6 and misidentified == 0
    assert false_cable == 0 and false_any_free == 0 and push_detected == 20


def test_threshold_adapts_to_noisier_residuals_without_false_alarms():
    """Residual noise 0.3 mm (3x the default design point): the onset threshold rises to about
    noise_factor sigma / sqrt(N) and no sample is flagged (static platform, 5 seeds x 5 s)."""
    config = DetectorConfig()
    _t, x, lengths, rates, tensions, _ = make_run(load_scenario("free"), steps=0)[0]
    sigma, flagged, thresholds = 3e-4, 0, []
    for seed in range(5):
        rng, detector = np.random.default_rng(seed), CollisionDetector(ROBOT, config)
        for k in range(500):
            out = detector.update(
                ns(k * DT), x, lengths + rng.normal(0, sigma, M), rates, tensions + rng.normal(0, 0.2, M)
            )
            flagged += out.in_collision
        thresholds.append(out.onset_thresholds)
    expected = config.noise_factor * sigma / math.sqrt(config.onset_samples)
    assert flagged == 0
    np.testing.assert_allclose(np.mean(thresholds, axis=0), expected, rtol=0.15)


# ---- manager: schedule -------------------------------------------------------------------------------------
START = np.concatenate((REFERENCE.start_position, np.zeros(9)))


def contact(t: float, cable: int = 2, on: bool = True) -> DetectionOutput:
    out = DetectionOutput.none(M, ns(t))
    return replace(out, in_collision=on, kind=KIND_CABLE if on else KIND_NONE, cable=cable if on else 0)


def manage(events, t_end, config=ManagerConfig(), state=START, external=None):
    """events(t) -> DetectionOutput; returns the BoundsOutputs of steps 0..t_end."""
    manager = TensionBoundManager(ROBOT, config)
    return [manager.update(ns(k * DT), events(k * DT), state, external) for k in range(int(round(t_end / DT)) + 1)]


def expected_upper(s: float, cable: int = 1) -> np.ndarray:
    upper = ROBOT.tension_max.copy()
    upper[cable] = ROBOT.tension_max[cable] - s * SPAN[cable]
    return upper


def test_smoothstep_is_c2_quintic():
    x = np.linspace(0, 1, 11)
    np.testing.assert_allclose(smoothstep(x), 10 * x**3 - 15 * x**4 + 6 * x**5, atol=1e-15)
    h = 1e-4
    for end in (0.0, 1.0):  # zero slope and curvature at both ends (one-sided differences)
        side = 1.0 if end == 0.0 else -1.0
        assert abs(smoothstep(end + side * h) - smoothstep(end)) < 1e-10
    assert smoothstep(-1.0) == 0.0 and smoothstep(2.0) == 1.0


def test_schedule_closed_form_hold_and_restore():
    t_on, t_off = 1.0, 3.2
    out = manage(lambda t: contact(t, on=t_on - 1e-9 <= t < t_off - 1e-9), 6.0)
    for o in out:
        t = o.time
        if t < t_on - 1e-9:
            s, phase = 0.0, NOMINAL
        elif t < t_off - 1e-9:
            s = (
                10 * ((t - t_on) / 1.0) ** 3 - 15 * ((t - t_on) / 1.0) ** 4 + 6 * ((t - t_on) / 1.0) ** 5
                if t < t_on + 1
                else 1.0
            )
            phase = REDUCING if t < t_on + 1.0 - 1e-9 else REDUCED
        elif t < t_off + 1.0 - 1e-9:
            s, phase = 1.0, REDUCED
        elif t < t_off + 2.0 - 1e-9:
            x = t - t_off - 1.0
            s, phase = 1.0 - (10 * x**3 - 15 * x**4 + 6 * x**5), RESTORING
        else:
            s, phase = 0.0, NOMINAL
        np.testing.assert_allclose(o.upper, expected_upper(s), atol=1e-9, err_msg=f"t = {t:.2f}")
        np.testing.assert_array_equal(o.lower, ROBOT.tension_min)
        assert o.phase == phase, f"t = {t:.2f}"
        assert o.cable == (0 if phase == NOMINAL else 2)
        assert o.schedule == pytest.approx(s, abs=1e-12) and not o.limited_by_feasibility
    steps = np.diff([o.upper[1] for o in out])
    assert np.max(np.abs(steps)) <= SPAN[1] * 1.875 * DT + 1e-9  # max slope of the quintic


def test_second_collision_during_restore_ramps_down_continuously():
    t_on, t_off, t_again = 1.0, 2.5, 4.0  # restore starts at 3.5, re-contact half-way through it
    on = lambda t: (t_on - 1e-9 <= t < t_off - 1e-9) or t >= t_again - 1e-9  # noqa: E731
    out = manage(lambda t: contact(t, on=on(t)), 6.0)
    upper = np.array([o.upper[1] for o in out])
    assert np.max(np.abs(np.diff(upper))) <= SPAN[1] * 1.875 * DT + 1e-9  # no jump
    phi_again = 1.0 - (t_again - (t_off + 1.0))  # restoring phase reached at t_again (0.5)
    for o in out:
        if o.time >= t_again - 1e-9:
            phi = min(1.0, phi_again + (o.time - t_again))
            assert o.upper[1] == pytest.approx(ROBOT.tension_max[1] - smoothstep(phi) * SPAN[1], abs=1e-9)
            assert o.phase == (REDUCING if phi < 1.0 else REDUCED)
    assert out[-1].upper[1] == pytest.approx(ROBOT.tension_min[1])


def test_short_contact_restores_from_the_reached_phase():
    out = manage(lambda t: contact(t, on=1.0 - 1e-9 <= t < 1.4 - 1e-9), 4.0)
    by_t = {round(o.time, 2): o for o in out}
    held = ROBOT.tension_max[1] - smoothstep(0.4) * SPAN[1]
    for t in np.arange(1.4, 2.4, DT):
        assert by_t[round(t, 2)].upper[1] == pytest.approx(held, abs=1e-9) and by_t[round(t, 2)].phase == REDUCED
    assert by_t[2.6].upper[1] == pytest.approx(ROBOT.tension_max[1] - smoothstep(0.2) * SPAN[1], abs=1e-9)
    assert by_t[2.6].phase == RESTORING and by_t[2.8].phase == NOMINAL


def test_other_cable_while_first_holds_manages_both():
    def events(t):
        if 1.0 - 1e-9 <= t < 2.5 - 1e-9:
            return contact(t, cable=2)
        if 3.0 - 1e-9 <= t < 4.5 - 1e-9:
            return contact(t, cable=5)
        return contact(t, on=False)

    out = manage(events, 7.0)
    by_t = {round(o.time, 2): o for o in out}
    o = by_t[3.5]  # cable 2 holding (until 3.5) and cable 5 reducing since 3.0
    assert o.cable == 5 and o.phase == REDUCING and o.phases[1] in (REDUCED, RESTORING)
    assert o.upper[1] == pytest.approx(ROBOT.tension_min[1]) and o.upper[4] == pytest.approx(
        ROBOT.tension_max[4] - smoothstep(0.5) * SPAN[4]
    )
    assert by_t[4.0].upper[1] == pytest.approx(ROBOT.tension_max[1] - (1 - smoothstep(0.5)) * SPAN[1])
    for k in (1, 4):
        assert np.max(np.abs(np.diff([o.upper[k] for o in out]))) <= SPAN[k] * 1.875 * DT + 1e-9
    assert out[-1].phase == NOMINAL and np.allclose(out[-1].upper, ROBOT.tension_max)


def test_platform_and_payload_never_release_a_cable():
    for kind in (KIND_PLATFORM, KIND_PAYLOAD):
        out = manage(lambda t, kind=kind: replace(DetectionOutput.none(M, ns(t)), in_collision=t > 0.5, kind=kind), 2.0)
        assert all(o.phase == NOMINAL and np.array_equal(o.upper, ROBOT.tension_max) for o in out)


# ---- manager: feasibility supervisor -----------------------------------------------------------------------
_NO_WRENCH = np.zeros(6)  # default external wrench (read only)


def lowest_tension_lp(x: np.ndarray, cable: int, upper: np.ndarray, external=_NO_WRENCH) -> float | None:
    """Independent LP: min tau_cable s.t. W tau = -(w_g + w_e), tau_min <= tau <= upper."""
    b = x[:3] + ROBOT.anchors
    u = (ROBOT.exit_points - b) / np.linalg.norm(ROBOT.exit_points - b, axis=1)[:, None]
    w = np.vstack((u.T, np.cross(ROBOT.anchors, u).T))
    need = np.array([0, 0, ROBOT.mass * ROBOT.gravity, 0, 0, 0]) - external
    res = linprog(np.eye(M)[cable], A_eq=w, b_eq=need, bounds=list(zip(ROBOT.tension_min, upper)), method="highs")
    return float(res.x[cable]) if res.status == 0 else None


def path_state(t: float) -> np.ndarray:
    p, _ = min_jerk(REFERENCE, t)
    return np.concatenate((p, np.zeros(9)))


def test_release_is_feasible_along_the_reference_contact():
    """docs/design.md §10: the static equilibrium stays feasible with cable 2 at tau_min."""
    for t in np.arange(4.6, 9.12, 0.5):
        lowest = lowest_tension_lp(path_state(t), 1, ROBOT.tension_max)
        assert lowest == pytest.approx(ROBOT.tension_min[1], abs=1e-6)
        out = manage(lambda s: contact(s), 1.2, state=path_state(t))[-1]
        assert out.upper[1] == pytest.approx(ROBOT.tension_min[1]) and not out.limited_by_feasibility


def test_infeasible_release_stops_at_feasible_bound_plus_margin():
    state = path_state(3.0)  # mid transfer: cable 2 is needed (lowest feasible tension ~9 N)
    lowest = lowest_tension_lp(state, 1, ROBOT.tension_max)
    margin = ManagerConfig().feasibility_margin
    assert lowest > ROBOT.tension_min[1] + margin
    out = manage(lambda t: contact(t), 2.0, state=state)
    final = out[-1]
    assert final.upper[1] == pytest.approx(lowest + margin, abs=1e-6)
    assert final.limited_by_feasibility and final.feasible_limit == pytest.approx(lowest + margin, abs=1e-6)
    assert final.phase == REDUCED and final.cable == 2
    assert final.schedule == pytest.approx((ROBOT.tension_max[1] - lowest - margin) / SPAN[1], abs=1e-8)
    for o in out:  # never below the limit; schedule followed until it reaches the limit
        assert o.upper[1] >= lowest + margin - 1e-6
        scheduled = ROBOT.tension_max[1] - smoothstep(o.time) * SPAN[1]
        assert o.upper[1] == pytest.approx(max(scheduled, lowest + margin), abs=1e-6)
        assert o.limited_by_feasibility == (scheduled < lowest + margin - 1e-6)
    assert lowest_tension_lp(state, 1, final.upper) is not None  # the published box holds the platform


def test_limit_is_continuous_near_tau_min():
    """Margin blend: lowest feasible tension between tau_min and tau_min + margin -> limit 2 l - tau_min."""
    found = None
    for t in np.arange(3.6, 4.6, 0.02):
        lowest = lowest_tension_lp(path_state(t), 1, ROBOT.tension_max)
        if ROBOT.tension_min[1] + 0.2 < lowest < ROBOT.tension_min[1] + 1.8:
            found = (t, lowest)
            break
    assert found is not None
    t, lowest = found
    final = manage(lambda s: contact(s), 1.2, state=path_state(t))[-1]
    assert final.upper[1] == pytest.approx(2 * lowest - ROBOT.tension_min[1], abs=1e-6) and final.limited_by_feasibility


def test_hold_infeasible_even_at_tau_max_keeps_the_cable():
    huge = np.array([0.0, 0.0, -2000.0, 0.0, 0.0, 0.0])  # 200 kg extra: nothing can hold it
    out = manage(lambda t: contact(t), 1.5, external=huge)[-1]
    assert lowest_tension_lp(START, 1, ROBOT.tension_max, huge) is None
    assert out.upper[1] == ROBOT.tension_max[1] and out.hold_infeasible and out.limited_by_feasibility


def test_external_wrench_from_detector_when_configured():
    state = path_state(6.0)
    push = np.array([0.0, 60.0, 0.0, 0.0, 0.0, 0.0])
    lowest = lowest_tension_lp(state, 1, ROBOT.tension_max, push)
    assert lowest > ROBOT.tension_min[1] + 2.0
    config = replace(ManagerConfig(), include_external_wrench=True)
    out = manage(lambda t: replace(contact(t), wrench_residual=push), 1.5, config=config, state=state)[-1]
    assert out.upper[1] == pytest.approx(lowest + 2.0, abs=1e-6)
    without = manage(lambda t: replace(contact(t), wrench_residual=push), 1.5, state=state)[-1]
    assert without.upper[1] == pytest.approx(ROBOT.tension_min[1])


# ---- closed loop with the real plant ----------------------------------------------------------------------
def closed_loop(name: str):
    """Plant (cdpr_sim, RK4 + wrapping) + detector + manager + a small computed-torque controller
    (50 Hz, tensions within the managed bounds). Returns per step (t, detection, bounds,
    true wrapped (m,), measurement)."""
    simulator = pytest.importorskip("cdpr_sim.simulator")
    from cdpr_model.feasibility import wrench_feasibility
    from cdpr_model.kinematics import straight_wrench_matrix

    scenario = load_scenario(name)
    sim = simulator.PlantSimulator(scenario)
    detector, manager = CollisionDetector(ROBOT), TensionBoundManager(ROBOT)
    command, log = sim.hold_tensions(), []
    for k in range(scenario.step_count):
        meas, t = sim.measure(), k * DT
        x = meas.state
        d = detector.update(ns(t), x, meas.lengths, meas.length_rates, meas.tensions)
        b = manager.update(ns(t), d, x)
        if k % scenario.control_decimation == 0:
            p_d, v_d = min_jerk(scenario, t)
            accel = (min_jerk(scenario, t + DT)[1] - min_jerk(scenario, t - DT)[1]) / (2 * DT)
            a_lin = accel - 400 * (x[:3] - p_d) - 40 * (x[6:9] - v_d)
            a_rot = -400 * x[3:6] - 40 * x[9:12]
            wrench = np.concatenate((ROBOT.mass * (a_lin + [0, 0, ROBOT.gravity]), ROBOT.inertia @ a_rot))
            w_mat = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, x[:3], x[3:6])
            command = wrench_feasibility(w_mat, wrench, b.lower, b.upper).tensions
        log.append((t, d, b, sim.wrap_snapshot().geometry.wrapped.copy(), meas))
        sim.step(command)
    return log


@pytest.fixture(scope="module")
def closed_loops():
    return {name: closed_loop(name) for name in ("reference", "push", "free")}


@pytest.mark.slow  # noise statistics / closed loops: outside the fast tier
def test_closed_loop_with_plant_simulator(closed_loops):
    log = closed_loops["reference"]
    onset = next(t for t, _, _, wrapped, _ in log if wrapped.any())
    first = next(d for _, d, _, _, _ in log if d.in_collision)
    print(
        f"\nclosed loop (plant simulator): wrap onset {onset:.2f} s, detected {first.time:.2f} s "
        f"(latency {(first.time - onset) * 1e3:.0f} ms), cable {first.cable}"
    )
    assert first.kind == KIND_CABLE and first.cable == 2 and 0 <= first.time - onset <= 0.1 + 1e-9
    assert all(d.kind in (KIND_NONE, KIND_CABLE) and d.cable in (0, 2) for _, d, _, _, _ in log)
    reduced = [b for t, _, b, _, _ in log if t >= first.time + 1.0]
    assert reduced and all(b.upper[1] == pytest.approx(ROBOT.tension_min[1]) and b.phase == REDUCED for b in reduced)
    for k in range(2, len(log)):  # applied@t_k was commanded at t_(k-1) or t_(k-2) within those bounds
        assert log[k][4].tensions[1] <= max(log[k - 1][2].upper[1], log[k - 2][2].upper[1]) + 1e-6
    push = [d for _, d, _, _, _ in closed_loops["push"] if d.in_collision]
    assert push and all(d.kind == KIND_PLATFORM for d in push)
    assert not any(d.in_collision for _, d, _, _, _ in closed_loops["free"])


@pytest.mark.slow  # noise statistics / closed loops: outside the fast tier
@pytest.mark.slow  # noise statistics over 20 seeds: outside the fast tier
def test_closed_loop_measurements_with_noise(closed_loops):
    """The closed loops' true measurements with seeded noise added (not fed back), 20 seeds."""

    def replay(name):
        return [(t, m.state, m.lengths, m.length_rates, m.tensions, w) for t, _, _, w, m in closed_loops[name]]

    ref, push, free = replay("reference"), replay("push"), replay("free")
    onset = next(t for t, *_, w in ref if w.any())
    latencies, wrong, false_alarms, push_platform = [], 0, 0, 0
    for seed in range(20):
        out = detect(ref, seed=seed)
        first = first_detection(out)
        latencies.append((first.time - onset) * 1e3)
        wrong += int(first.cable != 2 or any(o.contact_cables not in ((), (2,)) for o in out))
        false_alarms += sum(o.in_collision for o in out if o.time < onset)
        out_push = detect(push, seed=100 + seed)
        false_alarms += sum(o.kind == KIND_CABLE for o in out_push)
        push_platform += any(o.kind == KIND_PLATFORM for o in out_push)
        false_alarms += sum(o.in_collision for o in detect(free, seed=200 + seed))
    ms = np.array(latencies)
    values, counts = np.unique(np.round(ms).astype(int), return_counts=True)
    print(
        f"\nclosed-loop noise study (20 seeds): latency ms min {ms.min():.0f} median {np.median(ms):.0f} "
        f"max {ms.max():.0f} histogram {dict(zip(values.tolist(), counts.tolist()))}; misidentified {wrong}; "
        f"false alarms {false_alarms}; push detected as PLATFORM {push_platform}/20"
    )
    assert ms.max() <= 100.0 + 1e-6 and wrong == 0 and false_alarms == 0 and push_platform == 20


def test_management_off_publishes_nominal_bounds():
    config = replace(ManagerConfig(), management=False)
    out = manage(lambda t: contact(t), 2.0, config=config, state=path_state(3.0))
    assert all(np.array_equal(o.upper, ROBOT.tension_max) and o.phase == NOMINAL and o.cable == 0 for o in out)
