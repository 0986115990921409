"""Controller crash during a REALTIME run of the whole stack (issue 7).

Every node is a separate process (plant with the sim backend, collision detector, tension
manager, controller, allocator; scenario `free`, mode realtime). While the platform moves towards
way-point W1 (reference speed below 0.12 m/s after its 0.35 m/s peak: the watchdog drift is about
speed x watchdog_timeout + the braking distance), the controller is killed with SIGKILL. Then:
- the plant engages SAFE_HOLD within the watchdog time of the last valid command;
- the platform comes to rest (speed < 1 mm/s) within 1 s of the engagement and stays within
  20 mm of the pose held (the pose measured at the last valid command);
- a restarted controller resumes tracking: tension_cmd flows again, the plant returns to NORMAL,
  and the controller tracks its trajectory re-planned from the current pose (controller
  parameter start_from_first_state, default true in realtime: the path starts at rest where the
  platform is and runs through the same way-points with the same timing; no jump back to the
  scenario start). Because the re-planned reference starts where the platform rests, the tracking
  error starts near zero instead of at the 0.5 m jump back to the scenario start: "resumes
  tracking" is asserted as commands flowing, NORMAL again, the reference of the first command that
  reaches the plant within 10 mm of the held platform (the reference clock starts at the
  controller's first tick; commands of the first ticks can be lost to discovery or refused as
  stale by the allocator, and the minimum-jerk start moves ~t^3 meanwhile), a tracking error over
  5 s of control ticks (mean below 1.5 mm, max below the controller's progress_error_limit, the
  error at which it would pause its reference as "not following") and the platform travelling
  along the path (> 0.1 m). The window ends early at a second SAFE_HOLD, if load starves the loop
  past the watchdog again (a wall-clock event; the first hold is what is asserted).
The figures (engagement time, settling time, drift, tracking error) are printed (pytest -s).
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import node_command, processes, ros_peer, spin_until

from cdpr_common.messages import stamp_to_ns, state_from_msg
from cdpr_common.node import subscriber_qos
from cdpr_msgs.msg import CableTensions, PlatformReference, PlatformState

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

WATCHDOG = 0.1  # s, the plant's default watchdog_timeout
COMMON = {"scenario": "free", "mode": "realtime", "use_sim_time": False}
STACK = [
    ("cdpr_sim.plant_node", {**COMMON, "stop_at_end": False}),
    ("cdpr_collision.detector_node", COMMON),
    ("cdpr_collision.manager_node", COMMON),
    ("cdpr_control.allocator_node", COMMON),
]
CONTROLLER = ("cdpr_control.controller_node", {**COMMON, "controller": "res_iss_clf_qp"})


class Recorder:
    """Everything the test observes, with the receive (wall) time."""

    def __init__(self, node) -> None:
        qos = subscriber_qos("realtime")
        self.states: list[tuple[int, np.ndarray]] = []
        self.commands: list[float] = []
        self.references: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.diags: list[tuple[int, dict[str, str]]] = []
        self.controller_diags: list[dict[str, str]] = []
        node.create_subscription(PlatformState, "/cdpr/state", self.on_state, qos)
        node.create_subscription(
            CableTensions, "/cdpr/tension_cmd", lambda m: self.commands.append(time.monotonic()), qos
        )
        # transient-local: the controller's reference history from its first tick, even when this
        # subscriber discovers a restarted controller's publisher seconds late (seen under load)
        node.create_subscription(PlatformReference, "/cdpr/reference", self.on_reference, subscriber_qos("lockstep"))
        node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, 50)

    def on_state(self, msg) -> None:
        self.states.append((stamp_to_ns(msg.header.stamp), state_from_msg(msg)))

    def on_reference(self, msg) -> None:
        self.references[stamp_to_ns(msg.header.stamp)] = (np.array(msg.pose), np.array(msg.velocity))

    def on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name == "/cdpr/controller":
                self.controller_diags.append({kv.key: kv.value for kv in status.values})
            if status.name == "/cdpr/plant":
                self.diags.append((stamp_to_ns(msg.header.stamp), {kv.key: kv.value for kv in status.values}))

    def latest_reference_speed(self) -> float:
        if not self.references:
            return 0.0
        return float(np.linalg.norm(self.references[max(self.references)][1][0:3]))

    def state_between(self, start_ns: int, end_ns: int | None = None) -> list[tuple[int, np.ndarray]]:
        return [(s, x) for s, x in self.states if s >= start_ns and (end_ns is None or s < end_ns)]


def test_killed_controller_triggers_safe_hold_and_a_restarted_controller_resumes(tmp_path):
    stack = [node_command(module, params) for module, params in STACK]
    with ros_peer("watchdog_kill_test") as (node, ex), processes(*stack, log_dir=tmp_path) as procs:
        rec = Recorder(node)
        assert spin_until(ex, lambda: len(rec.states) > 50, 30.0, procs), "plant not publishing"
        for name in ("controller1", "controller2"):
            (tmp_path / name).mkdir()
        with processes(node_command(*CONTROLLER), log_dir=tmp_path / "controller1") as ctrl:
            assert spin_until(ex, lambda: len(rec.commands) > 10, 40.0, list(procs) + list(ctrl)), "no tension_cmd"
            peak = spin_until(ex, lambda: rec.latest_reference_speed() > 0.3, 60.0)
            assert peak, "reference never reached its segment-1 peak speed"
            assert spin_until(ex, lambda: rec.latest_reference_speed() < 0.12, 60.0)
            trips_before = max((int(d.get("safety.watchdog_trips", 0)) for _, d in rec.diags), default=0)
            speed_at_kill = float(np.linalg.norm(rec.states[-1][1][6:9]))
            t_kill_traj = (max(rec.references) - min(rec.references)) * 1e-9
            os.killpg(ctrl[0].pid, signal.SIGKILL)
            kill_ns = time.time_ns()
            ctrl[0].wait()

        def held_reports() -> list[tuple[int, dict[str, str]]]:
            return [(s, d) for s, d in rec.diags if s >= kill_ns - 50_000_000 and d.get("safety.state") == "SAFE_HOLD"]

        # the plant holds on its own: wait for its report, then for 1.5 s of states after the engagement
        assert spin_until(ex, lambda: bool(held_reports()), 60.0, procs), (
            "no SAFE_HOLD reported after the controller was killed"
        )
        assert spin_until(ex, lambda: len(rec.state_between(held_reports()[0][0])) >= 150, 60.0, procs), (
            "plant stopped publishing"
        )
        held = held_reports()
        engage_ns, engage = held[0]
        command_age = float(engage["safety.command_age_at_engage_s"])
        hold_pose = np.array([float(v) for v in engage["safety.hold_pose"].split()])
        hold_states = rec.state_between(engage_ns)
        # not before the watchdog timeout; how soon after it depends on the plant's timer (load): scripts/bench*
        timing = {k: v for k, v in engage.items() if k.startswith(("count.realtime.", "timer_lateness."))}
        assert WATCHDOG <= command_age < 1.0, (
            f"SAFE_HOLD {command_age:.3f} s after the last valid command; the plant's timer at the engagement: {timing}"
        )
        speeds = np.array([np.linalg.norm(x[6:9]) for _, x in hold_states])
        distances = np.array([np.linalg.norm(x[0:3] - hold_pose[0:3]) for _, x in hold_states])
        moving = np.flatnonzero(speeds >= 1e-3)
        settle = 0.0 if moving.size == 0 else (hold_states[moving[-1] + 1][0] - engage_ns) * 1e-9
        assert moving.size < len(speeds) - 20, "platform never came to rest"
        assert settle <= 1.0, f"speed below 1 mm/s only {settle:.3f} s after SAFE_HOLD"
        # the pose held is the measured pose of the last valid command: cross-check with the
        # state the test saw just before SAFE_HOLD minus the watchdog interval
        before = [x for s, x in rec.states if s <= engage_ns - int(command_age * 1e9)]
        assert np.linalg.norm(before[-1][0:3] - hold_pose[0:3]) < 0.01
        pre_engage = [x for s, x in rec.states if engage_ns - int(command_age * 1e9) <= s < engage_ns]
        drift_wait = max((np.linalg.norm(x[0:3] - hold_pose[0:3]) for x in pre_engage), default=0.0)
        # 20 mm when the hold engages on time (watchdog + 50 ms); a later engagement (timer delayed by
        # load) lets the platform coast longer, at most at its speed at the kill
        late = max(0.0, command_age - WATCHDOG - 0.05)
        allowed = 0.02 + speed_at_kill * late
        assert distances.max() < allowed and drift_wait < allowed, (
            f"drift {distances.max() * 1e3:.1f} / {drift_wait * 1e3:.1f} mm; "
            f"speed at kill {speed_at_kill:.3f} m/s, t {t_kill_traj:.2f} s"
        )
        rest_pose = hold_states[-1][1]
        restart_from = rec.states[-1][0]
        n_commands = len(rec.commands)

        with processes(node_command(*CONTROLLER), log_dir=tmp_path / "controller2") as ctrl:
            assert spin_until(ex, lambda: len(rec.commands) > n_commands + 20, 40.0, list(procs) + list(ctrl)), (
                "no tension_cmd from the restarted controller"
            )
            normal = lambda: [s for s, d in rec.diags if s > restart_from and d.get("safety.state") == "NORMAL"]  # noqa: E731
            assert spin_until(ex, lambda: bool(normal()), 30.0), "plant did not leave SAFE_HOLD"
            resumed_ns = normal()[0]  # first command applied again
            tracked = lambda: sum(1 for s, _ in rec.states if s >= resumed_ns and s in rec.references)  # noqa: E731
            assert spin_until(ex, lambda: tracked() >= 250, 60.0, procs), f"{tracked()} tracked states"  # 5 s of ticks
            assert ctrl[0].poll() is None
        # tracking from the first state whose command reached the plant (the last one computed in SAFE_HOLD)
        # up to a later SAFE_HOLD, if load starved the loop past the watchdog again (a wall-clock event,
        # counted in the plant's report and printed; the hold itself is asserted above)
        again = [s for s, d in rec.diags if s > resumed_ns and d.get("safety.state") != "NORMAL"]
        window_end = min(again, default=None)
        after = [
            (s, x)
            for s, x in rec.states
            if s >= resumed_ns - 40_000_000 and (window_end is None or s < window_end) and s in rec.references
        ]
        errors = np.array([np.linalg.norm(x[0:3] - rec.references[s][0][0:3]) for s, x in after])
        first_ref = rec.references[after[0][0]][0]
        travelled = np.linalg.norm(after[-1][1][0:3] - rest_pose[0:3])
        jump = np.linalg.norm(first_ref[0:3] - rest_pose[0:3])
        assert len(errors) >= (50 if again else 200), f"only {len(errors)} tracked states after the restart"
        first_refs = sorted(k for k in rec.references if k > restart_from)[:3]
        trace = [
            (
                round((k - resumed_ns) * 1e-6),
                round(float(np.linalg.norm(rec.references[k][0][0:3] - rest_pose[0:3])) * 1e3, 1),
            )
            for k in first_refs + [s for s, _ in after[:5]]
        ]
        assert jump < 0.01, (
            f"the restarted reference starts {jump * 1e3:.1f} mm from the held platform; (ms from resume, mm): {trace}"
        )
        # Bound: the controller's own progress_error_limit (8 mm), the error beyond which it declares
        # the platform not following and pauses its reference: "resumes tracking" means it never has
        # to. Measured 0.6-1.7 mm at most (quiet and with one core busy); 9.9-213 mm were seen
        # while the realtime plant stamped its states with the callback time but stepped one period
        # per callback, so every late or skipped timer call put the stamp-driven reference ahead of
        # the physics (fixed in cdpr_sim.plant_node.realtime_tick: simulated time on the timer grid).
        limit = float(next((d["param.progress_error_limit"] for d in rec.controller_diags[::-1]), 0.008))
        worst = int(np.argmax(errors))
        excursion = (
            f"tracking error after the restart: mean {errors.mean() * 1e3:.2f} mm, max {errors.max() * 1e3:.1f} mm "
            f"{(after[worst][0] - resumed_ns) * 1e-9:.2f} s after resuming; watchdog trips "
            f"{max(int(d.get('safety.watchdog_trips', 0)) for _, d in rec.diags)} (before the kill {trips_before})"
        )
        assert errors.mean() < 0.0015 and errors.max() < limit, excursion
        assert travelled > 0.1, "the platform did not follow the restarted trajectory"
        diag_final = rec.diags[-1][1]
        print(
            f"\nkilled {t_kill_traj:.2f} s into the trajectory at {np.round(hold_pose[0:3], 3).tolist()} m; "
            f"speed at kill {speed_at_kill * 1e3:.0f} mm/s; SAFE_HOLD {command_age * 1e3:.0f} ms after the last "
            f"valid command ({(engage_ns - kill_ns) * 1e-6:.0f} ms after kill -9); tension_cmd again "
            f"{(resumed_ns - restart_from) * 1e-9:.2f} s after the restart; settled (< 1 mm/s) "
            f"{settle:.3f} s after engagement; drift from the held pose: max {distances.max() * 1e3:.1f} mm, "
            f"at rest {distances[-1] * 1e3:.2f} mm; restart: reference starts {jump * 1e3:.2f} mm from the "
            f"platform, tracking error max {errors.max() * 1e3:.1f} "
            f"mm, first 0.25 s {errors[:25].mean() * 1e3:.2f} mm, "
            f"last 0.25 s {errors[-25:].mean() * 1e3:.2f} mm, travelled {travelled * 1e3:.0f} mm; watchdog trips "
            f"before the kill {trips_before}, total {diag_final.get('safety.watchdog_trips')}"
        )
