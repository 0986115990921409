"""Detection and bound management in the closed loop with the wrapping plant (issue 5).

Ground truth is the simulator's wrap memory (what sim/wrap publishes); the detector sees only
measured pose/twist, cable lengths and tensions.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_collision.bounds import smoothstep
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CollisionEvent
from cdpr_sim.simulator import PlantConfig, SensorModel

CABLE = CollisionEvent.CABLE


def run(name: str, controller: str = "res_iss_clf_qp", plant_config: PlantConfig = PlantConfig(), **scenario_changes):
    scenario = load_scenario(name)
    if scenario_changes:
        scenario = replace(scenario, **scenario_changes)
    return ClosedLoop(scenario, controller, plant_config=plant_config).run().arrays()


def first_time(times, mask):
    return float(times[np.argmax(mask)]) if np.any(mask) else None


@pytest.fixture(scope="module")
def reference():
    return run("reference")


def test_reference_cable_2_detected_within_100_ms_and_identified(reference):
    t = reference["time"]
    onset = first_time(t, reference["wrapped"][:, 1])
    cable_alarm = reference["in_collision"] & (reference["collision_kind"] == CABLE)
    detected = first_time(t, cable_alarm)
    assert onset is not None and detected is not None
    latency = detected - onset
    print(f"\nreference: geometric onset {onset:.2f} s, detected {detected:.2f} s, latency {latency * 1e3:.0f} ms")
    assert 0.0 <= latency <= 0.100 + 1e-9
    assert set(reference["collision_cable"][cable_alarm]) == {2}, "only cable 2 may ever be flagged"
    assert not reference["wrapped"][:, [0, 2, 3, 4, 5, 6, 7]].any()


def test_reference_bound_follows_the_schedule_after_detection(reference):
    t = reference["time"]
    detected = first_time(t, reference["in_collision"] & (reference["collision_kind"] == CABLE))
    upper = reference["upper"][:, 1]
    s = smoothstep((t - detected) / 1.0)
    expected = 100.0 - s * (100.0 - 1.0)
    after = t >= detected
    # the supervisor may stop the release above tau_min; in the reference it stays feasible
    np.testing.assert_allclose(upper[after], expected[after], atol=1e-9)
    assert np.all(upper[t < detected] == 100.0)
    assert upper[-1] == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["free", "push"])
def test_no_cable_collision_without_contact(name):
    rec = run(name)
    cable_alarm = rec["in_collision"] & (rec["collision_kind"] == CABLE)
    assert not cable_alarm.any(), f"{name}: false cable alarm at t = {rec['time'][cable_alarm][:3]}"
    assert np.all(rec["upper"] == 100.0)
    if name == "push":
        platform = rec["in_collision"] & (rec["collision_kind"] == CollisionEvent.PLATFORM)
        seen = rec["time"][platform]
        print(f"\npush: platform contact reported from {seen.min():.2f} to {seen.max():.2f} s")
        assert seen.size and 4.0 <= seen.min() <= 4.3 and seen.max() <= 5.3


def test_withdraw_end_detected_within_100_ms_and_bound_restored_by_schedule():
    rec = run("withdraw")
    t = rec["time"]
    wrapped = rec["wrapped"][:, 1]
    onset = first_time(t, wrapped)
    unwrap = first_time(t, (t > onset) & ~wrapped)
    cable_alarm = rec["in_collision"] & (rec["collision_kind"] == CABLE)
    detected = first_time(t, cable_alarm)
    end = first_time(t, (t > detected) & ~cable_alarm)
    print(f"\nwithdraw: unwrap {unwrap:.2f} s, end detected {end:.2f} s ({(end - unwrap) * 1e3:.0f} ms)")
    assert unwrap is not None and end is not None and abs(end - unwrap) <= 0.100 + 1e-9
    upper = rec["upper"][:, 1]
    restore_start = end + 1.0
    expected = 1.0 + smoothstep((t - restore_start) / 1.0) * 99.0
    late = t >= restore_start
    np.testing.assert_allclose(upper[late], expected[late], atol=1e-9)
    assert upper[-1] == pytest.approx(100.0), "restored to tau_max 2 s after the end of contact"


@pytest.mark.slow  # noise statistics / closed loops: outside the fast tier
def test_noise_latency_and_false_alarms_over_20_seeds():
    """Sensor noise on: latency distribution and false alarms (reported; bars on the mean)."""
    latencies, false_alarms, wrong = [], 0, 0
    for seed in range(20):
        cfg = PlantConfig(
            sensors=SensorModel(
                length_std=1e-4,
                tension_std=0.2,
                position_std=1e-4,
                angle_std=1e-4,
                velocity_std=1e-3,
                angular_velocity_std=1e-3,
                seed=seed,
            )
        )
        rec = run("reference", plant_config=cfg)
        t = rec["time"]
        onset = first_time(t, rec["wrapped"][:, 1])
        alarm = rec["in_collision"] & (rec["collision_kind"] == CABLE)
        false_alarms += int(np.any(alarm & (t < onset)))
        wrong += int(np.any(rec["collision_cable"][alarm] != 2))
        detected = first_time(t, alarm & (t >= onset))
        latencies.append(np.inf if detected is None else detected - onset)
    lat_ms = np.array(latencies) * 1e3
    print(
        f"\nnoise, 20 seeds: latency ms min {lat_ms.min():.0f} median {np.median(lat_ms):.0f} "
        f"max {lat_ms.max():.0f}; runs with a false alarm before onset: {false_alarms}; wrong cable: {wrong}"
    )
    assert np.all(np.isfinite(lat_ms)), "every seed must detect the contact"
    assert false_alarms == 0 and wrong == 0
    assert lat_ms.max() <= 150.0
