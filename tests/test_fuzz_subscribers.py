"""Malformed inputs fuzzed into every subscriber of every node (issue 7), over real topics.

Each node runs as its own process in its own namespace (realtime mode), so the test process is
the only other participant: it plays the node's peers with valid background inputs at 50 Hz
(stamped now) and, one subscriber at a time, publishes hypothesis-generated messages on the
fuzzed topic instead: random array sizes, NaN / inf / huge values, empty / duplicate / wrong
cable names, out-of-range cable numbers and kinds, zero / negative / far-future / nanosec >= 1e9
stamps. Asserted:
- every node process is alive after every message;
- no non-finite float in any message on any output topic (recursively over all fields);
- every malformed message is counted: the node's /diagnostics counter rejected.<topic> equals
  the number of messages an independent oracle (the contract: sizes, finiteness, names,
  ranges, lower <= upper) classified as malformed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import node_command, processes, ros_peer, spin_until
from sensor_msgs.msg import JointState

from cdpr_common.messages import (
    MAX_RESIDUAL_ABS,
    MAX_STATE_ABS,
    MAX_TENSION_ABS,
    MAX_WRENCH_ABS,
    bounds_to_msg,
    ns_to_stamp,
    state_to_msg,
    tensions_to_msg,
    wrench_stamped_to_msg,
)
from cdpr_common.node import publisher_qos
from cdpr_model.feasibility import hold_wrench
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import (
    CableTensions,
    CollisionEvent,
    ControllerStatus,
    PlatformReference,
    PlatformState,
    TensionBounds,
)

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

SCENARIO = load_scenario("reference")
ROBOT = SCENARIO.robot
M = ROBOT.cable_count
START = np.concatenate((SCENARIO.start_position, SCENARIO.start_orientation, np.zeros(6)))
HOLD = np.full(M, 20.0)
EXAMPLES = 60
COUNT_DEADLINE = 30.0  # s for the final rejection counts to reach the oracle's (a busy machine)
HUNG_AFTER = 10.0  # s without a /diagnostics report (1 Hz) = the node's executor is stuck (generous: busy machine)
INPUT_TYPES = {
    "state": PlatformState,
    "cable_states": JointState,
    "collision": CollisionEvent,
    "tension_bounds": TensionBounds,
    "wrench_cmd": WrenchStamped,
    "tension_cmd": CableTensions,
}
OUTPUT_TYPES = {**INPUT_TYPES, "controller_status": ControllerStatus, "reference": PlatformReference}


@dataclass
class NodeUnderTest:
    name: str  # node name (diagnostics status name = namespace/name)
    module: str
    namespace: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    params: dict = field(default_factory=dict)


NODES = [
    NodeUnderTest(
        "plant",
        "cdpr_sim.plant_node",
        "/fz_plant",
        ("tension_cmd",),
        ("state", "cable_states"),
        {"stop_at_end": False, "marker_decimation": 1000},
    ),
    NodeUnderTest(
        "collision_detector", "cdpr_collision.detector_node", "/fz_det", ("state", "cable_states"), ("collision",)
    ),
    NodeUnderTest(
        "tension_manager", "cdpr_collision.manager_node", "/fz_man", ("collision", "state"), ("tension_bounds",)
    ),
    NodeUnderTest(
        "controller",
        "cdpr_control.controller_node",
        "/fz_ctl",
        ("state", "tension_bounds"),
        ("wrench_cmd", "controller_status", "reference"),
    ),
    NodeUnderTest(
        "allocator",
        "cdpr_control.allocator_node",
        "/fz_alloc",
        ("state", "tension_bounds", "wrench_cmd"),
        ("tension_cmd",),
    ),
]


# ---- strategies (each draws a message and the oracle's verdict: True = well-formed) ----------
WEIRD = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e30, -1e30, 5e-324, 0.0, -0.0]
weird_float = st.one_of(st.sampled_from(WEIRD), st.floats(allow_nan=True, allow_infinity=True))
plausible = st.floats(-0.05, 0.05)


def finite(values, limit: float = MAX_WRENCH_ABS) -> bool:
    """Well-formed values: finite and within the contract's plausibility limit
    (cdpr_common.messages: a finite 1e308 is rejected like a NaN)."""
    return all(math.isfinite(v) and abs(v) <= limit for v in values)


@st.composite
def stamps(draw) -> Time:
    kind = draw(st.sampled_from(["now", "now", "now", "zero", "negative", "future", "odd", "past"]))
    now = time.time_ns()
    if kind == "zero":
        return Time()
    if kind == "negative":
        return Time(sec=draw(st.integers(-(2**31), -1)), nanosec=draw(st.integers(0, 999_999_999)))
    if kind == "odd":
        return Time(sec=draw(st.integers(0, 2**31 - 1)), nanosec=draw(st.integers(1_000_000_000, 2**32 - 1)))
    offset = {"now": 0, "future": 10**15, "past": -10 * 10**9}[kind]
    return ns_to_stamp(now + offset)


@st.composite
def float_array(draw, size_ok: int | None):
    """(values, well-formed): mostly the right size with a few bad entries."""
    size = draw(st.one_of(st.just(size_ok), st.integers(0, 12))) if size_ok is not None else 6
    base = draw(st.lists(plausible, min_size=size, max_size=size))
    if draw(st.booleans()):
        for i in draw(st.lists(st.integers(0, max(size - 1, 0)), max_size=3)) if size else []:
            base[i] = draw(weird_float)
    return base


@st.composite
def state_msgs(draw):
    x = START + np.array(draw(st.lists(plausible, min_size=12, max_size=12)))
    values = list(x)
    if draw(st.booleans()):
        for i in draw(st.lists(st.integers(0, 11), min_size=1, max_size=3)):
            values[i] = draw(weird_float)
    msg = PlatformState()
    msg.header.stamp = draw(stamps())
    msg.header.frame_id = draw(st.sampled_from(["world", "", "map"]))
    p, e, lin, ang = msg.pose.position, msg.euler_zyx, msg.twist.linear, msg.twist.angular
    p.x, p.y, p.z, e.x, e.y, e.z, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(v) for v in values)
    msg.pose.orientation.w = draw(weird_float)
    return msg, finite(values, MAX_STATE_ABS)


@st.composite
def cable_msgs(draw):
    expected = [f"cable_{i + 1}" for i in range(M)]
    names = draw(st.sampled_from(["ok", "empty", "reversed", "duplicate", "short", "wrong"]))
    name_list = {
        "ok": expected,
        "empty": [],
        "reversed": expected[::-1],
        "duplicate": ["cable_1"] * M,
        "short": expected[:-1],
        "wrong": [f"winch_{i}" for i in range(M)],
    }[names]
    offsets = (np.linalg.norm(ROBOT.exit_points - START[:3], axis=1), np.zeros(M), HOLD)  # near the truth
    arrays = []
    for offset in offsets:
        values = draw(float_array(M))
        arrays.append([v + offset[i] for i, v in enumerate(values)] if len(values) == M else values)
    msg = JointState()
    msg.header.stamp = draw(stamps())
    msg.header.frame_id = "world"
    msg.name = name_list
    msg.position, msg.velocity, msg.effort = ([float(v) for v in a] for a in arrays)
    ok_names = names in ("ok", "empty", "reversed")
    limits = (MAX_STATE_ABS, MAX_STATE_ABS, MAX_TENSION_ABS)
    return msg, ok_names and all(len(a) == M and finite(a, lim) for a, lim in zip(arrays, limits))


@st.composite
def tension_msgs(draw):
    values = [v + 20.0 for v in draw(float_array(M))]
    msg = CableTensions()
    msg.header.stamp = draw(stamps())
    msg.tension = [float(v) for v in values]
    return msg, len(values) == M and finite(values, MAX_TENSION_ABS)


@st.composite
def bounds_msgs(draw):
    lower = [v + 1.0 for v in draw(float_array(M))]
    upper = [v + 100.0 for v in draw(float_array(M))]
    if draw(st.booleans()) and len(upper) == M:
        upper[draw(st.integers(0, M - 1))] = draw(st.sampled_from([0.5, -5.0, 1.0]))  # maybe below lower
    msg = TensionBounds()
    msg.header.stamp = draw(stamps())
    msg.lower, msg.upper = [float(v) for v in lower], [float(v) for v in upper]
    msg.cable, msg.phase = draw(st.integers(0, 255)), draw(st.integers(0, 255))
    msg.schedule = draw(weird_float)
    ok = (
        len(lower) == M
        and len(upper) == M
        and finite(lower, MAX_TENSION_ABS)
        and finite(upper, MAX_TENSION_ABS)
        and all(lo <= up for lo, up in zip(lower, upper))
    )
    return msg, ok


@st.composite
def collision_msgs(draw):
    residual = draw(float_array(M))
    wrench = draw(float_array(None))
    msg = CollisionEvent()
    msg.header.stamp = draw(stamps())
    msg.in_collision = draw(st.booleans())
    msg.cable = draw(st.one_of(st.integers(0, M), st.integers(0, 255)))
    msg.kind = draw(st.one_of(st.integers(0, 3), st.integers(0, 255)))
    msg.onset, msg.end = draw(stamps()), draw(stamps())
    msg.residual = [float(v) for v in residual]
    msg.wrench_residual = [float(v) for v in wrench]
    ok = (
        msg.cable <= M
        and msg.kind <= 3
        and len(residual) == M
        and finite(residual, MAX_RESIDUAL_ABS)
        and finite(wrench)
    )
    return msg, ok


@st.composite
def wrench_msgs(draw):
    values = [v + h for v, h in zip(draw(float_array(None)), hold_wrench(ROBOT.gravity_wrench))]
    msg = wrench_stamped_to_msg(np.zeros(6), 0)
    msg.header.stamp = draw(stamps())
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = (float(v) for v in values)
    return msg, finite(values)


STRATEGIES = {
    "state": state_msgs(),
    "cable_states": cable_msgs(),
    "tension_cmd": tension_msgs(),
    "tension_bounds": bounds_msgs(),
    "collision": collision_msgs(),
    "wrench_cmd": wrench_msgs(),
}


# ---- valid background inputs -------------------------------------------------------------------
def valid_input(topic: str, stamp_ns: int):
    if topic == "state":
        return state_to_msg(START, stamp_ns)
    if topic == "cable_states":
        msg = JointState(name=[f"cable_{i + 1}" for i in range(M)])
        msg.header.stamp, msg.header.frame_id = ns_to_stamp(stamp_ns), "world"
        msg.position = [float(v) for v in np.linalg.norm(ROBOT.exit_points - START[:3], axis=1)]
        msg.velocity, msg.effort = [0.0] * M, [float(v) for v in HOLD]
        return msg
    if topic == "collision":
        msg = CollisionEvent(residual=[0.0] * M)
        msg.header.stamp = ns_to_stamp(stamp_ns)
        return msg
    if topic == "tension_bounds":
        return bounds_to_msg(ROBOT.tension_min, ROBOT.tension_max, stamp_ns, 0, 0, 0.0)
    if topic == "wrench_cmd":
        return wrench_stamped_to_msg(hold_wrench(ROBOT.gravity_wrench), stamp_ns)
    return tensions_to_msg(HOLD, stamp_ns)


def non_finite_fields(msg, path: str = "") -> list[str]:
    """Dotted paths of non-finite floats anywhere in a message."""
    bad = []
    if hasattr(msg, "get_fields_and_field_types"):
        for name in msg.get_fields_and_field_types():
            bad += non_finite_fields(getattr(msg, name), f"{path}.{name}" if path else name)
    elif isinstance(msg, float):
        if not math.isfinite(msg):
            bad.append(path)
    elif not isinstance(msg, (str, bytes)) and hasattr(msg, "__len__"):
        for i, v in enumerate(msg):
            bad += non_finite_fields(v, f"{path}[{i}]")
    return bad


def test_fuzzed_inputs_never_crash_never_leak_non_finite_and_are_all_counted():
    cmds = [node_command(n.module, {"mode": "realtime", **n.params}, ["-r", f"__ns:={n.namespace}"]) for n in NODES]
    invalid = {(n.name, t): 0 for n in NODES for t in n.inputs}
    sent = {(n.name, t): 0 for n in NODES for t in n.inputs}
    leaks: list[str] = []
    outputs_seen: dict[str, int] = {}
    diagnostics: dict[str, dict[str, str]] = {}
    fuzzing: dict[str, str] = {}  # namespace -> topic being fuzzed (no background on it)
    last_report: dict[str, float] = {}
    recent: list[str] = []  # the last fuzzed messages (for the report of a crash or hang)
    with ros_peer("fuzzer") as (node, ex), processes(*cmds) as procs:
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        pubs = {
            (n.namespace, t): node.create_publisher(INPUT_TYPES[t], f"{n.namespace}/{t}", publisher_qos())
            for n in NODES
            for t in n.inputs
        }

        def on_output(topic: str, msg) -> None:
            outputs_seen[topic] = outputs_seen.get(topic, 0) + 1
            bad = non_finite_fields(msg)
            if bad:
                cause = recent[-1][:400] if recent else "?"
                leaks.append(f"{topic}: non-finite {', '.join(bad[:4])} (last fuzzed input: {cause})")

        for n in NODES:
            for t in n.outputs:
                topic = f"{n.namespace}/{t}"
                node.create_subscription(OUTPUT_TYPES[t], topic, lambda msg, topic=topic: on_output(topic, msg), qos)

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                diagnostics[status.name] = {kv.key: kv.value for kv in status.values}
                last_report[status.name] = time.monotonic()

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)

        def background() -> None:
            now = time.time_ns()
            for (ns, topic), pub in pubs.items():
                if fuzzing.get(ns) != topic:
                    pub.publish(valid_input(topic, now))

        node.create_timer(0.02, background)
        names = {f"{n.namespace}/{n.name}" for n in NODES}
        assert spin_until(ex, lambda: names <= set(diagnostics), 30.0, procs), f"nodes up: {sorted(diagnostics)}"
        spin_until(ex, lambda: False, 0.5)

        def check_alive(what: str) -> None:
            """Alive and responsive: a /diagnostics report (1 Hz) within the last HUNG_AFTER s."""
            spin_until(
                ex,
                lambda: all(time.monotonic() - last_report[f"{n.namespace}/{n.name}"] < HUNG_AFTER for n in NODES),
                HUNG_AFTER,
            )
            for n, p in zip(NODES, procs):
                if p.poll() is not None:
                    raise AssertionError(
                        f"{n.name} died (exit {p.returncode}) while fuzzing {what}: "
                        f"{p.stderr.read().decode(errors='replace')[-2000:]}"
                    )
                silent = time.monotonic() - last_report[f"{n.namespace}/{n.name}"]
                if silent >= HUNG_AFTER:
                    raise AssertionError(
                        f"{n.name} hung while fuzzing {what}: no /diagnostics for {silent:.1f} s "
                        f"(last inputs: {recent[-3:]})"
                    )

        for n in NODES:
            pub_of = {t: pubs[(n.namespace, t)] for t in n.inputs}
            for topic in n.inputs:
                fuzzing[n.namespace] = topic

                @settings(
                    max_examples=EXAMPLES,
                    deadline=None,
                    database=None,
                    derandomize=True,
                    phases=(Phase.explicit, Phase.generate),
                    suppress_health_check=list(HealthCheck),
                )
                @given(drawn=STRATEGIES[topic])
                def fuzz_one(drawn) -> None:
                    msg, ok = drawn
                    pub_of[topic].publish(msg)  # noqa: B023 (runs in this iteration)
                    recent[:] = [*recent[-4:], f"{n.namespace}/{topic}: {msg}"]  # noqa: B023 (runs in this iteration)
                    sent[(n.name, topic)] += 1  # noqa: B023 (runs in this iteration)
                    invalid[(n.name, topic)] += 0 if ok else 1  # noqa: B023 (runs in this iteration)
                    for _ in range(3):
                        ex.spin_once(timeout_sec=0.002)

                fuzz_one()
                fuzzing.pop(n.namespace)
                spin_until(ex, lambda: False, 0.1)
                check_alive(f"{n.namespace}/{topic}")
        # the final counts: reports published after the last message, until every count is the
        # oracle's (a node on a busy machine may still be working through its queue) or a deadline
        diagnostics.clear()
        spin_until(ex, lambda: names <= set(diagnostics), 3.0, procs)

        def counted(name: str, topic: str) -> int:
            ns = next(n.namespace for n in NODES if n.name == name)
            return int(diagnostics.get(f"{ns}/{name}", {}).get(f"rejected.{topic}", 0))

        spin_until(ex, lambda: all(counted(*key) == count for key, count in invalid.items()), COUNT_DEADLINE, procs)
        check_alive("(after fuzzing)")
    problems = []
    if leaks:
        by_topic: dict[str, list[str]] = {}
        for leak in leaks:
            by_topic.setdefault(leak.split(":")[0], []).append(leak)
        problems += [
            f"{topic}: {len(items)} output messages with non-finite values, e.g. {items[0]}"
            for topic, items in by_topic.items()
        ]
    silent = [f"{n.namespace}/{t}" for n in NODES for t in n.outputs if not outputs_seen.get(f"{n.namespace}/{t}")]
    if silent:
        problems.append(f"no output at all on {silent}")
    for (name, topic), count in invalid.items():
        status = diagnostics[f"{next(n.namespace for n in NODES if n.name == name)}/{name}"]
        counted = int(status.get(f"rejected.{topic}", 0))
        assert count > 0, f"{name}/{topic}: the strategy produced no malformed message in {sent[(name, topic)]}"
        if counted != count:
            problems.append(f"{name}: rejected.{topic} = {counted}, malformed sent = {count} of {sent[(name, topic)]}")
    assert not problems, "\n".join(problems)
