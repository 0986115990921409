"""Reference scenario, platform driven kinematically along the reference (issue 3)."""

from __future__ import annotations

import numpy as np

from cdpr_model.kinematics import anchors_world, rotation_zyx
from cdpr_model.scenario import load_scenario
from cdpr_sim.simulator import PlantSimulator
from cdpr_sim.wrapping import WrapMemory, cable_geometry, update_memory


def min_jerk_path(scenario, t: float) -> np.ndarray:
    """Independent quintic (10s^3 - 15s^4 + 6s^5) between the scenario's way-points."""
    points = np.vstack([scenario.start_position, scenario.trajectory.waypoints])
    ends = np.cumsum(scenario.trajectory.segment_durations)
    k = int(np.searchsorted(ends, t, side="right"))
    if k >= len(ends):
        return points[-1]
    t0 = 0.0 if k == 0 else ends[k - 1]
    s = (t - t0) / scenario.trajectory.segment_durations[k]
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return points[k] + blend * (points[k + 1] - points[k])


def sweep(scenario, dt=0.01):
    robot = scenario.robot
    memory = WrapMemory.unwrapped(robot.cable_count)
    sim = PlantSimulator(scenario)
    times, wrapped, excess = [], [], []
    for k in range(int(round(scenario.duration / dt)) + 1):
        t = k * dt
        b = anchors_world(min_jerk_path(scenario, t), rotation_zyx(np.zeros(3)), robot.anchors)
        cyl = sim.obstacle_at(t)
        memory = update_memory(robot.exit_points, b, cyl, memory)
        geo = cable_geometry(robot.exit_points, b, cyl, memory)
        times.append(t)
        wrapped.append(geo.wrapped.copy())
        excess.append(geo.length - geo.straight_length)
    return np.array(times), np.array(wrapped), np.array(excess)


def test_only_cable_2_meets_the_arm_at_4_56_s_and_stays_wrapped():
    times, wrapped, excess = sweep(load_scenario("reference"))
    assert not wrapped[:, [0, 2, 3, 4, 5, 6, 7]].any(), "only cable 2 may touch the arm"
    onset = times[np.argmax(wrapped[:, 1])]
    assert abs(onset - 4.56) <= 0.02, onset
    assert wrapped[times >= onset, 1].all(), "cable 2 must stay wrapped to the end"
    print(f"\nreference (kinematic): cable 2 onset {onset:.2f} s, extra length at 9.12 s {excess[-1, 1] * 1e3:.2f} mm")
    assert 0.005 < excess[-1, 1] < 0.03


def test_withdraw_variant_unwraps_before_the_end():
    times, wrapped, _ = sweep(load_scenario("withdraw"))
    onset = times[np.argmax(wrapped[:, 1])]
    after = times[(times > onset) & ~wrapped[:, 1]]
    assert after.size and after[0] < 9.0, "contact must end well before 9.12 s"
    assert after[0] > 6.5
