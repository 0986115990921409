"""Issue 15: a plant started alone (as the README says) keeps running past its scenario and passes
`cdpr check-plant`; `cdpr estop on` (and `cdpr topic pub` on its topic) engages its e-stop;
`cdpr node list`; `cdpr param
list|get|set` changes a dynamic threshold in a running controller (seen on its /diagnostics and
in its behaviour) and is refused for a read-only parameter and for an invalid value."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from ros_harness import node_command, processes, ros_peer, spin_until

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

SHARED_MACHINE = ["--reaction-margin", "0.02"]


def cdpr(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cdpr_bringup", *args], capture_output=True, text=True, timeout=timeout
    )


def _safety_state(diagnostics: dict, name: str = "/cdpr/plant") -> str | None:
    status = diagnostics.get(name)
    return {kv.key: kv.value for kv in status.values}.get("safety.state") if status is not None else None


def test_standalone_plant_runs_on_and_passes_check_plant():
    from cdpr_msgs.msg import PlatformState

    # As the README starts it, with a 1 s scenario duration: it must not end at 1 s.
    plant = node_command("cdpr_sim.plant_node", {"scenario": "reference", "mode": "realtime", "duration": 1.0})
    with processes(plant) as procs, ros_peer("standalone_probe") as (node, executor):
        stamps: list[int] = []
        node.create_subscription(
            PlatformState,
            "/cdpr/state",
            lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
            100,
        )
        assert spin_until(executor, lambda: len(stamps) > 1 and stamps[-1] - stamps[0] > 2.5e9, 60, procs), (
            "the plant stopped publishing"
        )
        assert procs[0].poll() is None, "the plant ended after its scenario duration"
        res = cdpr("check-plant", "--namespace", "/cdpr", "--duration", "2.0", *SHARED_MACHINE, timeout=120)
        code, out = res.returncode, res.stdout + res.stderr
        assert procs[0].poll() is None, "the plant died during the check"
    assert code == 0, out


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_estop_node_list_and_params():
    from diagnostic_msgs.msg import DiagnosticArray

    plant = node_command("cdpr_sim.plant_node", {"scenario": "free", "mode": "realtime"})
    controller = node_command("cdpr_control.controller_node", {"scenario": "free", "mode": "realtime"})
    with processes(plant, controller) as procs, ros_peer("verbs_probe") as (node, executor):
        latest: dict = {}

        def on_diag(msg):
            for s in msg.status:
                latest[s.name] = s

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
        assert spin_until(executor, lambda: "/cdpr/plant" in latest and "/cdpr/controller" in latest, 60, procs)
        assert _safety_state(latest) != "ESTOP"

        # list until both nodes show up (a readiness predicate, 120 s deadline). Ten listings (~35 s)
        # once showed only the plant: in a domain crowded past 32 participants, a controller and a
        # listing both of participant id >= 32 never discovered each other (rmw_fastrtps probes ids
        # 0..31 only); `cdpr node list` now probes 120 (test_node_list_finds_a_node_beyond_32_participants)
        deadline = time.monotonic() + 120.0
        while True:
            listed = cdpr("node", "list")
            if listed.returncode != 0 or {"/cdpr/plant", "/cdpr/controller"} <= set(listed.stdout.split()):
                break
            if time.monotonic() > deadline:
                break
        assert listed.returncode == 0 and {"/cdpr/plant", "/cdpr/controller"} <= set(listed.stdout.split()), (
            listed.stdout
        )

        on = cdpr("estop", "on")
        assert on.returncode == 0, on.stdout + on.stderr
        assert spin_until(executor, lambda: _safety_state(latest) == "ESTOP", 30, procs), _safety_state(latest)
        off = cdpr("estop", "off")
        assert off.returncode == 0, off.stdout + off.stderr
        assert spin_until(executor, lambda: _safety_state(latest) != "ESTOP", 30, procs)
        # the same e-stop through its topic, with `cdpr topic pub`
        pub = cdpr("topic", "pub", "/cdpr/emergency_stop", "std_msgs/msg/Bool", "{data: true}", "--once")
        assert pub.returncode == 0, pub.stdout + pub.stderr
        assert spin_until(executor, lambda: _safety_state(latest) == "ESTOP", 30, procs)
        assert cdpr("estop", "off").returncode == 0
        assert spin_until(executor, lambda: _safety_state(latest) != "ESTOP", 30, procs)
        wrong = cdpr("topic", "pub", "/cdpr/emergency_stop", "std_msgs/msg/Bool", "{dta: true}", "--once")
        assert wrong.returncode == 2 and "dta: no such field" in wrong.stderr, wrong.stderr

        listing = cdpr("param", "list", "/cdpr/controller")
        assert listing.returncode == 0 and "progress_error_limit  (dynamic)" in listing.stdout, listing.stdout
        assert "  controller\n" in listing.stdout  # read-only: no (dynamic) mark
        got = cdpr("param", "get", "/cdpr/controller", "max_state_age")
        assert got.returncode == 0 and float(got.stdout) == 0.05, got.stdout

        changed = cdpr("param", "set", "/cdpr/controller", "max_state_age", "0.08")
        assert changed.returncode == 0, changed.stdout + changed.stderr
        assert float(cdpr("param", "get", "/cdpr/controller", "max_state_age").stdout) == 0.08

        def reported() -> str | None:
            s = latest.get("/cdpr/controller")
            return {kv.key: kv.value for kv in s.values}.get("param.max_state_age") if s else None

        assert spin_until(executor, lambda: reported() == "0.08", 30, procs), reported()

        refused = cdpr("param", "set", "/cdpr/controller", "controller", "pid")
        assert refused.returncode == 1 and "read-only" in refused.stderr, refused.stderr
        invalid = cdpr("param", "set", "/cdpr/controller", "max_state_age", "-1.0")
        assert invalid.returncode == 1 and "max_state_age" in invalid.stderr and "positive" in invalid.stderr
        assert float(cdpr("param", "get", "/cdpr/controller", "max_state_age").stdout) == 0.08
        assert all(p.poll() is None for p in procs)


CROWD = 32  # rmw_fastrtps's LOCALHOST discovery probes the ports of participant ids 0..31 only
FILLER = """
import sys, rclpy
from rclpy.node import Node
keep = []
for i in range(int(sys.argv[1])):
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    keep.append(Node(f"filler_{i}", context=context, start_parameter_services=False))
print("ready", flush=True)
sys.stdin.read()  # until the test closes it
"""
TARGET = """
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
rclpy.init()
node = Node("crowded_target", namespace="/cdpr")
print("ready", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
"""


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_node_list_finds_a_node_beyond_32_participants():
    """A domain with more than 32 participants on the host: the target's participant takes an id
    of 32 or more (the first 32 taken by the filler process), which no LOCALHOST participant
    probes, and a listing that itself gets an id of 32 or more would never discover it (what made
    test_estop_node_list_and_params list only the plant; docs/notes/s7-exit.md). `cdpr node list`
    probes 120 participant ports (cdpr_common.isolation.wide_localhost_environment)."""
    filler = subprocess.Popen(
        [sys.executable, "-c", FILLER, str(CROWD)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    target = None
    try:
        assert filler.stdout.readline().strip() == "ready", "the filler participants did not start"
        target = subprocess.Popen([sys.executable, "-c", TARGET], stdout=subprocess.PIPE, text=True)
        assert target.stdout.readline().strip() == "ready", "the target node did not start"
        listed = cdpr("node", "list", timeout=120)
        names = set(listed.stdout.split())
        assert listed.returncode == 0 and "/cdpr/crowded_target" in names, (listed.stdout, listed.stderr)
    finally:
        if target is not None:
            target.terminate()
            target.wait(timeout=30)
        filler.stdin.close()
        filler.wait(timeout=30)


def test_param_set_changes_a_pid_gain_in_a_running_controller():
    """Against an independent closed form: at rest with a constant position error e_x and ki = 0,
    the PID's force is m (-kp e_x) + gravity terms, so raising kp by dkp changes wrench_cmd.force.x
    by -m dkp e_x."""
    from geometry_msgs.msg import WrenchStamped

    from cdpr_common.messages import bounds_to_msg, state_to_msg
    from cdpr_common.node import publisher_qos
    from cdpr_model.scenario import load_scenario
    from cdpr_msgs.msg import PlatformState, TensionBounds

    scenario = load_scenario("free")
    robot = scenario.robot
    controller = node_command(
        "cdpr_control.controller_node",
        {"scenario": "free", "mode": "realtime", "controller": "pid", "start_delay": 1000.0},
    )
    with processes(controller) as procs, ros_peer("gain_probe") as (node, executor):
        pub_state = node.create_publisher(PlatformState, "/cdpr/state", publisher_qos(10))
        pub_bounds = node.create_publisher(TensionBounds, "/cdpr/tension_bounds", publisher_qos(10))
        forces: list[tuple[int, float]] = []
        node.create_subscription(
            WrenchStamped,
            "/cdpr/wrench_cmd",
            lambda m: forces.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.wrench.force.x)),
            100,
        )
        offset = {"x": 0.0}

        def publish() -> None:
            stamp = time.time_ns()
            state = np.zeros(12)
            state[0:3] = scenario.start_position + np.array([offset["x"], 0.0, 0.0])
            pub_bounds.publish(bounds_to_msg(robot.tension_min, robot.tension_max, stamp, 0, 0, 0.0))
            pub_state.publish(state_to_msg(state, stamp))

        node.create_timer(0.01, publish)
        assert spin_until(executor, lambda: len(forces) > 5, 60, procs), "no wrench_cmd"
        assert cdpr("param", "set", "/cdpr/controller", "pid.ki", "[0, 0, 0, 0, 0, 0]").returncode == 0
        offset["x"] = 0.01  # the reference holds the first state's position (start_delay)

        def settled_force(after_ns: int) -> float:
            n = len(forces)
            assert spin_until(executor, lambda: len([f for s, f in forces[n:] if s > after_ns]) >= 10, 60, procs)
            return float(np.median([f for s, f in forces[n:] if s > after_ns][-5:]))

        before = settled_force(time.time_ns())
        kp = cdpr("param", "get", "/cdpr/controller", "pid.kp")
        kp0 = yaml_list(kp.stdout)[0]
        changed = cdpr(
            "param", "set", "/cdpr/controller", "pid.kp", f"[{kp0 + 300}, {kp0 + 300}, {kp0 + 300}, 300, 300, 300]"
        )
        assert changed.returncode == 0, changed.stderr
        after = settled_force(time.time_ns())
        expected = -robot.mass * 300.0 * 0.01
        assert after - before == pytest.approx(expected, rel=1e-3), (before, after, expected)
        refused = cdpr("param", "set", "/cdpr/controller", "pid.kp", "[1, 2, 3]")
        assert refused.returncode == 1 and "6 finite numbers" in refused.stderr


def yaml_list(text: str) -> list[float]:
    import yaml

    return [float(v) for v in yaml.safe_load(text)]
