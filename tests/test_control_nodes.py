"""Controller and allocator nodes as separate OS processes over DDS (lockstep protocol).

The test process plays the plant and the tension manager: it publishes state@t_k and
tension_bounds@t_k, and checks that wrench_cmd / tension_cmd come back with the same stamps and
are exactly the in-process core's output for the same inputs. Invalid inputs must never produce
a command and must be counted in /diagnostics.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from ros_graph import diagnostics_values, graph_ready, keep_by_stamp
from ros_harness import node_command, processes, ros_peer, spin_until

from cdpr_common.messages import bounds_to_msg, state_to_msg, wrench_from_msg, wrench_stamped_to_msg
from cdpr_common.node import publisher_qos, subscriber_qos
from cdpr_control.allocator import TensionAllocator
from cdpr_control.controllers import controller_step, load_control_config, make_controller
from cdpr_control.trajectory import Trajectory
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CableTensions, ControllerStatus, PlatformReference, PlatformState, TensionBounds

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

SCENARIO = load_scenario("free")
ROBOT = SCENARIO.robot
PERIOD_NS = 10_000_000
# Plant steps with valid inputs (control ticks: even steps). Ticks 6 and 12 are stamps where
# stamp * 1e-9 != stamp / 1e9: the nodes must use t = stamp / 1e9 like every in-process loop.
GOOD_STEPS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 13, 14)
BAD_STATE_STEP = 10  # non-finite state (valid bounds)
BAD_BOUNDS_STEP = 16  # bounds with 7 entries (valid state)


def plant_state(k: int) -> np.ndarray:
    """A state near the reference, different at every step (so every tick's output differs)."""
    y, v, _ = Trajectory.from_scenario(SCENARIO).sample(k * 0.01)
    rng = np.random.default_rng(k)
    x = np.concatenate((y[:3], y[3:], v[:3], v[3:]))
    return x + rng.normal(scale=[2e-3] * 3 + [2e-3] * 3 + [5e-3] * 3 + [5e-3] * 3)


def bounds_at(k: int) -> tuple[np.ndarray, np.ndarray]:
    upper = ROBOT.tension_max.copy()
    upper[1] = 100.0 - 5.0 * k  # cable 2 being reduced
    return ROBOT.tension_min.copy(), upper


def expected_outputs(name: str, ticks: list[int]):
    """The in-process core on the same inputs, in the same order."""
    config = load_control_config()
    controller = make_controller(name, ROBOT, config)
    allocator = TensionAllocator(config.allocator)
    traj = Trajectory.from_scenario(SCENARIO)
    out = {}
    for k in ticks:
        stamp = k * PERIOD_NS
        lower, upper = bounds_at(k)
        step = controller_step(controller, ROBOT, traj, stamp / 1e9, plant_state(k), lower, upper)
        tensions = allocator.allocate_at(ROBOT, plant_state(k), step.output.wrench, lower, upper).tensions
        out[stamp] = (step, tensions)
    return out


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
@pytest.mark.parametrize("name", ["res_iss_clf_qp", "pid"])
def test_lockstep_commands_match_the_core_and_invalid_inputs_are_rejected(name):
    params = {"scenario": "free", "mode": "lockstep"}
    wrenches: dict[int, np.ndarray] = {}
    tensions: dict[int, np.ndarray] = {}
    statuses: dict[int, ControllerStatus] = {}
    references: dict[int, PlatformReference] = {}
    diags: list = []
    with (
        ros_peer("control_test_peer") as (node, ex),
        processes(
            node_command("cdpr_control.controller_node", {**params, "controller": name}),
            node_command("cdpr_control.allocator_node", params),
        ) as procs,
    ):
        qos = subscriber_qos("lockstep")
        keep_by_stamp(node, WrenchStamped, "/cdpr/wrench_cmd", wrenches, qos, lambda m: wrench_from_msg(m.wrench))
        keep_by_stamp(node, CableTensions, "/cdpr/tension_cmd", tensions, qos, lambda m: np.array(m.tension))
        keep_by_stamp(node, ControllerStatus, "/cdpr/controller_status", statuses, qos)
        keep_by_stamp(node, PlatformReference, "/cdpr/reference", references, qos)
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        pub_state = node.create_publisher(PlatformState, "/cdpr/state", publisher_qos())
        pub_bounds = node.create_publisher(TensionBounds, "/cdpr/tension_bounds", publisher_qos())
        ready = graph_ready(node, matched={pub_state: 2, pub_bounds: 2}, subscribers={"/cdpr/wrench_cmd": 2})
        assert spin_until(ex, ready, 30.0, procs), "nodes did not come up"
        for k in sorted(GOOD_STEPS + (BAD_STATE_STEP, BAD_BOUNDS_STEP)):
            stamp = k * PERIOD_NS
            state = plant_state(k)
            if k == BAD_STATE_STEP:
                state[4] = float("nan")
            lower, upper = bounds_at(k)
            if k == BAD_BOUNDS_STEP:
                lower, upper = lower[:7], upper[:7]
            pub_state.publish(state_to_msg(state, stamp))
            pub_bounds.publish(
                bounds_to_msg(lower, upper, stamp, cable=2, phase=TensionBounds.REDUCING, schedule=0.05 * k)
            )
        good_ticks = [k for k in GOOD_STEPS if k % 2 == 0]
        want = {k * PERIOD_NS for k in good_ticks}

        def rejected_reported() -> bool:
            ctl = diagnostics_values(diags, "/cdpr/controller")
            alloc = diagnostics_values(diags, "/cdpr/allocator")
            return all(
                int(v.get(f"rejected.{key}", 0)) >= 1 for v in (ctl, alloc) for key in ("state", "tension_bounds")
            )

        assert spin_until(ex, lambda: set(tensions) >= want and rejected_reported(), 20.0, procs), (
            sorted(wrenches),
            sorted(tensions),
            diagnostics_values(diags, "/cdpr/controller"),
        )
        spin_until(ex, lambda: False, 0.5)  # late extra commands would show up now
    assert set(wrenches) == set(tensions) == set(statuses) == set(references) == want  # no command for bad steps
    expected = expected_outputs(name, good_ticks)
    for stamp, (step, tau) in expected.items():
        np.testing.assert_array_equal(wrenches[stamp], step.output.wrench)
        np.testing.assert_array_equal(tensions[stamp], tau)
        status = statuses[stamp]
        assert status.controller == name and status.qp_status == step.output.qp_status
        np.testing.assert_array_equal(status.error, step.output.error)
        np.testing.assert_array_equal(status.tension_proposal, step.output.tensions_proposal)
        assert status.lyapunov == step.output.lyapunov and status.slack == step.output.slack
        np.testing.assert_array_equal(references[stamp].pose, step.y_d)
        np.testing.assert_array_equal(references[stamp].acceleration, step.yd_ddot)
        assert np.all(tau >= bounds_at(stamp // PERIOD_NS)[0]) and np.all(tau <= bounds_at(stamp // PERIOD_NS)[1])


def run_expecting_failure(module: str, params: dict) -> subprocess.CompletedProcess:
    return subprocess.run(node_command(module, params), capture_output=True, text=True, timeout=60)


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_bad_controller_parameter_exits_with_code_2_naming_it():
    done = run_expecting_failure("cdpr_control.controller_node", {"controller": "foo", "scenario": "free"})
    assert done.returncode == 2
    assert "'controller'" in done.stderr and "foo" in done.stderr


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_bad_control_config_exits_with_code_2_naming_the_field(tmp_path):
    text = load_control_config().source
    bad = tmp_path / "control.yaml"
    bad.write_text(Path(text).read_text().replace("epsilon_bar: 1.7", "epsilon_bar: -1.7"))
    done = run_expecting_failure("cdpr_control.allocator_node", {"config": str(bad), "scenario": "free"})
    assert done.returncode == 2 and "res_iss_clf_qp.epsilon_bar" in done.stderr


def test_realtime_stale_inputs_never_produce_commands():
    """Realtime: the controller flags a state older than max_state_age (QP_STALE_INPUT, no
    wrench); the allocator refuses a wrench command older than its bounds."""
    params = {"scenario": "free", "mode": "realtime"}
    wrenches, statuses, tensions, diags = {}, {}, {}, []
    with (
        ros_peer("control_rt_peer") as (node, ex),
        processes(
            node_command(
                "cdpr_control.controller_node", {**params, "controller": "res_iss_clf_qp", "max_state_age": 0.5}
            ),
            node_command(
                "cdpr_control.allocator_node",
                {**params, "max_command_age": 0.03, "max_state_age": 0.5},
                extra=["-r", "wrench_cmd:=test_wrench_cmd"],
            ),
        ) as procs,
    ):
        qos = subscriber_qos("realtime")
        keep_by_stamp(node, WrenchStamped, "/cdpr/wrench_cmd", wrenches, qos)
        keep_by_stamp(node, ControllerStatus, "/cdpr/controller_status", statuses, qos)
        keep_by_stamp(node, CableTensions, "/cdpr/tension_cmd", tensions, qos)
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        pub_state = node.create_publisher(PlatformState, "/cdpr/state", 10)
        pub_bounds = node.create_publisher(TensionBounds, "/cdpr/tension_bounds", 10)
        pub_wrench = node.create_publisher(WrenchStamped, "/cdpr/test_wrench_cmd", 10)
        ready = graph_ready(
            node, matched={pub_state: 2, pub_bounds: 2, pub_wrench: 1}, publishers={"/cdpr/controller_status": 1}
        )
        assert spin_until(ex, ready, 30.0, procs), "nodes did not come up"
        lower, upper = bounds_at(0)
        # fresh state and bounds -> a command with the state's stamp (repeated with a new stamp until
        # one arrives: the first samples after matching can still be lost while discovery completes)
        now = 0

        def fresh_state_commanded() -> bool:
            nonlocal now
            now = node.get_clock().now().nanoseconds
            pub_bounds.publish(bounds_to_msg(lower, upper, now, 0, TensionBounds.NOMINAL, 0.0))
            pub_state.publish(state_to_msg(plant_state(0), now))
            return spin_until(ex, lambda: now in wrenches, 1.0, procs)

        assert spin_until(ex, fresh_state_commanded, 30.0, procs)
        # a state 2 s old -> stale: status only
        old = node.get_clock().now().nanoseconds - 2_000_000_000
        pub_state.publish(state_to_msg(plant_state(2), old))
        assert spin_until(ex, lambda: old in statuses, 5.0, procs)
        assert statuses[old].qp_status == ControllerStatus.QP_STALE_INPUT and old not in wrenches
        # allocator: a wrench 0.2 s older than the bounds is refused, a current one is allocated
        # (the state must be fresh too: a newest state older than max_state_age is "missing")
        # (tried again with new stamps until one is allocated: the allocator must hold the fresh
        # bounds and state before the wrench arrives, which the test cannot observe; every stale
        # wrench of every try must be refused)
        fresh, stale_stamps = 0, []

        def fresh_wrench_allocated() -> bool:
            nonlocal fresh
            fresh = node.get_clock().now().nanoseconds
            pub_bounds.publish(bounds_to_msg(lower, upper, fresh, 0, TensionBounds.NOMINAL, 0.0))
            pub_state.publish(state_to_msg(plant_state(0), fresh))
            spin_until(ex, lambda: False, 0.2)  # pacing of the tries, not a synchronisation
            stale_stamps.append(fresh - 200_000_000)
            pub_wrench.publish(wrench_stamped_to_msg(-ROBOT.gravity_wrench, stale_stamps[-1]))
            pub_wrench.publish(wrench_stamped_to_msg(-ROBOT.gravity_wrench, fresh))
            return spin_until(ex, lambda: fresh in tensions, 2.0, procs)

        assert spin_until(ex, fresh_wrench_allocated, 30.0, procs)
        assert spin_until(
            ex,
            lambda: int(diagnostics_values(diags, "/cdpr/allocator").get("rejected.wrench_cmd_stale", 0)) >= 1,
            5.0,
            procs,
        )
        assert not set(stale_stamps) & set(tensions)
        tau = np.array(tensions[fresh].tension)
        assert np.all(tau >= lower) and np.all(tau <= upper)


def test_lockstep_off_tick_inputs_are_validated_counted_and_not_ticked():
    """Lockstep: a state or tension_bounds between control ticks is not a tick (the policy joins
    the control ticks only), but it is still decoded and validated: a malformed one is counted as
    rejected like any other input, a valid one is not, and its stamp is the node's current time
    (diagnostics stamp). The raw subscriptions' own callbacks are fed in this process."""
    import rclpy

    from cdpr_common import cdr
    from cdpr_control.controller_node import ControllerNode

    rclpy.init(args=["--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=free"])
    node = ControllerNode()
    try:
        published: list = []
        node.pub_wrench = type("P", (), {"publish": lambda _self, raw: published.append(raw)})()
        callbacks = {s.topic_name: s.callback for s in node.subscriptions}
        on_state, on_bounds = callbacks["/cdpr/state"], callbacks["/cdpr/tension_bounds"]
        lower, upper = bounds_at(1)
        off = PERIOD_NS  # plant step 1: between the control ticks 0 and 2
        assert off % node.control_period_ns != 0
        bad_state = plant_state(1)
        bad_state[7] = np.nan
        on_state(cdr.state_to_cdr(plant_state(1), off))  # valid, off-tick: nothing
        on_bounds(cdr.bounds_to_cdr(lower, upper, off, 0, 0, 0.0))
        assert dict(node.rejected) == {} and published == []
        on_state(cdr.state_to_cdr(bad_state, off))
        on_bounds(cdr.bounds_to_cdr(upper, lower, off, 0, 0, 0.0))  # lower above upper
        on_bounds(cdr.bounds_to_cdr(lower, upper, off, 0, 0, 0.0)[:30])  # truncated
        assert dict(node.rejected) == {"state": 1, "tension_bounds": 2}
        assert published == [] and node.policy.time_ns() == off
        tick = 2 * PERIOD_NS  # a control tick: one command, from the valid inputs
        on_state(cdr.state_to_cdr(plant_state(2), tick))
        on_bounds(cdr.bounds_to_cdr(*bounds_at(2), tick, 0, 0, 0.0))
        assert len(published) == 1 and cdr.wrench_from_cdr(published[0])[0] == tick
        values = {kv.key: kv.value for kv in node.diagnostic_status().values}
        assert values["rejected.state"] == "1" and values["rejected.tension_bounds"] == "2"
    finally:
        node.destroy_node()
        rclpy.shutdown()
