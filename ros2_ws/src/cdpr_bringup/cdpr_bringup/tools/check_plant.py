"""``cdpr check-plant``: check a running plant or hardware driver against the topic contract.

docs/design.md §3 (a driver replaces the plant by publishing its outputs and consuming its
inputs, nothing else) and section 9 (realtime: 100 Hz wall-clock steps, zero-order hold of the
latest command, watchdog on stale commands). The checker plays the allocator: it publishes
``tension_cmd`` (static-hold tensions for the measured pose, 50 Hz, stamped with the latest
cable_states stamp = the plant's step) and observes ``cable_states``, ``state``, ``tracker/pose``
and ``/diagnostics``. Stop the allocator first (another ``tension_cmd`` publisher fails the
``topics.tension_cmd`` check).

Two contracts (``--pose``):

- ``plant`` (ideal sensing): the plant publishes ``state`` and ``cable_states``.
- ``estimated`` (realistic sensing, what a lab's drives give): the driver publishes only
  ``cable_states`` (``cable_i``; position = encoder length as paid out [m], velocity [m/s],
  effort = measured tension [N]) and, if the lab has one, ``tracker/pose`` (PoseStamped stamped
  at capture). ``state`` then comes from the ``state_estimator`` node; when it runs, the
  ``estimate.*`` checks judge it. Without ``state`` the checker computes the pose of the static
  hold by its own FK of cable_states (cdpr_collision.estimation, from the scenario's start pose).
- ``auto`` (default): ``estimated`` when the node publishing cable_states (the plant) does not
  publish ``state``.

Timing is judged by the plant's stamps wherever the contract is about stamps, and ages are
bounded relative to the checker's own lag (a loop-back probe the checker publishes to itself
at 100 Hz over the same window: its transport age, and the stalls of the checker's executor seen
as late probe ticks), so a loaded machine does not fail a conformant plant.

One line per check: ``PASS|FAIL|SKIP  <name>  <measured value>``; exit 0 only when no check
fails. Checks (``--skip`` takes a name or a group prefix, e.g. ``rate`` or ``rejection.nan``):

- ``topics.cable_states``, ``topics.state``: one publisher with the contract type
  (sensor_msgs/msg/JointState, cdpr_msgs/msg/PlatformState), RELIABLE or BEST_EFFORT QoS (the
  stack's realtime subscriptions of the measurements are best effort and match both); with an
  estimated pose ``topics.state`` is the estimator's (SKIP when none runs).
  ``topics.tension_cmd``: the plant node (the publisher of cable_states) subscribes
  cdpr_msgs/msg/CableTensions and nobody else publishes it. ``topics.sim/wrap``,
  ``topics.sim/external_wrench``: with ``--sim require``, or when present with ``--sim auto``
  (the default). ``topics.tracker/pose``: geometry_msgs/msg/PoseStamped, with ``--tracker
  require`` or when present (``auto``). ``topics.mode``: the plant publishes no /clock (a
  lockstep plant is not a realtime driver).
- ``rate.<topic>``: the rate of the header stamps, 1 / median(stamp step), within
  ``--rate-tolerance`` (10 %) of ``--rate`` (100 Hz; tracker/pose: ``--tracker-rate``); the
  arrival rate and the messages missing from the stamp grid are reported, not judged.
- ``stamps.<topic>`` (state, cable_states, tracker/pose): header stamps strictly increasing,
  and the age at arrival (receive time on the system clock minus the stamp, less the time the
  checker itself was stalled after that stamp: from the stamp to the checker's next probe tick
  minus one probe period) in [-5 ms, ``--max-age`` + the checker's own probe lag p99] for 99 %
  of the samples (``--max-age`` 50 ms
  = the controller's max_state_age: older states make it skip ticks; tracker/pose:
  ``--tracker-max-age``, 50 ms).
- ``frame.<topic>``: header.frame_id == "world" for every sample.
- ``cables.names``: JointState names exactly cable_1..cable_m (m from the robot description of
  ``--scenario`` / ``--robot-description``); ``cables.sizes``: position, velocity and effort
  have m entries; ``values.finite``: every received value finite.
- ``estimate.stamps`` (estimated pose, estimator running): every state stamp is a cable_states
  stamp (the estimator publishes the state of t_k from cable_states@t_k). ``estimate.error``
  (also needs ``sim/state``, the simulated plant's truth; SKIP for a driver): position and
  orientation RMS of state against sim/state joined by stamp <= ``--estimate-position-rms``
  (0.5 mm) and ``--estimate-orientation-rms`` (0.05 deg).
- ``reaction``: the plant applies a command within one plant period plus transport. Definition
  (``--reaction-trials`` trials, alternating between two static holds A and B of the measured
  pose: A = min-norm feasible hold from cdpr_model.feasibility, B = A + an internal force (a
  null-space vector of W, same wrench, largest change ``--reaction-delta`` N)): let tau_0 be
  the mean effort of the last 5 cable_states received before the command is published at t_0
  (system clock; the previous command settled) and C the command;
  progress(e) = (e - tau_0).(C - tau_0) / |C - tau_0|^2 (0 = unchanged, 1 = reached). t_0 is a
  random phase (seeded) within a plant period after a cable_states arrival. The reaction time is
  the STAMP of the first cable_states with progress
  >= ``--reaction-fraction`` (0.5) minus t_0 (its arrival at the checker is reported, not
  judged). PASS when in every trial the reaction time <= period + ``--reaction-margin`` (10 ms
  + 10 ms) OR the reacting sample is the first or second cable_states stamped after t_0: the
  command waits at most one period for the next plant step, which applies it and stamps the
  measured tensions (counting steps keeps a plant whose timer a loaded machine delays, which
  the rate and stamp checks judge, from failing this check as well).
- ``rejection.wrong_size``, ``rejection.nan``: a tension_cmd with m - 1 values, then one with a
  NaN (the other values C + 20 N), each followed by ``--reject-pause`` seconds without valid
  commands (shorter than the watchdog): every cable_states effort stamped in that pause (and
  before the watchdog could engage) must stay within ``--tension-tolerance`` + 4 x the effort
  noise of the measured hold (mean and per-cable std of the 20 cable_states before the bad
  command: a realistic tension measurement reads the held command with friction, bias and
  noise), and the sum of the plant's ``rejected.*`` diagnostics counters must increase.
- ``watchdog``: while commanded, the plant's diagnostics never report the safe hold (unless the
  checker's own commands paused longer than the watchdog, reported as a note); after the
  commands stop, the first report of it arrives between ``--watchdog-time`` - 15 ms (one
  plant step + 5 ms) and ``--watchdog-time`` + 1.5 s (a plant that reports only at 1 Hz) after
  the last command. The report is the value of key ``--watchdog-key`` (safety.state)
  containing ``--watchdog-value`` (SAFE_HOLD, case-insensitive); with an empty key, the
  status message containing it. ``watchdog.recovery``: valid commands again make a report
  without the safe hold arrive within 2 s (skip it for a driver whose safe hold latches).

Run: ``cdpr check-plant [--namespace /cdpr] [--duration 3] [--pose auto|plant|estimated]
[--tracker auto|require|off] [--skip CHECK ...] [--timeout 10]`` (or ``python -m
cdpr_bringup.tools.check_plant``). Remappings: ``--ros-args -r ...``. A realistic-sensing sim
plant with its estimator, for example::

    ros2 run cdpr_sim plant --ros-args -p mode:=realtime -p sensing:=realistic_tracker -p stop_at_end:=false
    ros2 run cdpr_collision state_estimator --ros-args -p mode:=realtime -p tracker:=true
    cdpr check-plant --pose estimated --tracker require
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time

from cdpr_model.types import orientation, position

WORLD_FRAME = "world"
STATE_TYPE = "cdpr_msgs/msg/PlatformState"
CABLES_TYPE = "sensor_msgs/msg/JointState"
COMMAND_TYPE = "cdpr_msgs/msg/CableTensions"
TRACKER_TYPE = "geometry_msgs/msg/PoseStamped"
PROBE_TYPE = "std_msgs/msg/Header"
SIM_TOPICS = {"sim/wrap": "cdpr_msgs/msg/WrapState", "sim/external_wrench": "geometry_msgs/msg/WrenchStamped"}
TRUTH_TOPIC = "sim/state"  # the simulated plant's truth when the pose is estimated (not part of a driver)
PROBE_PERIOD = 0.01  # s, the checker's own loop-back lag probe
COMMAND_PERIOD = 0.02  # s, the allocator's rate (50 Hz)
MAX_FUTURE_AGE = -0.005  # s, stamps ahead of the receiver's clock by more than this fail
DIAGNOSTICS_WAIT = 1.5  # s, longest wait for the next 1 Hz diagnostics report
REPORT_SLACK = 0.5  # s, added to a wait for a diagnostics report (its transport and the checker's spin)
BAD_OFFSET = 20.0  # N, added to the values of the malformed commands
BEFORE_SAMPLES = 5  # reaction: cable_states averaged for tau_0 (after the previous command settled)
REACTION_SAMPLES = 2  # a command reached by the 2nd plant step stamped after it was applied within one period
HOLD_SAMPLES = 20  # cable_states averaged for the measured effort of a held command
NOISE_SIGMAS = 4.0  # rejection: allowed effort deviation = --tension-tolerance + this x the effort noise

UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw: an endpoint whose node is not (yet) in the graph


# ---- pure evaluation (no rclpy) ----------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One line of the report; passed None = skipped / not applicable. A verdict computed with numpy
    (a numpy bool) is stored as a Python bool, so that `passed is False` / `is True` hold for it."""

    name: str
    passed: bool | None
    value: str

    def __post_init__(self) -> None:
        if self.passed is not None:
            object.__setattr__(self, "passed", bool(self.passed))

    def line(self) -> str:
        verdict = "SKIP" if self.passed is None else ("PASS" if self.passed else "FAIL")
        return f"{verdict}  {self.name:<26} {self.value}"


def rate_check(
    name: str, arrivals_s: Sequence[float], stamps_ns: Sequence[int], expected_hz: float, tolerance: float
) -> Check:
    """The publisher's rate from the header stamps, 1 / median(stamp step), within expected_hz *
    (1 +- tolerance). The contract is about stamps: the arrival times are reported (they carry the
    checker's own scheduling on a loaded machine) but not judged; messages the checker lost shift
    neither the median step nor the verdict (their count is reported)."""
    if len(stamps_ns) < 3:
        return Check(name, False, f"{len(stamps_ns)} messages received")
    steps = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    positive = steps[steps > 0]
    stamp_rate = 1e9 / float(np.median(positive)) if positive.size else math.inf
    span = (stamps_ns[-1] - stamps_ns[0]) * 1e-9
    expected_count = int(round(span * stamp_rate)) + 1 if math.isfinite(stamp_rate) else len(stamps_ns)
    missing = max(expected_count - len(stamps_ns), 0)
    arrival_rate = (len(arrivals_s) - 1) / max(arrivals_s[-1] - arrivals_s[0], 1e-9) if len(arrivals_s) > 1 else 0.0
    ok = abs(stamp_rate - expected_hz) <= tolerance * expected_hz
    return Check(
        name,
        ok,
        f"{stamp_rate:.1f} Hz by stamps (expected {expected_hz:g} Hz +-{tolerance * 100:g}%; "
        f"{len(stamps_ns)} msgs, {missing} missing from the stamp grid; arrival {arrival_rate:.1f} Hz, not judged)",
    )


def checker_delays(stamps_ns: Sequence[int], ticks_ns: Sequence[int], period: float) -> np.ndarray:
    """Per stamp, how long the checker itself could not take a message stamped then [s]: the time
    from the stamp to the checker's first probe tick at or after it (system clock, ns; the probe
    timer runs in the checker's executor, so a stalled checker ticks late), minus one probe
    period; 0 when no tick follows (the end of the window)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    ticks = np.sort(np.asarray(ticks_ns, dtype=np.int64))
    if ticks.size == 0 or stamps.size == 0:
        return np.zeros(stamps.size)
    idx = np.searchsorted(ticks, stamps)
    after = np.where(idx < ticks.size, ticks[np.minimum(idx, ticks.size - 1)], stamps)
    return np.maximum((after - stamps) * 1e-9 - period, 0.0)


def stamp_check(
    name: str,
    stamps_ns: Sequence[int],
    receive_ns: Sequence[int],
    max_age: float,
    own_lag: float = 0.0,
    own_delays: Sequence[float] | None = None,
) -> Check:
    """Strictly increasing stamps; 99th percentile of the arrival age in [MAX_FUTURE_AGE, max_age +
    own_lag], where the age of each sample is first reduced by `own_delays` [s] (the time the checker
    itself was stalled after its stamp, see checker_delays) and own_lag [s] is the p99 transport age
    of the checker's loop-back probe over the same window: the parts of an age that are the
    checker's, not the plant's."""
    if len(stamps_ns) < 2:
        return Check(name, False, f"{len(stamps_ns)} messages received")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    steps = np.diff(stamps)
    backwards = int(np.count_nonzero(steps <= 0))
    raw = (np.asarray(receive_ns, dtype=np.int64) - stamps) * 1e-9
    # a stall only explains an age it precedes: never below 0, and future stamps (raw < 0) stay the plant's
    stall = np.minimum(np.asarray(own_delays, dtype=float), np.maximum(raw, 0.0)) if own_delays is not None else 0.0
    ages = raw - stall
    lo = float(np.percentile(raw, 1))
    med, hi = np.percentile(ages, [50, 99])
    allowed = max_age + max(own_lag, 0.0)
    ok = backwards == 0 and lo >= MAX_FUTURE_AGE and hi <= allowed
    order = "increasing" if backwards == 0 else f"{backwards} non-increasing"
    stalls = (
        f", raw p99 {float(np.percentile(raw, 99)) * 1e3:.1f} ms before removing the checker's own stalls"
        if own_delays is not None
        else ""
    )
    return Check(
        name,
        ok,
        f"{order}; age at arrival median {med * 1e3:.1f} ms, p1 {lo * 1e3:.1f} ms, "
        f"p99 {hi * 1e3:.1f} ms (allowed {MAX_FUTURE_AGE * 1e3:.0f}..{allowed * 1e3:.0f} ms = "
        f"{max_age * 1e3:.0f} + checker probe lag p99 {max(own_lag, 0.0) * 1e3:.1f}{stalls})",
    )


def estimate_stamp_check(state_stamps_ns: Sequence[int], cable_stamps_ns: Sequence[int]) -> Check:
    """The estimator publishes the state of t_k from cable_states@t_k: every state stamp within the
    span of the received cable stamps must be one of them."""
    cables = set(int(s) for s in cable_stamps_ns)
    if not cables or not state_stamps_ns:
        return Check("estimate.stamps", False, f"{len(state_stamps_ns)} state, {len(cables)} cable_states messages")
    lo, hi = min(cables), max(cables)
    inside = [int(s) for s in state_stamps_ns if lo <= s <= hi]
    foreign = [s for s in inside if s not in cables]
    return Check(
        "estimate.stamps",
        bool(inside) and not foreign,
        f"{len(inside) - len(foreign)} of {len(inside)} state stamps are cable_states stamps"
        + (f" (first foreign {foreign[0]} ns)" if foreign else ""),
    )


def estimate_error_check(
    estimated: dict[int, np.ndarray], truth: dict[int, np.ndarray], position_rms: float, orientation_rms: float
) -> Check:
    """RMS of the estimated pose against the plant's truth (sim/state) joined by stamp: the
    Euclidean position error [m] and the orientation error (ZYX angles, wrapped) [rad], each RMS
    over the samples, against the bounds."""
    common = sorted(set(estimated) & set(truth))
    if not common:
        return Check(
            "estimate.error", False, f"no state stamp matches a sim/state stamp ({len(estimated)} vs {len(truth)})"
        )
    est = np.array([estimated[k][:6] for k in common])
    ref = np.array([truth[k][:6] for k in common])
    dp = np.linalg.norm(est[:, :3] - ref[:, :3], axis=1)
    dtheta = np.linalg.norm(np.angle(np.exp(1j * (est[:, 3:] - ref[:, 3:]))), axis=1)
    rms_p, rms_o = float(np.sqrt(np.mean(dp**2))), float(np.sqrt(np.mean(dtheta**2)))
    ok = rms_p <= position_rms and rms_o <= orientation_rms
    return Check(
        "estimate.error",
        ok,
        f"vs sim/state over {len(common)} stamps: position RMS {rms_p * 1e3:.3f} mm "
        f"(max {float(dp.max()) * 1e3:.3f}), orientation RMS {math.degrees(rms_o):.4f} deg "
        f"(bounds {position_rms * 1e3:g} mm, {math.degrees(orientation_rms):g} deg)",
    )


def fk_pose(robot: Any, lengths: np.ndarray, tensions: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """The checker's own pose [p, theta] (6,) from a cable_states sample (encoder lengths L0 [m],
    measured tensions [N]) when no state is published: stretch compensation and the estimator's
    Levenberg-Marquardt FK (cdpr_collision.estimation), from `initial` (6,)."""
    from cdpr_collision.estimation import forward_kinematics
    from cdpr_model.cables import compensate_stretch

    geometric, _ = compensate_stretch(lengths, np.zeros_like(lengths), tensions, robot.cable_stiffness_ea)
    pose, _, _, _ = forward_kinematics(robot, geometric, initial, max_iterations=50)
    return pose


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


def reaction_check(
    latencies_s: Sequence[float],
    samples_used: Sequence[int],
    arrivals_s: Sequence[float],
    bound_s: float,
    change: float,
) -> Check:
    """The reaction verdict over the trials: trial k passes when its reaction time latencies_s[k] (stamp
    of the reacting cable_states - send time [s]) <= bound_s (period + margin) or the reacting sample
    was at most the REACTION_SAMPLES-th stamped after the command (samples_used[k]); arrivals_s
    (arrival at the checker - send time [s]) and change (largest tension step [N]) are reported."""
    if not latencies_s:
        return Check("reaction", False, "no trials")
    late = [
        f"trial {k + 1} {lat * 1e3:.1f} ms on sample {used}"
        for k, (lat, used) in enumerate(zip(latencies_s, samples_used))
        if lat > bound_s and used > REACTION_SAMPLES
    ]
    return Check(
        "reaction",
        not late,
        (f"late: {', '.join(late)}; " if late else "")
        + f"max {max(latencies_s) * 1e3:.1f} ms, median {float(np.median(latencies_s)) * 1e3:.1f} ms over "
        f"{len(latencies_s)} trials, stamp of the reacting cable_states - send time (bound {bound_s * 1e3:.0f} ms "
        f"= period + margin, or reached by sample {REACTION_SAMPLES} stamped after the command; reached on "
        f"sample {max(samples_used)} at worst; "
        f"arrival at the checker max {max(arrivals_s) * 1e3:.1f} ms, not judged; change {change:.2f} N)",
    )


def watchdog_window(watchdog_time: float, period: float) -> tuple[float, float]:
    """(earliest, latest) delay [s] after the last command at which the first safe-hold report may
    arrive: from watchdog_time - one plant period (the plant checks once per step) - 5 ms to
    watchdog_time + DIAGNOSTICS_WAIT (a plant that reports at 1 Hz); watchdog_time, period [s]."""
    return watchdog_time - period - 0.005, watchdog_time + DIAGNOSTICS_WAIT


def watchdog_delay_check(after_s: float, watchdog_time: float, period: float, where: str, value: str) -> Check:
    """The watchdog verdict: the first safe-hold report arrived after_s [s] after the last command,
    within watchdog_window(watchdog_time, period)."""
    early_limit, limit = watchdog_window(watchdog_time, period)
    return Check(
        "watchdog",
        early_limit <= after_s <= limit,
        f"'{value}' in {where} {after_s:.3f} s after the last command "
        f"(allowed {max(early_limit, 0):.3f}..{limit:.2f} s: watchdog {watchdog_time:g} s "
        f"+ <= {DIAGNOSTICS_WAIT:g} s for a 1 Hz report)",
    )


def progress_towards(effort: np.ndarray, before: np.ndarray, target: np.ndarray) -> float:
    """Fraction of the way from `before` to `target` covered by `effort` (projection)."""
    step = target - before
    return float(np.dot(effort - before, step) / max(float(np.dot(step, step)), 1e-12))


def internal_force_hold(
    wrench_matrix: np.ndarray, hold: np.ndarray, lower: np.ndarray, upper: np.ndarray, delta: float
) -> np.ndarray:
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


def failed_checks(results: Iterable[Check]) -> list[str]:
    """Names of the failed checks (passed False; None = skipped)."""
    return [r.name for r in results if r.passed is False]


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
    return _stamp_ns_of(msg.header)


def _stamp_ns_of(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class PlantChecker:
    """Runs the checks against the plant in the graph of `node` (a cli_node)."""

    def __init__(self, node: Any, args: argparse.Namespace) -> None:
        from cdpr_model.description import load_description
        from cdpr_model.scenario import load_scenario

        self.node, self.args = node, args
        ns = args.namespace.rstrip("/")
        self.topic = {
            name: f"{ns}/{name}"
            for name in ("state", "cable_states", "tension_cmd", "tracker/pose", TRUTH_TOPIC, *SIM_TOPICS)
        }
        self.robot = (
            load_description(args.robot_description) if args.robot_description else load_scenario(args.scenario).robot
        )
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
        self.estimated = args.pose == "estimated"  # decided in check_topics for --pose auto
        self.command_times: list[float] = []  # monotonic send times of the valid commands
        self.probe_lag: list[float] = []  # s, the checker's own loop-back probe ages
        self.probe_ticks: list[int] = []  # system ns of the probe timer's ticks (the checker's executor ran)
        self.probe_publisher = None
        self.fk_initial: np.ndarray | None = None  # the checker's own FK pose (no state published)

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
        cables = self.latest("cable_states")  # the plant's step stamp (state, if any, carries the same)
        if cables is not None:
            msg.header.stamp = cables.header.stamp
        msg.header.frame_id = WORLD_FRAME
        msg.tension = [float(t) for t in tensions]
        self.publisher.publish(msg)

    def _command_tick(self) -> None:
        if self.commanding and self.command is not None:
            self.publish(self.command)
            self.last_command_time = time.monotonic()
            self.command_times.append(self.last_command_time)

    def set_command(self, tensions: np.ndarray) -> float:
        """Hold `tensions` from now on (published at once, then at 50 Hz); returns the send time."""
        self.command = np.asarray(tensions, dtype=float)
        self.commanding = True
        self.publish(self.command)
        self.last_command_time = time.monotonic()
        self.command_times.append(self.last_command_time)
        return self.last_command_time

    def longest_command_gap(self, since: float) -> float:
        """Longest interval [s] between the checker's valid commands after `since` (monotonic),
        up to now: how long the checker itself left the plant uncommanded."""
        times = [t for t in self.command_times if t > since] + [time.monotonic()]
        return float(np.max(np.diff(times))) if len(times) > 1 else 0.0

    def _probe_tick(self) -> None:
        from std_msgs.msg import Header

        now = time.time_ns()
        self.probe_ticks.append(now)
        self.probe_publisher.publish(Header(stamp=Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000)))

    def _on_probe(self, msg: Any) -> None:
        self.probe_lag.append((time.time_ns() - _stamp_ns_of(msg)) * 1e-9)

    def own_lag(self) -> float:
        """p99 [s] of the checker's loop-back probe ages since the last clear (0 without samples)."""
        return float(np.percentile(self.probe_lag, 99)) if self.probe_lag else 0.0

    # ---- checks ---------------------------------------------------------------------------
    def run(self) -> list[Check]:
        if not self.check_topics():
            return self.results
        self.subscribe()
        needed = ["cable_states"] + (["state"] if "state" in self.samples else [])  # the estimator's too, when it runs
        if not self.spin(self.args.timeout, lambda: all(self.latest(n) is not None for n in needed)):
            self.report(Check("topics.data", False, f"no {'/'.join(needed)} message within {self.args.timeout:g} s"))
            return self.results
        state = self.hold_state()
        if state is None:
            self.report(Check("values.finite", False, "non-finite state or cable_states: cannot compute a static hold"))
            return self.results
        self.hold_a, self.hold_b = static_holds(self.robot, state, self.args.reaction_delta)
        self.set_command(self.hold_a)
        self.spin(self.args.settle)
        self.diagnostics.clear()  # from here on the plant is commanded
        self.commanded_since = time.monotonic()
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
        required = (
            [cables_t]
            + ([state_t] if args.pose == "plant" else [])
            + ([self.topic[k] for k in SIM_TOPICS] if args.sim == "require" else [])
            + ([self.topic["tracker/pose"]] if args.tracker == "require" else [])
        )

        def named(topic: str) -> bool:
            """Publishers of `topic` discovered, with their nodes' names: the name arrives separately
            (rmw's discovery info), and the plant's /diagnostics and the state's source are told by it."""
            publishers = node.get_publishers_info_by_topic(topic)
            return bool(publishers) and all(p.node_name != UNKNOWN_NODE for p in publishers)

        self.spin(args.timeout, lambda: all(map(named, required)) and bool(node.get_subscriptions_info_by_topic(cmd_t)))
        if args.pose == "auto":  # a plant's endpoints may be discovered one by one: give state its chance
            # (5 s: a state estimator started beside the plant was missed after 2 s on a busy machine)
            self.spin(min(5.0, args.timeout), lambda: named(state_t))
        self.spin(0.3)  # let the endpoint lists settle
        cable_pubs = node.get_publishers_info_by_topic(cables_t)
        if cable_pubs:
            self.plant_fqn = args.diagnostics_name or "/".join(
                (cable_pubs[0].node_namespace.rstrip("/"), cable_pubs[0].node_name)
            )
        state_pubs = {
            f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in node.get_publishers_info_by_topic(state_t)
        }
        if args.pose == "auto":  # the pose is estimated when the plant (cable_states' publisher) does not publish state
            self.estimated = self.plant_fqn is not None and self.plant_fqn not in state_pubs
        ok = True
        check = self.endpoint_check("topics.cable_states", cables_t, CABLES_TYPE)
        ok = check.passed is not False
        self.report(check)
        if not self.estimated:
            check = self.endpoint_check("topics.state", state_t, STATE_TYPE)
            ok = ok and check.passed is not False
            self.report(check)
        elif state_pubs:
            check = self.endpoint_check("topics.state", state_t, STATE_TYPE)
            self.report(Check(check.name, check.passed, f"{check.value} (estimated pose: a state estimator)"))
        else:
            self.report(Check("topics.state", None, "estimated pose, no state estimator running (estimate.* skipped)"))
        self.report(self.command_input_check())
        for key, msgtype in SIM_TOPICS.items():
            if args.sim == "off" or (args.sim == "auto" and not node.get_publishers_info_by_topic(self.topic[key])):
                self.report(
                    Check(f"topics.{key}", None, "not published (optional)" if args.sim == "auto" else "--sim off")
                )
                continue
            self.report(self.endpoint_check(f"topics.{key}", self.topic[key], msgtype))
        tracker_t = self.topic["tracker/pose"]
        if args.tracker == "off" or (args.tracker == "auto" and not node.get_publishers_info_by_topic(tracker_t)):
            self.report(
                Check(
                    "topics.tracker/pose",
                    None,
                    "not published (optional)" if args.tracker == "auto" else "--tracker off",
                )
            )
        else:
            self.report(self.endpoint_check("topics.tracker/pose", tracker_t, TRACKER_TYPE))
        if self.plant_fqn is None:
            self.report(Check("topics.mode", None, "no plant found"))
            return False
        clock_nodes = {
            f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in node.get_publishers_info_by_topic("/clock")
        }
        lockstep = self.plant_fqn in clock_nodes
        self.report(
            Check(
                "topics.mode",
                not lockstep,
                "plant publishes /clock (lockstep mode); run it with mode:=realtime"
                if lockstep
                else f"realtime (no /clock from the plant); pose {'estimated' if self.estimated else 'from the plant'}",
            )
        )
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
            return Check("topics.tension_cmd", False, f"{topic}: no plant found (no publisher of cable_states)")
        subs = self.node.get_subscriptions_info_by_topic(topic)
        mine = self.node.get_name()
        others = [p for p in self.node.get_publishers_info_by_topic(topic) if p.node_name != mine]
        plant_subs = [s for s in subs if f"{s.node_namespace.rstrip('/')}/{s.node_name}" == self.plant_fqn]
        if not plant_subs:
            names = ", ".join(f"{s.node_namespace.rstrip('/')}/{s.node_name}" for s in subs) or "none"
            return Check(
                "topics.tension_cmd",
                False,
                f"{topic}: not subscribed by the plant {self.plant_fqn} (subscribers: {names})",
            )
        if plant_subs[0].topic_type != COMMAND_TYPE:
            return Check(
                "topics.tension_cmd",
                False,
                f"{topic}: subscribed as {plant_subs[0].topic_type} (expected {COMMAND_TYPE})",
            )
        if others:
            names = ", ".join(f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in others)
            return Check(
                "topics.tension_cmd",
                False,
                f"{topic}: also published by {names}; stop it (the checker commands the plant)",
            )
        return Check("topics.tension_cmd", True, f"{topic} [{COMMAND_TYPE}] subscribed by {self.plant_fqn}")

    def subscribe(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from cdpr_common.node import subscriber_qos

        from .topic_tools import message_class

        qos = subscriber_qos("realtime")  # reliable, volatile, keep-last 1000

        def published(k: str) -> bool:
            return bool(self.node.get_publishers_info_by_topic(self.topic[k]))

        names = (
            ["cable_states"]
            + [k for k in ("state",) if published(k)]
            + [k for k in SIM_TOPICS if published(k) and self.args.sim != "off"]
            + [k for k in ("tracker/pose",) if published(k) and self.args.tracker != "off"]
            + [k for k in (TRUTH_TOPIC,) if self.estimated and published(k) and self.args.sim != "off"]
        )
        types = {
            "state": STATE_TYPE,
            "cable_states": CABLES_TYPE,
            "tracker/pose": TRACKER_TYPE,
            TRUTH_TOPIC: STATE_TYPE,
            **SIM_TOPICS,
        }
        for name in names:
            self.samples[name] = Samples()
            pubs = self.node.get_publishers_info_by_topic(self.topic[name])
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
            topic_qos = QoSProfile(
                history=qos.history,
                depth=qos.depth,
                durability=qos.durability,
                reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else qos.reliability,
            )
            self.node.create_subscription(
                message_class(types[name]), self.topic[name], lambda msg, n=name: self._on_message(n, msg), topic_qos
            )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self.publisher = self.node.create_publisher(
            message_class(COMMAND_TYPE),
            self.topic["tension_cmd"],
            QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=10,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.VOLATILE,
            ),
        )
        from rclpy.clock import Clock, ClockType

        self.node.create_timer(COMMAND_PERIOD, self._command_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        probe_topic = f"{self.args.namespace.rstrip('/')}/_check_plant_probe_{self.node.get_name()}"
        self.probe_publisher = self.node.create_publisher(message_class(PROBE_TYPE), probe_topic, qos)
        self.node.create_subscription(message_class(PROBE_TYPE), probe_topic, self._on_probe, qos)
        self.node.create_timer(PROBE_PERIOD, self._probe_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.spin(0.5, lambda: self.publisher.get_subscription_count() > 0)

    def hold_state(self) -> np.ndarray | None:
        """State (12,) whose static hold the checker commands: the latest `state` (the plant's, or
        the estimator's), else the checker's own FK of the latest cable_states (twist zero)."""
        state = self.latest("state")
        if state is not None:
            return self.state_vector(state)
        cables = self.latest("cable_states")
        lengths, tensions = np.asarray(cables.position, float), np.asarray(cables.effort, float)
        if lengths.shape != (self.m,) or tensions.shape != (self.m,) or not np.all(np.isfinite(lengths + tensions)):
            return None
        if self.fk_initial is None:
            from cdpr_model.scenario import load_scenario

            scenario = load_scenario(self.args.scenario)
            self.fk_initial = np.concatenate((scenario.start_position, scenario.start_orientation))
        self.fk_initial = fk_pose(self.robot, lengths, tensions, self.fk_initial)
        return np.concatenate((self.fk_initial, np.zeros(6)))

    @staticmethod
    def state_vector(msg: Any) -> np.ndarray | None:
        p, e, lin, ang = msg.pose.position, msg.euler_zyx, msg.twist.linear, msg.twist.angular
        x = np.array([p.x, p.y, p.z, e.x, e.y, e.z, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], dtype=float)
        return x if np.all(np.isfinite(x)) else None

    def check_stream(self) -> None:
        """Rates, stamps, frames, cable names/sizes, finiteness and (estimated pose) the estimate
        over --duration seconds; ages are judged against the checker's own probe lag of the window."""
        for s in self.samples.values():
            s.clear()
        self.probe_lag.clear()
        self.probe_ticks.clear()
        self.spin(self.args.duration)
        lag = self.own_lag()
        for name, s in self.samples.items():
            stamps = [_stamp_ns(m) for m in s.messages]
            tracker = name == "tracker/pose"
            self.report(
                rate_check(
                    f"rate.{name}",
                    s.arrival,
                    stamps,
                    self.args.tracker_rate if tracker else self.args.rate,
                    self.args.rate_tolerance,
                )
            )
            if name in ("state", "cable_states", "tracker/pose"):
                max_age = self.args.tracker_max_age if tracker else self.args.max_age
                delays = checker_delays(stamps, self.probe_ticks, PROBE_PERIOD)
                self.report(stamp_check(f"stamps.{name}", stamps, s.receive_ns, max_age, lag, delays))
                self.report(frame_check(f"frame.{name}", (m.header.frame_id for m in s.messages)))
        cables = self.samples["cable_states"].messages
        self.report(cable_names_check((tuple(m.name) for m in cables), self.m))
        self.report(cable_sizes_check(((len(m.position), len(m.velocity), len(m.effort)) for m in cables), self.m))
        states = self.samples["state"].messages if "state" in self.samples else []
        bad = sum(1 for m in states if self.state_vector(m) is None)
        bad_cables = sum(
            1
            for m in cables
            if not np.all(
                np.isfinite(
                    np.concatenate(
                        [np.asarray(m.position, float), np.asarray(m.velocity, float), np.asarray(m.effort, float)]
                    )
                )
            )
        )
        total = len(cables) + len(states)
        self.report(
            Check(
                "values.finite",
                bad + bad_cables == 0 and total > 0,
                f"{bad} state and {bad_cables} cable_states messages with non-finite values of {total}",
            )
        )
        if self.estimated:
            self.check_estimate(states, cables)

    def check_estimate(self, states: list[Any], cables: list[Any]) -> None:
        """estimate.stamps (state of t_k from cable_states@t_k) and estimate.error (vs sim/state)."""
        if not states:
            for name in ("estimate.stamps", "estimate.error"):
                self.report(Check(name, None, "no state estimator running"))
            return
        self.report(estimate_stamp_check([_stamp_ns(m) for m in states], [_stamp_ns(m) for m in cables]))
        truth = self.samples.get(TRUTH_TOPIC)
        if truth is None or not truth.messages:
            self.report(Check("estimate.error", None, f"no {TRUTH_TOPIC} (a driver has no truth to compare with)"))
            return

        def as_dict(msgs: list[Any]) -> dict[int, Any]:
            return {_stamp_ns(m): v for m in msgs if (v := self.state_vector(m)) is not None}

        self.report(
            estimate_error_check(
                as_dict(states),
                as_dict(truth.messages),
                self.args.estimate_position_rms,
                math.radians(self.args.estimate_orientation_rms),
            )
        )

    def effort(self, msg: Any) -> np.ndarray | None:
        e = np.asarray(msg.effort, dtype=float)
        return e if e.shape == (self.m,) else None

    def check_reaction(self) -> None:
        bound = self.period + self.args.reaction_margin
        latencies: list[float] = []
        samples_used: list[int] = []
        arrivals: list[float] = []
        failure = ""
        phases = np.random.default_rng(7)
        for trial in range(self.args.reaction_trials):
            target = self.hold_b if trial % 2 == 0 else self.hold_a
            # settle on the previous command: BEFORE_SAMPLES new samples, averaged (a realistic tension
            # reading is noisy: one sample as tau_0 would shift every progress value of the trial)
            count = len(self.samples["cable_states"].messages) + BEFORE_SAMPLES
            self.spin(1.0, lambda count=count: len(self.samples["cable_states"].messages) >= count)
            self.spin(float(phases.uniform(0.0, self.period)))  # a random phase within the plant period
            recent = [self.effort(m) for m in self.samples["cable_states"].messages[-BEFORE_SAMPLES:]]
            before = None if any(e is None for e in recent) else np.mean(recent, axis=0)
            if before is None:
                failure = "cable_states effort of the wrong size"
                break
            first = len(self.samples["cable_states"].messages)
            sent_ns = time.time_ns()
            sent = self.set_command(target)
            found: dict[str, float] = {}

            def reacted(
                first: int = first,
                sent_ns: int = sent_ns,
                before: np.ndarray = before,
                target: np.ndarray = target,
                sent: float = sent,
                found: dict[str, float] = found,
            ) -> bool:
                s = self.samples["cable_states"]
                count = 0
                for arrival, msg in zip(s.arrival[first:], s.messages[first:]):
                    stamp = _stamp_ns(msg)
                    count += stamp > sent_ns
                    e = self.effort(msg)
                    if e is not None and progress_towards(e, before, target) >= self.args.reaction_fraction:
                        found.update(latency=(stamp - sent_ns) * 1e-9, arrival=arrival - sent, count=count)
                        return True
                return False

            if not self.spin(max(0.5, 5 * bound), reacted):
                failure = (
                    f"trial {trial + 1}: effort did not move {self.args.reaction_fraction:g} of the way to the command"
                    f" within {max(0.5, 5 * bound) * 1e3:.0f} ms"
                )
                break
            latencies.append(found["latency"])
            arrivals.append(found["arrival"])
            samples_used.append(int(found["count"]))
        if failure:
            self.report(Check("reaction", False, failure))
            return
        change = float(np.max(np.abs(self.hold_b - self.hold_a)))
        self.report(reaction_check(latencies, samples_used, arrivals, bound, change))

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
        fresh = len(self.samples["cable_states"].messages) + HOLD_SAMPLES  # samples of the settled hold only
        self.spin(1.0 + HOLD_SAMPLES * self.period, lambda: len(self.samples["cable_states"].messages) >= fresh)
        reference, noise = self.measured_hold(held)
        self.commanding = False
        last_valid_ns = time.time_ns()  # the valid command published last is at most this old
        last_valid_ns -= int((time.monotonic() - self.last_command_time) * 1e9)
        self.publish(bad)
        sent_ns = time.time_ns()
        sent = time.monotonic()
        self.spin(self.args.reject_pause)
        resumed_ns = time.time_ns()
        self.set_command(held)
        # judged: the cable_states stamped after the bad command, before the valid one resumed and
        # before the plant's watchdog could engage (a checker that overslept its pause is no fault
        # of the plant); wait until the plant's samples of that window have arrived
        window_end = min(resumed_ns, last_valid_ns + int((self.args.watchdog_time - self.period) * 1e9))
        self.spin(1.0, lambda: any(_stamp_ns(m) >= window_end for m in self.samples["cable_states"].since(sent)))
        after = [m for m in self.samples["cable_states"].since(sent) if sent_ns < _stamp_ns(m) < window_end]
        efforts = [np.asarray(m.effort, dtype=float) for m in after]
        deviations = [
            float(np.max(np.abs(e - reference))) if e.shape == held.shape and np.all(np.isfinite(e)) else math.inf
            for e in efforts
        ]
        tolerance = self.args.tension_tolerance + NOISE_SIGMAS * noise
        self.spin(
            DIAGNOSTICS_WAIT + REPORT_SLACK,
            lambda: (
                len(self.diagnostics) > n_diag
                and self.diagnostics[-1][0] > sent + 0.05
                and (self.rejected_total() or 0) > count_before
            ),
        )
        count_after = self.rejected_total()
        applied_ok = bool(efforts) and max(deviations) <= tolerance
        counted = count_after is not None and count_after > count_before
        what = "m - 1 values" if kind == "wrong_size" else "a NaN"
        worst = max(deviations) if deviations else math.nan
        detail = (
            f"command with {what}: {len(efforts)} cable_states stamped in the "
            f"{(window_end - sent_ns) * 1e-6:.0f} ms after it, "
            f"max |effort - measured hold| {worst:.3g} N "
            f"(tolerance {tolerance:.3g} = {self.args.tension_tolerance:g} + "
            f"{NOISE_SIGMAS:g} x effort noise {noise:.3g}; bad values +{BAD_OFFSET:g} N); "
            f"rejected.* {count_before} -> {count_after}"
        )
        self.report(Check(name, applied_ok and counted, detail))

    def measured_hold(self, held: np.ndarray) -> tuple[np.ndarray, float]:
        """(per-cable mean effort (m,) [N], largest per-cable std [N]) of the last HOLD_SAMPLES
        cable_states while `held` is commanded: what the plant's sensors read for the held command
        (a realistic tension measurement carries winch friction, bias and noise); `held` and 0
        when too few samples."""
        efforts = [
            e
            for m in self.samples["cable_states"].messages[-HOLD_SAMPLES:]
            if (e := self.effort(m)) is not None and np.all(np.isfinite(e))
        ]
        if len(efforts) < 3:
            return held, 0.0
        stack = np.array(efforts)
        return stack.mean(axis=0), float(stack.std(axis=0, ddof=1).max())

    def safe_hold_reported(self, status: Any) -> bool:
        wanted = self.args.watchdog_value.lower()
        if not self.args.watchdog_key:
            return wanted in status.message.lower()
        return any(kv.key == self.args.watchdog_key and wanted in kv.value.lower() for kv in status.values)

    def check_watchdog(self) -> None:
        early = [s for _, s in self.diagnostics if self.safe_hold_reported(s)]
        gap = self.longest_command_gap(self.commanded_since)
        if early and gap < self.args.watchdog_time - self.period:
            self.report(
                Check(
                    "watchdog",
                    False,
                    f"safe hold reported while commanded at 50 Hz, longest gap between the "
                    f"checker's commands {gap * 1e3:.0f} ms ({early[-1].message})",
                )
            )
            return
        if early:  # the checker itself left the plant uncommanded longer than its watchdog: not the plant's fault
            print(
                f"note: safe hold while commanded follows a {gap * 1e3:.0f} ms gap between the checker's own commands "
                f"(>= watchdog {self.args.watchdog_time:g} s - one period): not judged",
                flush=True,
            )
        self.commanding = False
        stopped = self.last_command_time
        wait = watchdog_window(self.args.watchdog_time, self.period)[1] + REPORT_SLACK

        def engaged() -> list[float]:
            return [a for a, s in self.diagnostics if a > stopped and self.safe_hold_reported(s)]

        where = self.args.watchdog_key or "status message"
        if not self.spin(wait, lambda: bool(engaged())):
            last = self.diagnostics[-1][1] if self.diagnostics else None
            got = (
                "no diagnostics"
                if last is None
                else (
                    f"last: level {_level(last)}, '{last.message}', "
                    f"{where}={dict((kv.key, kv.value) for kv in last.values).get(self.args.watchdog_key, 'absent')}"
                )
            )
            self.report(
                Check(
                    "watchdog",
                    False,
                    f"no '{self.args.watchdog_value}' in {where} within {wait:.1f} s of the last command ({got})",
                )
            )
            return
        after = engaged()[0] - stopped
        self.report(watchdog_delay_check(after, self.args.watchdog_time, self.period, where, self.args.watchdog_value))
        if self.wanted("watchdog.recovery"):
            self.check_recovery()

    def check_recovery(self) -> None:
        """Valid commands again: the safe hold must be left (reported) within DIAGNOSTICS_WAIT + REPORT_SLACK."""
        wait = DIAGNOSTICS_WAIT + REPORT_SLACK
        vector = self.hold_state()
        if vector is not None:
            self.hold_a, self.hold_b = static_holds(self.robot, vector, self.args.reaction_delta)
        resumed = self.set_command(self.hold_a)

        def left() -> list[float]:
            return [a for a, s in self.diagnostics if a > resumed and not self.safe_hold_reported(s)]

        if not self.spin(wait, lambda: bool(left())):
            self.report(
                Check(
                    "watchdog.recovery",
                    False,
                    f"still '{self.args.watchdog_value}' {wait:.1f} s after "
                    "valid commands resumed (latched? skip with --skip watchdog.recovery)",
                )
            )
            return
        self.report(
            Check(
                "watchdog.recovery",
                True,
                f"left '{self.args.watchdog_value}' {left()[0] - resumed:.3f} s after valid commands resumed",
            )
        )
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
    failed = failed_checks(results)
    print(f"check-plant: {'FAIL (' + ', '.join(failed) + ')' if failed else 'all checks passed'}", flush=True)
    return 1 if failed or not results else 0


def add_check_plant_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "check-plant",
        help="check a running plant or driver against the topic contract",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--namespace", default="/cdpr", help="namespace of the contract topics (default /cdpr)")
    p.add_argument("--duration", type=float, default=3.0, help="observation window for rates/stamps [s] (default 3)")
    p.add_argument(
        "--skip", nargs="+", default=[], metavar="CHECK", help="checks or groups to skip (e.g. watchdog rate)"
    )
    p.add_argument("--timeout", type=float, default=10.0, help="discovery / first-message timeout [s] (default 10)")
    p.add_argument("--scenario", default="reference", help="scenario whose robot description gives m and the geometry")
    p.add_argument("--robot-description", default="", help="robot description YAML (overrides --scenario's robot)")
    p.add_argument(
        "--sim", choices=("auto", "require", "off"), default="auto", help="check the sim/* topics (auto: when present)"
    )
    p.add_argument(
        "--pose",
        choices=("auto", "plant", "estimated"),
        default="auto",
        help="who publishes state: plant (ideal contract), estimated (the driver publishes only cable_states "
        "[+ tracker/pose]; state, if any, from a state estimator); auto: estimated when the cable_states "
        "publisher does not publish state (default)",
    )
    p.add_argument(
        "--tracker",
        choices=("auto", "require", "off"),
        default="auto",
        help="check tracker/pose (geometry_msgs/PoseStamped, stamped at capture; auto: when present)",
    )
    p.add_argument("--tracker-rate", type=float, default=100.0, help="expected tracker rate [Hz] (default 100)")
    p.add_argument(
        "--tracker-max-age",
        type=float,
        default=0.05,
        help="largest p99 age of a tracker stamp at arrival [s] (default 0.05: latency 15 ms + transport)",
    )
    p.add_argument(
        "--estimate-position-rms",
        type=float,
        default=0.5e-3,
        help="estimated pose vs sim/state: largest position RMS [m] (default 0.5e-3)",
    )
    p.add_argument(
        "--estimate-orientation-rms",
        type=float,
        default=0.05,
        help="estimated pose vs sim/state: largest orientation RMS [deg] (default 0.05)",
    )
    p.add_argument("--rate", type=float, default=100.0, help="expected rate of state/cable_states [Hz] (default 100)")
    p.add_argument("--rate-tolerance", type=float, default=0.10, help="relative rate tolerance (default 0.10)")
    p.add_argument(
        "--max-age", type=float, default=0.05, help="largest p99 age of a stamp at arrival [s] (default 0.05)"
    )
    p.add_argument("--settle", type=float, default=0.5, help="commanded time before the checks start [s] (default 0.5)")
    p.add_argument("--reaction-trials", type=int, default=6, help="command steps for the reaction check (default 6)")
    p.add_argument("--reaction-delta", type=float, default=2.0, help="largest tension change of a step [N] (default 2)")
    p.add_argument("--reaction-fraction", type=float, default=0.5, help="progress that counts as reacted (default 0.5)")
    p.add_argument(
        "--reaction-margin", type=float, default=0.010, help="transport margin over one period [s] (default 0.01)"
    )
    p.add_argument(
        "--reject-pause",
        type=float,
        default=0.04,
        help="time without valid commands after a bad one [s] (default 0.04)",
    )
    p.add_argument(
        "--tension-tolerance",
        type=float,
        default=0.5,
        help="allowed effort change after a bad command [N] (default 0.5)",
    )
    p.add_argument(
        "--watchdog-time",
        type=float,
        default=0.1,
        help="the plant's command watchdog [s] (default 0.1 = cdpr_sim plant watchdog_timeout)",
    )
    p.add_argument(
        "--watchdog-key",
        default="safety.state",
        help="diagnostics key reporting the safety state (default safety.state; '' = status message)",
    )
    p.add_argument(
        "--watchdog-value",
        default="SAFE_HOLD",
        help="value (substring, any case) meaning safe hold (default SAFE_HOLD)",
    )
    p.add_argument(
        "--diagnostics-name",
        default="",
        help="diagnostics status name of the plant (default: the state publisher's node)",
    )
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
