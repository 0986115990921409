"""``cdpr check-plant``: check a running plant or hardware driver against the topic contract.

docs/design.md §3 (a driver replaces the plant by publishing its outputs and consuming its
inputs, nothing else) and section 9 (realtime: 100 Hz wall-clock steps, zero-order hold of the
latest command, watchdog on stale commands). The checker plays the allocator: it publishes
``tension_cmd`` (static-hold tensions for the measured pose, 50 Hz, stamped with the latest
state stamp) and observes ``state``, ``cable_states`` and ``/diagnostics``. Stop the allocator
first (another ``tension_cmd`` publisher fails the ``topics.tension_cmd`` check).

One line per check: ``PASS|FAIL|SKIP  <name>  <measured value>``; exit 0 only when no check
fails. Checks (``--skip`` takes a name or a group prefix, e.g. ``rate`` or ``rejection.nan``):

- ``topics.state``, ``topics.cable_states``: one publisher with the contract type
  (cdpr_msgs/msg/PlatformState, sensor_msgs/msg/JointState), RELIABLE or BEST_EFFORT QoS (the
  stack's realtime subscriptions of the measurements are best effort and match both).
  ``topics.tension_cmd``: the plant node subscribes cdpr_msgs/msg/CableTensions and nobody else
  publishes it. ``topics.sim/wrap``, ``topics.sim/external_wrench``: with ``--sim require``, or
  when present with ``--sim auto`` (the default). ``topics.mode``: the plant publishes no
  /clock (a lockstep plant is not a realtime driver).
- ``rate.<topic>``: arrival rate (n - 1) / (t_last - t_first) over ``--duration`` seconds AND
  the rate of the header stamps within ``--rate-tolerance`` (10 %) of ``--rate`` (100 Hz).
- ``stamps.<topic>``: header stamps strictly increasing, and the age at arrival (receive
  time on the system clock minus the stamp) in [-5 ms, ``--max-age``] for 99 % of the samples
  (``--max-age`` 50 ms = the controller's max_state_age: older states make it skip ticks).
- ``frame.<topic>``: header.frame_id == "world" for every sample.
- ``cables.names``: JointState names exactly cable_1..cable_m (m from the robot description of
  ``--scenario`` / ``--robot-description``); ``cables.sizes``: position, velocity and effort
  have m entries; ``values.finite``: every received value finite.
- ``reaction``: the plant applies a command within one plant period plus transport. Definition
  (``--reaction-trials`` trials, alternating between two static holds A and B of the measured
  pose: A = min-norm feasible hold from cdpr_model.feasibility, B = A + an internal force (a
  null-space vector of W, same wrench, largest change ``--reaction-delta`` N)): let tau_0 be
  the effort of the last cable_states received before the command is published at t_0 and C
  the command; progress(e) = (e - tau_0).(C - tau_0) / |C - tau_0|^2 (0 = unchanged, 1 =
  reached). t_0 is a random phase (seeded) within a plant period after a cable_states arrival.
  The reaction time is the arrival time of the first cable_states after t_0 with
  progress >= ``--reaction-fraction`` (0.5) minus t_0. PASS when every trial's reaction time
  <= period + ``--reaction-margin`` (10 ms + 10 ms): the command waits at most one period for
  the next plant step, which applies it and publishes the measured tensions; the margin covers
  the step's computation and both DDS transports.
- ``rejection.wrong_size``, ``rejection.nan``: a tension_cmd with m - 1 values, then one with a
  NaN (the other values C + 20 N), each followed by ``--reject-pause`` seconds without valid
  commands (shorter than the watchdog): every cable_states effort in that pause must stay
  within ``--tension-tolerance`` of the held command, and the sum of the plant's
  ``rejected.*`` diagnostics counters must increase.
- ``watchdog``: while commanded, the plant's diagnostics never report the safe hold; after the
  commands stop, the first report of it arrives between ``--watchdog-time`` - 15 ms (one
  plant step + 5 ms) and ``--watchdog-time`` + 1.5 s (a plant that reports only at 1 Hz) after
  the last command. The report is the value of key ``--watchdog-key`` (safety.state)
  containing ``--watchdog-value`` (SAFE_HOLD, case-insensitive); with an empty key, the
  status message containing it. ``watchdog.recovery``: valid commands again make a report
  without the safe hold arrive within 2 s (skip it for a driver whose safe hold latches).

Run: ``cdpr check-plant [--namespace /cdpr] [--duration 3] [--skip CHECK ...] [--timeout 10]``
(or ``python -m cdpr_bringup.tools.check_plant``). Remappings: ``--ros-args -r ...``.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np
from cdpr_model.types import orientation, position

WORLD_FRAME = "world"
STATE_TYPE = "cdpr_msgs/msg/PlatformState"
CABLES_TYPE = "sensor_msgs/msg/JointState"
COMMAND_TYPE = "cdpr_msgs/msg/CableTensions"
SIM_TOPICS = {"sim/wrap": "cdpr_msgs/msg/WrapState", "sim/external_wrench": "geometry_msgs/msg/WrenchStamped"}
COMMAND_PERIOD = 0.02  # s, the allocator's rate (50 Hz)
MAX_FUTURE_AGE = -0.005  # s, stamps ahead of the receiver's clock by more than this fail
DIAGNOSTICS_WAIT = 1.5  # s, longest wait for the next 1 Hz diagnostics report
BAD_OFFSET = 20.0  # N, added to the values of the malformed commands


# ---- pure evaluation (no rclpy) ----------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One line of the report; passed None = skipped / not applicable."""

    name: str
    passed: bool | None
    value: str

    def line(self) -> str:
        verdict = "SKIP" if self.passed is None else ("PASS" if self.passed else "FAIL")
        return f"{verdict}  {self.name:<26} {self.value}"


def rate_check(name: str, arrivals_s: Sequence[float], stamps_ns: Sequence[int], expected_hz: float,
               tolerance: float) -> Check:
    """Arrival rate and stamp rate both within expected_hz * (1 +- tolerance)."""
    if len(arrivals_s) < 3:
        return Check(name, False, f"{len(arrivals_s)} messages received")
    arrival_rate = (len(arrivals_s) - 1) / max(arrivals_s[-1] - arrivals_s[0], 1e-9)
    span = (stamps_ns[-1] - stamps_ns[0]) * 1e-9
    stamp_rate = (len(stamps_ns) - 1) / span if span > 0 else math.inf
    ok = all(abs(r - expected_hz) <= tolerance * expected_hz for r in (arrival_rate, stamp_rate))
    return Check(name, ok, f"{arrival_rate:.1f} Hz arrival, {stamp_rate:.1f} Hz stamps "
                           f"(expected {expected_hz:g} Hz +-{tolerance * 100:g}%, {len(arrivals_s)} msgs)")


def stamp_check(name: str, stamps_ns: Sequence[int], receive_ns: Sequence[int], max_age: float) -> Check:
    """Strictly increasing stamps; 99th percentile of the arrival age in [MAX_FUTURE_AGE, max_age]."""
    if len(stamps_ns) < 2:
        return Check(name, False, f"{len(stamps_ns)} messages received")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    steps = np.diff(stamps)
    backwards = int(np.count_nonzero(steps <= 0))
    ages = (np.asarray(receive_ns, dtype=np.int64) - stamps) * 1e-9
    lo, med, hi = np.percentile(ages, [1, 50, 99])
    ok = backwards == 0 and lo >= MAX_FUTURE_AGE and hi <= max_age
    order = "increasing" if backwards == 0 else f"{backwards} non-increasing"
    return Check(name, ok, f"{order}; age at arrival median {med * 1e3:.1f} ms, p1 {lo * 1e3:.1f} ms, "
                           f"p99 {hi * 1e3:.1f} ms (allowed {MAX_FUTURE_AGE * 1e3:.0f}..{max_age * 1e3:.0f} ms)")


def frame_check(name: str, frame_ids: Iterable[str], expected: str = WORLD_FRAME) -> Check:
    seen = sorted(set(frame_ids))
    if not seen:
        return Check(name, False, "no messages")
    return Check(name, seen == [expected], f"frame_id {', '.join(repr(f) for f in seen)} (expected '{expected}')")


def cable_names_check(names: Iterable[tuple[str, ...]], cable_count: int) -> Check:
    expected = tuple(f"cable_{i + 1}" for i in range(cable_count))
    bad = sorted({n for n in names if n != expected})
    if bad:
        return Check("cables.names", False, f"got {list(bad[0])} (expected cable_1..cable_{cable_count})")
    return Check("cables.names", True, f"cable_1..cable_{cable_count}")


def cable_sizes_check(sizes: Iterable[tuple[int, int, int]], cable_count: int) -> Check:
    bad = sorted({s for s in sizes if s != (cable_count,) * 3})
    if bad:
        return Check("cables.sizes", False, f"position/velocity/effort sizes {bad[0]} (expected {cable_count} each)")
    return Check("cables.sizes", True, f"position/velocity/effort {cable_count} each")


def progress_towards(effort: np.ndarray, before: np.ndarray, target: np.ndarray) -> float:
    """Fraction of the way from `before` to `target` covered by `effort` (projection)."""
    step = target - before
    return float(np.dot(effort - before, step) / max(float(np.dot(step, step)), 1e-12))


def internal_force_hold(wrench_matrix: np.ndarray, hold: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                        delta: float) -> np.ndarray:
    """hold + an internal force (null-space vector of W, largest component `delta` N, shrunk to
    stay inside [lower, upper]): another static hold with the same wrench W tau."""
    _, _, vt = np.linalg.svd(wrench_matrix)
    null = vt[-1]
    null = null * (delta / float(np.max(np.abs(null))))
    if null[int(np.argmax(np.abs(null)))] < 0:
        null = -null
    for _ in range(20):
        candidate = hold + null
        if np.all(candidate >= lower) and np.all(candidate <= upper):
            return candidate
        null *= 0.5
    return hold.copy()


def static_holds(robot: Any, state: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B): min-norm static hold of the measured pose and A plus an internal force [N]."""
    from cdpr_model.distribution import static_hold_tensions
    from cdpr_model.kinematics import straight_wrench_matrix

    w_matrix = straight_wrench_matrix(robot.exit_points, robot.anchors, position(state), orientation(state))
    a = static_hold_tensions(robot, position(state), orientation(state))
    return a, internal_force_hold(w_matrix, a, robot.tension_min, robot.tension_max, delta)


def skipped(name: str, skip: Sequence[str]) -> bool:
    """True when `name` or one of its dotted prefixes is in `skip`."""
    parts = name.split(".")
    return any(".".join(parts[:i]) in skip for i in range(1, len(parts) + 1))


# ---- ROS side ------------------------------------------------------------------------------------
@dataclass
class Samples:
    """Received messages of one topic: arrival (monotonic s), receive (system ns), message."""

    arrival: list[float] = field(default_factory=list)
    receive_ns: list[int] = field(default_factory=list)
    messages: list[Any] = field(default_factory=list)

    def clear(self) -> None:
        self.arrival.clear()
        self.receive_ns.clear()
        self.messages.clear()

    def since(self, t: float) -> list[Any]:
        return [m for a, m in zip(self.arrival, self.messages) if a > t]


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class PlantChecker:
    """Runs the checks against the plant in the graph of `node` (a cli_node)."""

    def __init__(self, node: Any, args: argparse.Namespace) -> None:
        from cdpr_model.description import load_description
        from cdpr_model.scenario import load_scenario

        self.node, self.args = node, args
        ns = args.namespace.rstrip("/")
        self.topic = {name: f"{ns}/{name}" for name in ("state", "cable_states", "tension_cmd", *SIM_TOPICS)}
        self.robot = (load_description(args.robot_description) if args.robot_description
                      else load_scenario(args.scenario).robot)
        self.m = self.robot.cable_count
        self.period = 1.0 / args.rate
        self.results: list[Check] = []
        self.samples: dict[str, Samples] = {}
        self.diagnostics: list[tuple[float, Any]] = []  # (arrival, DiagnosticStatus of the plant)
        self.plant_fqn: str | None = None
        self.command: np.ndarray | None = None
        self.commanding = False
        self.last_command_time = -math.inf
        self.publisher = None

    # ---- plumbing -------------------------------------------------------------------------
    def report(self, check: Check) -> None:
        if skipped(check.name, self.args.skip):
            check = Check(check.name, None, "skipped (--skip)")
        self.results.append(check)
        print(check.line(), flush=True)

    def wanted(self, name: str) -> bool:
        return not skipped(name, self.args.skip)

    def spin(self, seconds: float, until=None) -> bool:
        deadline = time.monotonic() + seconds
        while True:
            if until is not None and until():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return until() if until is not None else True
            self.node.executor.spin_once(timeout_sec=min(0.005, remaining))

    def latest(self, topic: str) -> Any | None:
        samples = self.samples.get(topic)
        return samples.messages[-1] if samples and samples.messages else None

    def _on_message(self, topic: str, msg: Any) -> None:
        s = self.samples[topic]
        s.arrival.append(time.monotonic())
        s.receive_ns.append(time.time_ns())
        s.messages.append(msg)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name == self.plant_fqn:
                self.diagnostics.append((time.monotonic(), status))

    # ---- commands -------------------------------------------------------------------------
    def publish(self, tensions: Sequence[float]) -> None:
        from cdpr_msgs.msg import CableTensions

        msg = CableTensions()
        state = self.latest("state")
        if state is not None:
            msg.header.stamp = state.header.stamp
        msg.header.frame_id = WORLD_FRAME
        msg.tension = [float(t) for t in tensions]
        self.publisher.publish(msg)

    def _command_tick(self) -> None:
        if self.commanding and self.command is not None:
            self.publish(self.command)
            self.last_command_time = time.monotonic()

    def set_command(self, tensions: np.ndarray) -> float:
        """Hold `tensions` from now on (published at once, then at 50 Hz); returns the send time."""
        self.command = np.asarray(tensions, dtype=float)
        self.commanding = True
        self.publish(self.command)
        self.last_command_time = time.monotonic()
        return self.last_command_time

    # ---- checks ---------------------------------------------------------------------------
    def run(self) -> list[Check]:
        if not self.check_topics():
            return self.results
        self.subscribe()
        if not self.spin(self.args.timeout, lambda: self.latest("state") is not None and self.latest("cable_states") is not None):
            self.report(Check("topics.data", False, f"no state/cable_states message within {self.args.timeout:g} s"))
            return self.results
        state = self.state_vector(self.latest("state"))
        if state is None:
            self.report(Check("values.finite", False, "non-finite state: cannot compute a static hold"))
            return self.results
        self.hold_a, self.hold_b = static_holds(self.robot, state, self.args.reaction_delta)
        self.set_command(self.hold_a)
        self.spin(self.args.settle)
        self.diagnostics.clear()  # from here on the plant is commanded
        self.check_stream()
        if self.wanted("reaction"):
            self.check_reaction()
        for kind in ("wrong_size", "nan"):
            if self.wanted(f"rejection.{kind}"):
                self.check_rejection(kind)
        if self.wanted("watchdog"):
            self.check_watchdog()
        return self.results

    def check_topics(self) -> bool:
        """Graph checks; False when the mandatory topics are missing (nothing else can run)."""
        node, args = self.node, self.args
        state_t, cables_t, cmd_t = self.topic["state"], self.topic["cable_states"], self.topic["tension_cmd"]
        required = [state_t, cables_t] + ([self.topic[k] for k in SIM_TOPICS] if args.sim == "require" else [])
        present = lambda: all(node.get_publishers_info_by_topic(t) for t in required) \
            and node.get_subscriptions_info_by_topic(cmd_t)
        self.spin(args.timeout, present)
        self.spin(0.3)  # let the endpoint lists settle
        ok = True
        for key, msgtype in (("state", STATE_TYPE), ("cable_states", CABLES_TYPE)):
            check = self.endpoint_check(f"topics.{key}", self.topic[key], msgtype)
            ok = ok and check.passed is not False
            self.report(check)
        pubs = node.get_publishers_info_by_topic(state_t)
        if pubs:
            self.plant_fqn = args.diagnostics_name or "/".join((pubs[0].node_namespace.rstrip("/"), pubs[0].node_name))
        self.report(self.command_input_check())
        for key, msgtype in SIM_TOPICS.items():
            if args.sim == "off" or (args.sim == "auto" and not node.get_publishers_info_by_topic(self.topic[key])):
                self.report(Check(f"topics.{key}", None, "not published (optional)" if args.sim == "auto" else "--sim off"))
                continue
            self.report(self.endpoint_check(f"topics.{key}", self.topic[key], msgtype))
        if self.plant_fqn is None:
            self.report(Check("topics.mode", None, "no plant found"))
            return False
        clock_nodes = {f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in node.get_publishers_info_by_topic("/clock")}
        lockstep = self.plant_fqn in clock_nodes
        self.report(Check("topics.mode", not lockstep, "plant publishes /clock (lockstep mode); run it with mode:=realtime"
                          if lockstep else "realtime (no /clock from the plant)"))
        return ok and not lockstep

    def endpoint_check(self, name: str, topic: str, msgtype: str) -> Check:
        from rclpy.qos import ReliabilityPolicy

        pubs = self.node.get_publishers_info_by_topic(topic)
        if not pubs:
            return Check(name, False, f"{topic}: no publisher within {self.args.timeout:g} s")
        who = ", ".join(f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in pubs)
        types = sorted({p.topic_type for p in pubs})
        if len(pubs) > 1:
            return Check(name, False, f"{topic}: {len(pubs)} publishers ({who}); expected one plant")
        if types != [msgtype]:
            return Check(name, False, f"{topic}: type {', '.join(types)} (expected {msgtype})")
        reliability = pubs[0].qos_profile.reliability
        if reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
            return Check(name, False, f"{topic}: {reliability.name} QoS (the stack needs RELIABLE or BEST_EFFORT)")
        return Check(name, True, f"{topic} [{msgtype}] {reliability.name} from {who}")

    def command_input_check(self) -> Check:
        topic = self.topic["tension_cmd"]
        if self.plant_fqn is None:
            return Check("topics.tension_cmd", False, f"{topic}: no plant found (no publisher of state)")
        subs = self.node.get_subscriptions_info_by_topic(topic)
        mine = self.node.get_name()
        others = [p for p in self.node.get_publishers_info_by_topic(topic) if p.node_name != mine]
        plant_subs = [s for s in subs if f"{s.node_namespace.rstrip('/')}/{s.node_name}" == self.plant_fqn]
        if not plant_subs:
            names = ", ".join(f"{s.node_namespace.rstrip('/')}/{s.node_name}" for s in subs) or "none"
            return Check("topics.tension_cmd", False, f"{topic}: not subscribed by the plant {self.plant_fqn} (subscribers: {names})")
        if plant_subs[0].topic_type != COMMAND_TYPE:
            return Check("topics.tension_cmd", False, f"{topic}: subscribed as {plant_subs[0].topic_type} (expected {COMMAND_TYPE})")
        if others:
            names = ", ".join(f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in others)
            return Check("topics.tension_cmd", False, f"{topic}: also published by {names}; stop it (the checker commands the plant)")
        return Check("topics.tension_cmd", True, f"{topic} [{COMMAND_TYPE}] subscribed by {self.plant_fqn}")

    def subscribe(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from .topic_tools import message_class

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        names = ["state", "cable_states"] + [k for k in SIM_TOPICS if self.node.get_publishers_info_by_topic(self.topic[k])
                                             and self.args.sim != "off"]
        types = {"state": STATE_TYPE, "cable_states": CABLES_TYPE, **SIM_TOPICS}
        for name in names:
            self.samples[name] = Samples()
            pubs = self.node.get_publishers_info_by_topic(self.topic[name])
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
            topic_qos = QoSProfile(history=qos.history, depth=qos.depth, durability=qos.durability,
                                   reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else qos.reliability)
            self.node.create_subscription(message_class(types[name]), self.topic[name],
                                          lambda msg, n=name: self._on_message(n, msg), topic_qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self.publisher = self.node.create_publisher(message_class(COMMAND_TYPE), self.topic["tension_cmd"], QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE))
        from rclpy.clock import Clock, ClockType

        self.node.create_timer(COMMAND_PERIOD, self._command_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.spin(0.5, lambda: self.publisher.get_subscription_count() > 0)

    @staticmethod
    def state_vector(msg: Any) -> np.ndarray | None:
        p, e, lin, ang = msg.pose.position, msg.euler_zyx, msg.twist.linear, msg.twist.angular
        x = np.array([p.x, p.y, p.z, e.x, e.y, e.z, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], dtype=float)
        return x if np.all(np.isfinite(x)) else None

    def check_stream(self) -> None:
        """Rates, stamps, frames, cable names/sizes and finiteness over --duration seconds."""
        for s in self.samples.values():
            s.clear()
        self.spin(self.args.duration)
        for name, s in self.samples.items():
            stamps = [_stamp_ns(m) for m in s.messages]
            self.report(rate_check(f"rate.{name}", s.arrival, stamps, self.args.rate, self.args.rate_tolerance))
            if name in ("state", "cable_states"):
                self.report(stamp_check(f"stamps.{name}", stamps, s.receive_ns, self.args.max_age))
                self.report(frame_check(f"frame.{name}", (m.header.frame_id for m in s.messages)))
        cables = self.samples["cable_states"].messages
        self.report(cable_names_check((tuple(m.name) for m in cables), self.m))
        self.report(cable_sizes_check(((len(m.position), len(m.velocity), len(m.effort)) for m in cables), self.m))
        bad = sum(1 for m in self.samples["state"].messages if self.state_vector(m) is None)
        bad_cables = sum(1 for m in cables if not np.all(np.isfinite(np.concatenate(
            [np.asarray(m.position, float), np.asarray(m.velocity, float), np.asarray(m.effort, float)]))))
        total = len(cables) + len(self.samples["state"].messages)
        self.report(Check("values.finite", bad + bad_cables == 0 and total > 0,
                          f"{bad} state and {bad_cables} cable_states messages with non-finite values of {total}"))

    def effort(self, msg: Any) -> np.ndarray | None:
        e = np.asarray(msg.effort, dtype=float)
        return e if e.shape == (self.m,) else None

    def check_reaction(self) -> None:
        bound = self.period + self.args.reaction_margin
        latencies: list[float] = []
        samples_used: list[int] = []
        failure = ""
        phases = np.random.default_rng(7)
        for trial in range(self.args.reaction_trials):
            target = self.hold_b if trial % 2 == 0 else self.hold_a
            self.spin(self.period * 3)  # settle on the previous command
            count = len(self.samples["cable_states"].messages)
            self.spin(2 * self.period, lambda: len(self.samples["cable_states"].messages) > count)
            self.spin(float(phases.uniform(0.0, self.period)))  # a random phase within the plant period
            before = self.effort(self.latest("cable_states"))
            if before is None:
                failure = "cable_states effort of the wrong size"
                break
            first = len(self.samples["cable_states"].messages)
            sent = self.set_command(target)
            found: dict[str, float] = {}

            def reacted() -> bool:
                s = self.samples["cable_states"]
                count = 0
                for arrival, msg in zip(s.arrival[first:], s.messages[first:]):
                    count += 1
                    e = self.effort(msg)
                    if e is not None and progress_towards(e, before, target) >= self.args.reaction_fraction:
                        found.update(latency=arrival - sent, count=count)
                        return True
                return False

            if not self.spin(max(0.5, 5 * bound), reacted):
                failure = f"trial {trial + 1}: effort did not move {self.args.reaction_fraction:g} of the way to the command within {max(0.5, 5 * bound) * 1e3:.0f} ms"
                break
            latencies.append(found["latency"])
            samples_used.append(int(found["count"]))
        if failure:
            self.report(Check("reaction", False, failure))
            return
        worst = max(latencies)
        self.report(Check("reaction", worst <= bound,
                          f"max {worst * 1e3:.1f} ms, median {float(np.median(latencies)) * 1e3:.1f} ms over "
                          f"{len(latencies)} trials (bound {bound * 1e3:.0f} ms = period + margin; reached on sample "
                          f"{max(samples_used)} after the command at worst; change {np.max(np.abs(self.hold_b - self.hold_a)):.2f} N)"))

    def rejected_total(self) -> int | None:
        if not self.diagnostics:
            return None
        _, status = self.diagnostics[-1]
        return sum(int(float(kv.value)) for kv in status.values if kv.key.startswith("rejected."))

    def check_rejection(self, kind: str) -> None:
        name = f"rejection.{kind}"
        held = self.command.copy()
        self.spin(self.period * 3)
        if not self.spin(DIAGNOSTICS_WAIT + 1.0, lambda: self.rejected_total() is not None):
            self.report(Check(name, False, f"no /diagnostics from {self.plant_fqn}"))
            return
        count_before = self.rejected_total()
        n_diag = len(self.diagnostics)
        bad = held + BAD_OFFSET
        if kind == "wrong_size":
            bad = bad[:-1]
        else:
            bad[0] = math.nan
        self.commanding = False
        self.publish(bad)
        sent = time.monotonic()
        self.spin(self.args.reject_pause)
        after = self.samples["cable_states"].since(sent)
        self.set_command(held)
        efforts = [np.asarray(m.effort, dtype=float) for m in after]
        deviations = [float(np.max(np.abs(e - held))) if e.shape == held.shape and np.all(np.isfinite(e)) else math.inf
                      for e in efforts]
        self.spin(DIAGNOSTICS_WAIT + 0.5, lambda: len(self.diagnostics) > n_diag and self.diagnostics[-1][0] > sent + 0.05
                  and (self.rejected_total() or 0) > count_before)
        count_after = self.rejected_total()
        applied_ok = bool(efforts) and max(deviations) <= self.args.tension_tolerance
        counted = count_after is not None and count_after > count_before
        what = "m - 1 values" if kind == "wrong_size" else "a NaN"
        worst = max(deviations) if deviations else math.nan
        detail = (f"command with {what}: {len(efforts)} cable_states in {self.args.reject_pause * 1e3:.0f} ms, max |effort - held| "
                  f"{worst:.3g} N (tolerance {self.args.tension_tolerance:g}); rejected.* {count_before} -> {count_after}")
        self.report(Check(name, applied_ok and counted, detail))

    def safe_hold_reported(self, status: Any) -> bool:
        wanted = self.args.watchdog_value.lower()
        if not self.args.watchdog_key:
            return wanted in status.message.lower()
        return any(kv.key == self.args.watchdog_key and wanted in kv.value.lower() for kv in status.values)

    def check_watchdog(self) -> None:
        early = [s for _, s in self.diagnostics if self.safe_hold_reported(s)]
        if early:
            self.report(Check("watchdog", False, f"safe hold reported while commanded at 50 Hz ({early[-1].message})"))
            return
        self.commanding = False
        stopped = self.last_command_time
        limit = self.args.watchdog_time + DIAGNOSTICS_WAIT
        engaged = lambda: [a for a, s in self.diagnostics if a > stopped and self.safe_hold_reported(s)]
        where = self.args.watchdog_key or "status message"
        if not self.spin(limit + 0.5, lambda: bool(engaged())):
            last = self.diagnostics[-1][1] if self.diagnostics else None
            got = "no diagnostics" if last is None else (
                f"last: level {_level(last)}, '{last.message}', "
                f"{where}={dict((kv.key, kv.value) for kv in last.values).get(self.args.watchdog_key, 'absent')}")
            self.report(Check("watchdog", False, f"no '{self.args.watchdog_value}' in {where} within {limit + 0.5:.1f} s of the "
                                                 f"last command ({got})"))
            return
        after = engaged()[0] - stopped
        early_limit = self.args.watchdog_time - self.period - 0.005  # the plant checks once per step
        ok = early_limit <= after <= limit
        self.report(Check("watchdog", ok, f"'{self.args.watchdog_value}' in {where} {after:.3f} s after the last command "
                                          f"(allowed {max(early_limit, 0):.3f}..{limit:.2f} s: watchdog {self.args.watchdog_time:g} s "
                                          f"+ <= {DIAGNOSTICS_WAIT:g} s for a 1 Hz report)"))
        if self.wanted("watchdog.recovery"):
            self.check_recovery()

    def check_recovery(self) -> None:
        """Valid commands again: the safe hold must be left (reported) within DIAGNOSTICS_WAIT + 0.5 s."""
        state = self.latest("state")
        vector = self.state_vector(state) if state is not None else None
        if vector is not None:
            self.hold_a, self.hold_b = static_holds(self.robot, vector, self.args.reaction_delta)
        resumed = self.set_command(self.hold_a)
        left = lambda: [a for a, s in self.diagnostics if a > resumed and not self.safe_hold_reported(s)]
        if not self.spin(DIAGNOSTICS_WAIT + 0.5, lambda: bool(left())):
            self.report(Check("watchdog.recovery", False, f"still '{self.args.watchdog_value}' {DIAGNOSTICS_WAIT + 0.5:.1f} s after "
                                                          "valid commands resumed (latched? skip with --skip watchdog.recovery)"))
            return
        self.report(Check("watchdog.recovery", True, f"left '{self.args.watchdog_value}' {left()[0] - resumed:.3f} s after valid "
                                                     "commands resumed"))
        self.commanding = False


def _level(status: Any) -> int:
    level = status.level
    return int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)


def cmd_check_plant(args: argparse.Namespace) -> int:
    from .topic_tools import cli_node

    try:
        with cli_node("check_plant", list(getattr(args, "ros_args", None) or [])) as node:
            results = PlantChecker(node, args).run()
    except KeyboardInterrupt:
        return 130
    failed = [r.name for r in results if r.passed is False]
    print(f"check-plant: {'FAIL (' + ', '.join(failed) + ')' if failed else 'all checks passed'}", flush=True)
    return 1 if failed or not results else 0


def add_check_plant_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("check-plant", help="check a running plant or driver against the topic contract",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default="/cdpr", help="namespace of the contract topics (default /cdpr)")
    p.add_argument("--duration", type=float, default=3.0, help="observation window for rates/stamps [s] (default 3)")
    p.add_argument("--skip", nargs="+", default=[], metavar="CHECK", help="checks or groups to skip (e.g. watchdog rate)")
    p.add_argument("--timeout", type=float, default=10.0, help="discovery / first-message timeout [s] (default 10)")
    p.add_argument("--scenario", default="reference", help="scenario whose robot description gives m and the geometry")
    p.add_argument("--robot-description", default="", help="robot description YAML (overrides --scenario's robot)")
    p.add_argument("--sim", choices=("auto", "require", "off"), default="auto", help="check the sim/* topics (auto: when present)")
    p.add_argument("--rate", type=float, default=100.0, help="expected rate of state/cable_states [Hz] (default 100)")
    p.add_argument("--rate-tolerance", type=float, default=0.10, help="relative rate tolerance (default 0.10)")
    p.add_argument("--max-age", type=float, default=0.05, help="largest p99 age of a stamp at arrival [s] (default 0.05)")
    p.add_argument("--settle", type=float, default=0.5, help="commanded time before the checks start [s] (default 0.5)")
    p.add_argument("--reaction-trials", type=int, default=6, help="command steps for the reaction check (default 6)")
    p.add_argument("--reaction-delta", type=float, default=2.0, help="largest tension change of a step [N] (default 2)")
    p.add_argument("--reaction-fraction", type=float, default=0.5, help="progress that counts as reacted (default 0.5)")
    p.add_argument("--reaction-margin", type=float, default=0.010, help="transport margin over one period [s] (default 0.01)")
    p.add_argument("--reject-pause", type=float, default=0.04, help="time without valid commands after a bad one [s] (default 0.04)")
    p.add_argument("--tension-tolerance", type=float, default=0.5, help="allowed effort change after a bad command [N] (default 0.5)")
    p.add_argument("--watchdog-time", type=float, default=0.1,
                   help="the plant's command watchdog [s] (default 0.1 = cdpr_sim plant watchdog_timeout)")
    p.add_argument("--watchdog-key", default="safety.state",
                   help="diagnostics key reporting the safety state (default safety.state; '' = status message)")
    p.add_argument("--watchdog-value", default="SAFE_HOLD", help="value (substring, any case) meaning safe hold (default SAFE_HOLD)")
    p.add_argument("--diagnostics-name", default="", help="diagnostics status name of the plant (default: the state publisher's node)")
    p.set_defaults(func=cmd_check_plant)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from .topic_tools import split_ros_args

    tool_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="cdpr")
    add_check_plant_parser(parser.add_subparsers(dest="command", metavar="COMMAND"))
    args = parser.parse_args(["check-plant", *tool_args])
    args.ros_args = ros_args
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
