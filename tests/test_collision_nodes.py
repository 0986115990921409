"""Process-level test of the collision detector and tension manager nodes (lockstep protocol).

Both nodes run as separate processes (python -m ...); this test plays the plant: it publishes
state@t_k and cable_states@t_k for 50 steps (a synthetic length residual on cable 2 that grows,
then vanishes) and checks that collision@t_k and tension_bounds@t_k arrive for every stamp with
exactly the values of the cores run in-process on the same inputs, that malformed inputs are
rejected and counted (and the step still published), and that bad parameters exit with code 2.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState

from cdpr_collision.bounds import ManagerConfig, TensionBoundManager
from cdpr_collision.detector import CollisionDetector, DetectorConfig
from cdpr_common.messages import ns_to_stamp, stamp_to_ns, state_to_msg
from cdpr_common.node import publisher_qos, subscriber_qos
from cdpr_model.feasibility import hold_wrench, wrench_feasibility
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CollisionEvent, PlatformState, TensionBounds

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

STEPS = 50
PERIOD_NS = 10_000_000
BAD_CABLES = {20: "nan", 45: "short"}  # step -> kind of malformed cable_states published instead
BAD_STATE = {40}  # steps whose state has a NaN
DETECTOR_PARAMS = {"onset_samples": 2, "end_samples": 2, "length_onset_threshold": 0.0008, "warmup_samples": 5}
MANAGER_PARAMS = {"ramp_time": 0.12, "hold_time": 0.03, "feasibility_margin": 1.5}

SCENARIO = load_scenario("reference")
ROBOT = SCENARIO.robot
M = ROBOT.cable_count


def inputs(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step k: platform moving slowly along +x; cable 2 residual 0.25 mm/step from step 8, gone at 30."""
    t = k * PERIOD_NS / 1e9
    x = np.concatenate((SCENARIO.start_position + [0.02 * t, 0.0, 0.0], [0.001, -0.002, 0.003], [0.02, 0, 0, 0, 0, 0]))
    from cdpr_model.kinematics import rotation_zyx

    b = x[:3] + ROBOT.anchors @ rotation_zyx(x[3:6]).T
    lengths = np.linalg.norm(ROBOT.exit_points - b, axis=1)
    if 8 <= k < 30:
        lengths[1] += 0.00025 * (k - 7)
    w = straight_wrench_matrix(ROBOT.exit_points, ROBOT.anchors, x[:3], x[3:6])
    tensions = wrench_feasibility(w, hold_wrench(ROBOT.gravity_wrench), ROBOT.tension_min, ROBOT.tension_max).tensions
    return x, lengths, np.zeros(M), tensions


def expected_outputs(all_inputs):
    """The cores in-process, with the nodes' handling of rejected inputs (detector: previous
    decision re-stamped; manager: last valid state)."""
    detector = CollisionDetector(ROBOT, DetectorConfig.from_mapping(DETECTOR_PARAMS))
    # the node's held-interval horizon: one control period (a new ramp starts on the control grid)
    manager = TensionBoundManager(
        ROBOT, ManagerConfig.from_mapping(MANAGER_PARAMS), SCENARIO.plant_period * SCENARIO.control_decimation
    )
    detections, bounds, last_x = [], [], None
    for k, (x, lengths, rates, tensions) in enumerate(all_inputs):
        t = k * PERIOD_NS  # [ns]
        d = detector.hold(t) if k in BAD_CABLES or k in BAD_STATE else detector.update(t, x, lengths, rates, tensions)
        if k not in BAD_STATE:
            last_x = x
        detections.append(d)
        bounds.append(manager.update(t, d, last_x))
    return detections, bounds


def ros_args(params: dict) -> list[str]:
    args = ["--ros-args"]
    for key, value in params.items():
        args += ["-p", f"{key}:={value}"]
    return args


def launch(module: str, params: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", f"cdpr_collision.{module}", *ros_args(params)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ.copy(),
    )


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Plant(Node):
    """Test-side stand-in for the plant plus recorders of the nodes' outputs."""

    def __init__(self) -> None:
        super().__init__("collision_test_plant", namespace="/cdpr")
        self.pub_state = self.create_publisher(PlatformState, "state", publisher_qos())
        self.pub_cables = self.create_publisher(JointState, "cable_states", publisher_qos())
        self.collisions: dict[int, CollisionEvent] = {}
        self.bounds: dict[int, TensionBounds] = {}
        self.diagnostics: dict[str, dict[str, str]] = {}
        qos = subscriber_qos("lockstep")
        self.create_subscription(
            CollisionEvent, "collision", lambda m: self.collisions.__setitem__(stamp_to_ns(m.header.stamp), m), qos
        )
        self.create_subscription(
            TensionBounds, "tension_bounds", lambda m: self.bounds.__setitem__(stamp_to_ns(m.header.stamp), m), qos
        )
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, 50)

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}


def cable_msg(stamp_ns: int, lengths, rates, tensions) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [f"cable_{i + 1}" for i in range(len(lengths))]
    msg.position, msg.velocity, msg.effort = (
        list(map(float, lengths)),
        list(map(float, rates)),
        list(map(float, tensions)),
    )
    return msg


def spin_until(node: Node, condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if condition():
            return True
    return condition()


@pytest.fixture(scope="module")
def plant():
    rclpy.init()
    node = Plant()
    procs = [launch("detector_node", DETECTOR_PARAMS), launch("manager_node", MANAGER_PARAMS)]
    yield node, procs
    for proc in procs:
        stop(proc)
    node.destroy_node()
    rclpy.shutdown()


def test_lockstep_outputs_match_the_cores(plant):
    node, procs = plant
    ready = spin_until(
        node,
        lambda: (
            node.pub_state.get_subscription_count() >= 2
            and node.pub_cables.get_subscription_count() >= 1
            and node.count_publishers("/cdpr/collision") >= 1
            and node.count_publishers("/cdpr/tension_bounds") >= 1
        ),
        20.0,
    )
    if not ready:
        for proc in procs:
            stop(proc)
        pytest.fail("nodes not matched: " + " | ".join(p.stderr.read()[-2000:] for p in procs))
    all_inputs = [inputs(k) for k in range(STEPS)]
    for k, (x, lengths, rates, tensions) in enumerate(all_inputs):
        stamp = k * PERIOD_NS
        state = state_to_msg(x, stamp)
        if k in BAD_STATE:
            state.twist.linear.y = float("nan")
        node.pub_state.publish(state)
        cables = cable_msg(stamp, lengths, rates, tensions)
        if BAD_CABLES.get(k) == "nan":
            cables.effort[3] = float("nan")
        elif BAD_CABLES.get(k) == "short":
            cables = cable_msg(stamp, lengths[:3], rates[:3], tensions[:3])
        node.pub_cables.publish(cables)
        rclpy.spin_once(node, timeout_sec=0.0)
    stamps = [k * PERIOD_NS for k in range(STEPS)]
    assert spin_until(node, lambda: all(s in node.collisions and s in node.bounds for s in stamps), 20.0), (
        f"missing collision {sorted(set(stamps) - set(node.collisions))[:5]}, "
        f"bounds {sorted(set(stamps) - set(node.bounds))[:5]}"
    )
    detections, bounds = expected_outputs(all_inputs)
    for stamp, d, b in zip(stamps, detections, bounds):
        c, tb = node.collisions[stamp], node.bounds[stamp]
        assert (c.in_collision, c.cable, c.kind) == (d.in_collision, d.cable, d.kind), f"step {stamp // PERIOD_NS}"
        assert (stamp_to_ns(c.onset), stamp_to_ns(c.end)) == (d.onset, d.end)
        np.testing.assert_allclose(c.residual, d.residual, atol=1e-12)
        np.testing.assert_allclose(c.wrench_residual, d.wrench_residual, atol=1e-9)
        np.testing.assert_allclose(tb.upper, b.upper, atol=1e-9)
        np.testing.assert_allclose(tb.lower, b.lower, atol=0)
        assert (tb.cable, tb.phase, tb.limited_by_feasibility) == (b.cable, b.phase, b.limited_by_feasibility)
        assert tb.schedule == pytest.approx(b.schedule, abs=1e-12)
        assert tb.feasible_limit == pytest.approx(b.feasible_limit, abs=1e-9)
    # the run exercises detection on cable 2, the ramp, the end, hold, restore and back to nominal
    kinds = [(d.in_collision, d.cable) for d in detections]
    assert (True, 2) in kinds and kinds[-1] == (False, 0)
    phases = [b.phase for b in bounds]
    assert {0, 1, 2, 3} <= set(phases) and phases[-1] == 0
    assert min(b.upper[1] for b in bounds) < ROBOT.tension_max[1] - 50.0

    # malformed inputs rejected and counted by both nodes (diagnostics at 1 Hz)
    def counted():
        det = node.diagnostics.get("/cdpr/collision_detector", {})
        man = node.diagnostics.get("/cdpr/tension_manager", {})
        return (
            det.get("rejected.cable_states") == "2"
            and det.get("rejected.state") == "1"
            and man.get("rejected.state") == "1"
            and man.get("count.steps") == str(STEPS)
        )

    assert spin_until(node, counted, 5.0), node.diagnostics
    assert node.diagnostics["/cdpr/collision_detector"]["count.held"] == "3"


BAD_PARAMETERS = [
    ("detector_node", {"length_onset_threshold": -1.0}, "length_onset_threshold"),
    ("detector_node", {"length_release_threshold": 0.01}, "length_release_threshold"),
    ("detector_node", {"onset_samples": "many"}, "onset_samples"),
    ("manager_node", {"ramp_time": 0.0}, "ramp_time"),
    ("manager_node", {"config_file": "/nonexistent/collision.yaml"}, "no such file"),
    ("manager_node", {"mode": "fast"}, "mode"),
]


def test_bad_parameter_exits_2_naming_the_field():
    procs = [launch(module, params) for module, params, _ in BAD_PARAMETERS]  # in parallel
    try:
        results = [proc.communicate(timeout=30) for proc in procs]
    finally:
        for proc in procs:
            stop(proc)
    for (module, params, field), proc, (_, err) in zip(BAD_PARAMETERS, procs, results):
        assert proc.returncode == 2, f"{module} {params}: exit {proc.returncode}, {err}"
        assert field in err, f"{module} {params}: {err}"
