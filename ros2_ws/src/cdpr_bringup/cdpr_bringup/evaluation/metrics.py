"""Per-run evaluation metrics (docs/design.md §11), computed only from a run's bag.

A run directory holds ``bag/`` (the MCAP rosbag2 written by the recorder) and, optionally,
``config.yaml`` (written by ``cdpr run``; only its ``options`` — scenario, controller,
management, mode — and ``scenario.rates.control_hz`` are read, as labels and for the deadline).

:func:`load_run` decodes the topics of the contract into numpy arrays (:class:`RunData`, one
:class:`Series` per topic, time from the ``header.stamp`` of each message, relative to the first
``/cdpr/state`` stamp). :func:`run_metrics` / :func:`compute_run_metrics` return a flat,
JSON-serialisable dict; every metric key, its unit and its definition are listed in
:data:`METRICS` (the report prints that table). Undefined metrics (e.g. "after contact" in a run
without contact, solver statistics of the PID controller) are ``None``.

Time matching: two topics are compared sample by sample only where their header stamps are
equal to the nanosecond (the lockstep contract: every command carries the stamp of the state it
was computed from); samples without a partner are counted as "unmatched", never interpolated.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cdpr_common import topics
from cdpr_common.topics import (  # noqa: F401 (message constants, re-exported)
    KIND_CABLE,
    KIND_NONE,
    KIND_PAYLOAD,
    KIND_PLATFORM,
    NS_PER_S,
    QP_INFEASIBLE,
    QP_MAX_ITER,
    QP_NOT_RUN,
    QP_SOLVED,
    QP_STALE_INPUT,
)

from ..tools.bagio import BagError, bag_typestore, read_bag

# ---- topics (absolute names, as recorded) and message constants (cdpr_msgs) -------------------
STATE = topics.absolute(topics.STATE)
CABLE_STATES = topics.absolute(topics.CABLE_STATES)
REFERENCE = topics.absolute(topics.REFERENCE)
WRENCH_CMD = topics.absolute(topics.WRENCH_CMD)
STATUS = topics.absolute(topics.CONTROLLER_STATUS)
BOUNDS = topics.absolute(topics.TENSION_BOUNDS)
COLLISION = topics.absolute(topics.COLLISION)
TENSION_CMD = topics.absolute(topics.TENSION_CMD)
WRAP = topics.absolute(topics.SIM_WRAP)
EXTERNAL_WRENCH = topics.absolute(topics.SIM_EXTERNAL_WRENCH)
SIM_STATE = topics.absolute(topics.SIM_STATE)  # the plant's truth when the pose is estimated (sensing realistic*)
MARKERS = topics.absolute(topics.MARKERS)
CLOCK = topics.CLOCK
DIAGNOSTICS = topics.DIAGNOSTICS
CONTRACT_TOPICS = (
    STATE,
    CABLE_STATES,
    REFERENCE,
    WRENCH_CMD,
    STATUS,
    BOUNDS,
    COLLISION,
    TENSION_CMD,
    WRAP,
    EXTERNAL_WRENCH,
    MARKERS,
    CLOCK,
    DIAGNOSTICS,
)
REQUIRED_TOPICS = (STATE, STATUS)

QP_STATUS_NAMES = {
    QP_SOLVED: "solved",
    QP_MAX_ITER: "max_iter",
    QP_INFEASIBLE: "infeasible",
    QP_NOT_RUN: "not_run",
    QP_STALE_INPUT: "stale_input",
}
PHASE_NOMINAL, PHASE_REDUCING, PHASE_REDUCED, PHASE_RESTORING = (  # TensionBounds
    topics.NOMINAL,
    topics.REDUCING,
    topics.REDUCED,
    topics.RESTORING,
)

# ---- evaluation constants ---------------------------------------------------------------------
BOUND_TOLERANCE_N = 1e-6  # a tension beyond its bound by more than this is a violation [N]
SETTLING_BAND_MM = 2.0  # settling: position error norm stays below this [mm]
OSCILLATION_WINDOW_S = 0.5  # moving-average window removed before the oscillation RMS [s]
DEFAULT_CONTROL_PERIOD_S = 0.02  # deadline when config.yaml gives no control rate [s]
PUSH_THRESHOLD_N = 1e-9  # |external wrench| above this marks a push onset [N, N m]
CLF_TOLERANCE = 1e-6  # relative tolerance of the CLF constraint check [-]


class RunDataError(RuntimeError):
    """A run directory whose bag cannot be evaluated; the message names the directory and why."""


# ---- metric definitions (used by the report) --------------------------------------------------
@dataclass(frozen=True)
class MetricDef:
    key: str
    unit: str
    group: str
    definition: str


def _m(key: str, unit: str, group: str, definition: str) -> MetricDef:
    return MetricDef(key, unit, group, definition)


METRICS: tuple[MetricDef, ...] = (
    # contact ground truth
    _m("duration_s", "s", "run", "Time of the last /cdpr/state stamp after the first one."),
    _m(
        "contact_source",
        "-",
        "contact",
        "What defines the contact onset t_c: 'wrap' (first /cdpr/sim/wrap "
        "message with any wrapped=True), else 'external_wrench' (first /cdpr/sim/external_wrench with "
        f"norm > {PUSH_THRESHOLD_N:g}), else none (metrics 'after contact' are then empty).",
    ),
    _m("contact_onset_s", "s", "contact", "Contact onset t_c (see contact_source)."),
    _m(
        "contact_end_s",
        "s",
        "contact",
        "First sim/wrap stamp after t_c with no cable wrapped (wrap ends), "
        "or first external-wrench stamp after t_c with norm back to 0; empty when the contact lasts.",
    ),
    _m(
        "collided_cable",
        "-",
        "contact",
        "Number (1..m) of the collided cable: the cable wrapped at t_c "
        "(lowest number if several), else the first cable the tension manager managed, else the first "
        "cable the detector reported.",
    ),
    _m(
        "wrapped_cables", "-", "contact", "Every cable wrapped at some time in the run (ground truth), space-separated."
    ),
    # tracking
    _m(
        "error_source",
        "-",
        "tracking",
        "Where the tracking error comes from: 'controller_status' "
        "(eta[0:3] position, eta[3:6] ZYX angles, 50 Hz), 'sim/state-reference' (the plant's truth minus the "
        "reference, when the pose was estimated) or 'state-reference' (state minus reference "
        "matched by stamp) when the status carries no error.",
    ),
    _m("rms_position_error_mm", "mm", "tracking", "RMS over the run of |e_p|, e_p = p - p_d."),
    _m(
        "estimator_rms_position_mm",
        "mm",
        "tracking",
        "RMS of |p_state - p_truth| (state vs sim/state by stamp; only when the pose is estimated).",
    ),
    _m("estimator_rms_orientation_deg", "deg", "tracking", "RMS of |theta_state - theta_truth| (as above)."),
    _m("max_position_error_mm", "mm", "tracking", "Maximum over the run of |e_p|."),
    _m("rms_orientation_error_deg", "deg", "tracking", "RMS over the run of |e_theta| (ZYX Euler-angle error vector)."),
    _m("max_orientation_error_deg", "deg", "tracking", "Maximum over the run of |e_theta|."),
    _m("rms_position_error_after_contact_mm", "mm", "tracking", "RMS of |e_p| over samples with t >= t_c."),
    _m("max_position_error_after_contact_mm", "mm", "tracking", "Maximum of |e_p| over t >= t_c."),
    _m("rms_orientation_error_after_contact_deg", "deg", "tracking", "RMS of |e_theta| over t >= t_c."),
    _m("max_orientation_error_after_contact_deg", "deg", "tracking", "Maximum of |e_theta| over t >= t_c."),
    _m("final_position_error_mm", "mm", "tracking", "|e_p| at the last sample of the run."),
    _m(
        "overshoot_mm",
        "mm",
        "contact response",
        "Contact overshoot: max of |e_p| over t >= t_c minus "
        "|e_p| at the first sample at or after t_c (>= 0): how far the contact pushes the platform off "
        "the reference beyond the error it had when the contact began.",
    ),
    _m(
        "oscillation_mm",
        "mm",
        "contact response",
        "Post-contact oscillation: RMS over t >= t_c of "
        f"|e_p - MA(e_p)|, MA = centred moving average over {OSCILLATION_WINDOW_S:g} s (per component, "
        "evaluated where the full window lies after t_c), i.e. the error content faster than about "
        f"{1 / OSCILLATION_WINDOW_S:g} Hz.",
    ),
    _m(
        "settling_time_s",
        "s",
        "contact response",
        f"Time after t_c until |e_p| stays below "
        f"{SETTLING_BAND_MM:g} mm for the rest of the run (0 when it never leaves the band); empty = "
        "not settled by the end of the run (see settled).",
    ),
    _m(
        "settled",
        "-",
        "contact response",
        f"True when |e_p| is below {SETTLING_BAND_MM:g} mm from t_c + settling_time_s to the end of the run.",
    ),
    # tensions
    _m(
        "peak_applied_tension_collided_n",
        "N",
        "tensions",
        "Max over t >= t_c of the applied tension of the collided cable (/cdpr/cable_states effort).",
    ),
    _m(
        "peak_commanded_tension_collided_n",
        "N",
        "tensions",
        "Max over t >= t_c of the commanded tension of the collided cable (/cdpr/tension_cmd).",
    ),
    _m(
        "min_upper_bound_collided_n",
        "N",
        "tensions",
        "Lowest upper bound of the collided cable published on /cdpr/tension_bounds.",
    ),
    _m(
        "peak_obstacle_force_n",
        "N",
        "tensions",
        "Max over the run of |obstacle_force| (/cdpr/sim/wrap: total force of the cables on the obstacle).",
    ),
    _m(
        "mean_obstacle_force_after_contact_n",
        "N",
        "tensions",
        "Mean of |obstacle_force| over t >= t_c + 1.5 s "
        "while a cable is wrapped: the force on the person once the bound manager has released the cable "
        "(detection + 1 s ramp); compare managed and unmanaged runs.",
    ),
    _m(
        "rms_tension_rate_n_per_s",
        "N/s",
        "tensions",
        "RMS over consecutive /cdpr/tension_cmd messages and "
        "cables of (tau_k - tau_{k-1}) / T_c (T_c = control_period_ms): how much the command chatters; "
        "empty with fewer than two commands.",
    ),
    _m(
        "reduction_time_s",
        "s",
        "tensions",
        "Time from the cable detection to the first bounds message "
        "with phase REDUCED for the collided cable (bound fully lowered).",
    ),
    _m(
        "restoration_time_s",
        "s",
        "tensions",
        "Time from the detected end of collision to the first bounds "
        "message with phase NOMINAL afterwards (bound back at tau_max).",
    ),
    # bound violations
    _m(
        "commanded_violations",
        "-",
        "bounds",
        "Number of (message, cable) pairs where tension_cmd exceeds "
        f"the tension_bounds of the same stamp by more than {BOUND_TOLERANCE_N:g} N "
        "(tau > upper or tau < lower).",
    ),
    _m(
        "commanded_max_excess_n",
        "N",
        "bounds",
        "Largest excess max(tau - upper, lower - tau) over those pairs (0 when none).",
    ),
    _m(
        "commanded_unmatched",
        "-",
        "bounds",
        "tension_cmd messages without tension_bounds of the same stamp (not checked).",
    ),
    _m(
        "applied_violations",
        "-",
        "bounds",
        "Same count for the applied tensions (cable_states effort) "
        "against the bounds of the same stamp, from the first stamp after the first tension_cmd (before it "
        "the plant applies no command). Includes the zero-order-hold lag: a command computed at t_k is "
        "applied until t_k+2 while the bound may already be lower.",
    ),
    _m("applied_max_excess_n", "N", "bounds", "Largest applied excess (0 when none)."),
    _m(
        "applied_unmatched",
        "-",
        "bounds",
        "cable_states messages (after the first command) without bounds of the same stamp.",
    ),
    _m(
        "applied_violations_held",
        "-",
        "bounds",
        "Applied tensions at t_k against the bounds of the stamp of "
        "the command being held at t_k (the last tension_cmd stamped before t_k): nonzero only when the "
        "plant applies something other than a bounded command (no zero-order-hold lag).",
    ),
    _m("applied_max_excess_held_n", "N", "bounds", "Largest excess of that comparison (0 when none)."),
    # detection
    _m(
        "detection_time_s",
        "s",
        "detection",
        "First /cdpr/collision stamp >= t_c with in_collision and kind CABLE (wrap contacts).",
    ),
    _m("detection_latency_ms", "ms", "detection", "detection_time_s - t_c (wrap contacts)."),
    _m("identified_cable", "-", "detection", "Cable reported in that first CABLE detection."),
    _m("identification_correct", "-", "detection", "identified_cable == collided_cable (ground truth)."),
    _m(
        "platform_detection_time_s",
        "s",
        "detection",
        "Push contacts: first collision stamp >= t_c with in_collision and kind PLATFORM.",
    ),
    _m("platform_detection_latency_ms", "ms", "detection", "platform_detection_time_s - t_c (push contacts)."),
    _m(
        "false_alarm_steps",
        "-",
        "detection",
        "Collision messages with in_collision and kind CABLE that "
        "belong to a detection episode (consecutive CABLE messages) overlapping no wrapped step, i.e. "
        "cable detections while no cable is wrapped (the detector's end-of-collision tail of a true "
        "contact is not counted here; see collision_end_latency_ms).",
    ),
    _m("false_alarm_events", "-", "detection", "Number of such false detection episodes."),
    _m(
        "wrong_cable_steps",
        "-",
        "detection",
        "CABLE messages while a cable is wrapped but naming a cable that is not wrapped at that stamp.",
    ),
    _m(
        "collision_end_detected_s",
        "s",
        "detection",
        "First collision stamp >= contact_end_s with in_collision False (wrap contacts that end).",
    ),
    _m("collision_end_latency_ms", "ms", "detection", "collision_end_detected_s - contact_end_s."),
    _m(
        "sensing_mode",
        "-",
        "detection",
        "Sensing of the run: config.yaml options.sensing, else the scenario's "
        "sensing.mode, else 'ideal' (realistic*: the pose is estimated from cable_states [+ tracker]).",
    ),
    _m(
        "ambiguous_cables",
        "-",
        "detection",
        "Cables the detector reported as indistinguishable from the one it "
        "flagged (key ambiguous_cables of its /diagnostics, union over the run), space-separated; 'none' when it "
        "reported the key but never a cable; empty when it does not report it (detection on the exact pose).",
    ),
    # solver / timing
    _m(
        "control_period_ms",
        "ms",
        "solver",
        "Control period: 1/control_hz of config.yaml, else the median controller_status stamp interval, else 20 ms.",
    ),
    _m(
        "solve_time_median_ms",
        "ms",
        "solver",
        "Median controller QP solve time (controller_status "
        "solve_time) over ticks that ran a QP (qp_status not NOT_RUN/STALE_INPUT); empty for PID.",
    ),
    _m("solve_time_p99_ms", "ms", "solver", "99th percentile of the same (linear interpolation)."),
    _m("solve_time_max_ms", "ms", "solver", "Maximum controller QP solve time over the same ticks."),
    _m("deadline_misses", "-", "solver", "controller_status messages with solve_time > control period."),
    _m("qp_failures", "-", "solver", "controller_status messages with qp_status MAX_ITER or INFEASIBLE."),
    _m("stale_inputs", "-", "solver", "controller_status messages with qp_status STALE_INPUT."),
    _m(
        "clf_constraint_violations",
        "-",
        "solver",
        "CLF controllers: ticks with lyapunov_rate > "
        f"lyapunov_bound + slack (relative tolerance {CLF_TOLERANCE:g}); empty for PID (not enforced).",
    ),
    _m("max_slack", "1/s", "solver", "CLF controllers: maximum relaxation delta of the CLF constraint."),
    _m("control_ticks", "-", "solver", "Number of controller_status messages."),
)
METRIC_KEYS = tuple(d.key for d in METRICS)
LABEL_KEYS = ("label", "scenario", "controller", "management", "mode", "run_dir")


# ---- decoded run --------------------------------------------------------------------------------
@dataclass
class Series:
    """One topic: header stamps [ns] (int64, sorted), time t [s] relative to the run start, and
    the decoded fields as numpy arrays (first axis = message)."""

    stamp_ns: np.ndarray
    t: np.ndarray
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]

    def __len__(self) -> int:
        return int(self.stamp_ns.size)

    @property
    def empty(self) -> bool:
        return self.stamp_ns.size == 0


@dataclass
class RunData:
    """A run's bag decoded per topic (see :data:`DECODERS` for the fields of each topic)."""

    run_dir: Path
    config: dict
    options: dict
    t0_ns: int
    counts: dict[str, int]
    types: dict[str, str]
    series: dict[str, Series]
    cable_count: int

    def topic(self, name: str) -> Series:
        """Series of ``name``; an empty Series when the topic is absent."""
        return self.series.get(name) or Series(np.zeros(0, np.int64), np.zeros(0), {})

    # shorthand accessors
    state = property(lambda self: self.topic(STATE))
    cable_states = property(lambda self: self.topic(CABLE_STATES))
    reference = property(lambda self: self.topic(REFERENCE))
    wrench_cmd = property(lambda self: self.topic(WRENCH_CMD))
    status = property(lambda self: self.topic(STATUS))
    bounds = property(lambda self: self.topic(BOUNDS))
    collision = property(lambda self: self.topic(COLLISION))
    tension_cmd = property(lambda self: self.topic(TENSION_CMD))
    wrap = property(lambda self: self.topic(WRAP))
    external_wrench = property(lambda self: self.topic(EXTERNAL_WRENCH))

    @property
    def scenario(self) -> str:
        return str(self.options.get("scenario") or "?")

    @property
    def controller(self) -> str:
        name = self.options.get("controller")
        if not name and "controller" in self.status.fields and len(self.status):
            name = str(self.status["controller"][0])
        return str(name or "?")

    @property
    def management(self) -> bool | None:
        value = self.options.get("management")
        return None if value is None else bool(value)

    @property
    def label(self) -> str:
        """scenario/controller/management, e.g. reference/res_iss_clf_qp/managed."""
        man = {True: "managed", False: "unmanaged", None: "?"}[self.management]
        return f"{Path(self.scenario).stem}/{self.controller}/{man}"


def _stamp(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _stack(rows: Sequence[Any], width: int | None = None, dtype: Any = float) -> np.ndarray:
    """Rows of (possibly ragged or empty) sequences -> (n, width) array, NaN/False padded."""
    lengths = [len(r) for r in rows]
    w = width if width is not None else max(lengths, default=0)
    fill = False if dtype is bool else np.nan
    out = np.full((len(rows), w), fill, dtype=dtype)
    for i, row in enumerate(rows):
        n = min(len(row), w)
        if n:
            out[i, :n] = np.asarray(row, dtype=dtype)[:n]
    return out


def _vec3(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def _wrench(w: Any) -> list[float]:
    return _vec3(w.force) + _vec3(w.torque)


def _time_ns(t: Any) -> int:
    return int(t.sec) * NS_PER_S + int(t.nanosec)


def _decode_state(msgs: list) -> dict[str, np.ndarray]:
    return {
        "pose": np.array([_vec3(m.pose.position) + _vec3(m.euler_zyx) for m in msgs], float).reshape(-1, 6),
        "twist": np.array([_vec3(m.twist.linear) + _vec3(m.twist.angular) for m in msgs], float).reshape(-1, 6),
    }


def _decode_cables(msgs: list) -> dict[str, np.ndarray]:
    return {
        "length": _stack([m.position for m in msgs]),
        "velocity": _stack([m.velocity for m in msgs]),
        "tension": _stack([m.effort for m in msgs]),
    }


def _decode_reference(msgs: list) -> dict[str, np.ndarray]:
    return {k: _stack([getattr(m, k) for m in msgs], 6) for k in ("pose", "velocity", "acceleration")}


def _decode_wrench_stamped(msgs: list) -> dict[str, np.ndarray]:
    return {"wrench": np.array([_wrench(m.wrench) for m in msgs], float).reshape(-1, 6)}


def _decode_status(msgs: list) -> dict[str, np.ndarray]:
    scalar = lambda name, dtype=float: np.array([getattr(m, name) for m in msgs], dtype=dtype)  # noqa: E731
    return {
        "controller": np.array([str(m.controller) for m in msgs], dtype=object),
        "lyapunov": scalar("lyapunov"),
        "lyapunov_rate": scalar("lyapunov_rate"),
        "lyapunov_bound": scalar("lyapunov_bound"),
        "slack": scalar("slack"),
        "error": _stack([m.error for m in msgs], 12),
        "qp_status": scalar("qp_status", int),
        "solve_time": scalar("solve_time"),
        "tension_proposal": _stack([m.tension_proposal for m in msgs]),
        "wrench": np.array([_wrench(m.wrench) for m in msgs], float).reshape(-1, 6),
        "iterations": np.array([getattr(m, "iterations", 0) for m in msgs], int),
    }


def _decode_bounds(msgs: list) -> dict[str, np.ndarray]:
    return {
        "lower": _stack([m.lower for m in msgs]),
        "upper": _stack([m.upper for m in msgs]),
        "cable": np.array([m.cable for m in msgs], int),
        "phase": np.array([m.phase for m in msgs], int),
        "schedule": np.array([m.schedule for m in msgs], float),
        "limited": np.array([getattr(m, "limited_by_feasibility", False) for m in msgs], bool),
        "feasible_limit": np.array([getattr(m, "feasible_limit", 0.0) for m in msgs], float),
    }


def _decode_collision(msgs: list) -> dict[str, np.ndarray]:
    return {
        "in_collision": np.array([m.in_collision for m in msgs], bool),
        "cable": np.array([m.cable for m in msgs], int),
        "kind": np.array([m.kind for m in msgs], int),
        "onset_ns": np.array([_time_ns(m.onset) for m in msgs], np.int64),
        "end_ns": np.array([_time_ns(m.end) for m in msgs], np.int64),
        "residual": _stack([m.residual for m in msgs]),
    }


def _decode_tensions(msgs: list) -> dict[str, np.ndarray]:
    return {"tension": _stack([m.tension for m in msgs])}


def _decode_wrap(msgs: list) -> dict[str, np.ndarray]:
    return {
        "wrapped": _stack([m.wrapped for m in msgs], dtype=bool),
        "wrapped_length": _stack([m.wrapped_length for m in msgs]),
        "straight_length": _stack([m.straight_length for m in msgs]),
        "obstacle_force": np.array([_vec3(m.obstacle_force) for m in msgs], float).reshape(-1, 3),
        "obstacle_present": np.array([getattr(m, "obstacle_present", True) for m in msgs], bool),
    }


def _diagnostic_values(msgs: list, key: str) -> np.ndarray:
    """Per DiagnosticArray, the value of `key` in its first status that has it, else "" (n,) str."""
    found = [next((kv.value for st in m.status for kv in st.values if kv.key == key), "") for m in msgs]
    return np.array(found, dtype=object)


def sensing_metrics(run: RunData) -> dict[str, Any]:
    """sensing_mode and ambiguous_cables (see METRICS)."""
    mode = run.options.get("sensing")
    if not mode:
        section = (
            (run.config.get("scenario") or {}).get("sensing") if isinstance(run.config.get("scenario"), dict) else None
        )
        mode = section.get("mode") if isinstance(section, dict) else None
    if not mode:
        mode = "realistic" if not run.topic(SIM_STATE).empty else "ideal"
    values = (
        [str(v) for v in run.topic(DIAGNOSTICS).fields.get("ambiguous", [])] if not run.topic(DIAGNOSTICS).empty else []
    )
    reported = [v for v in values if v]
    cables = sorted({int(c) for v in reported for c in v.split() if c.isdigit()})
    ambiguous = " ".join(map(str, cables)) if cables else ("none" if reported else None)
    return {"sensing_mode": mode, "ambiguous_cables": ambiguous}


DECODERS: dict[str, Callable[[list], dict[str, np.ndarray]]] = {
    STATE: _decode_state,  # pose (n,6) [m, rad], twist (n,6) [m/s, rad/s]
    SIM_STATE: _decode_state,  # the same fields, ground truth (realistic sensing only)
    CABLE_STATES: _decode_cables,  # length [m], velocity [m/s], tension [N] (n,m)
    REFERENCE: _decode_reference,  # pose, velocity, acceleration (n,6)
    WRENCH_CMD: _decode_wrench_stamped,  # wrench (n,6) [N, N m]
    STATUS: _decode_status,  # see ControllerStatus
    BOUNDS: _decode_bounds,  # lower, upper (n,m) [N], cable, phase, schedule, ...
    COLLISION: _decode_collision,  # in_collision, cable, kind, onset_ns, end_ns, residual
    TENSION_CMD: _decode_tensions,  # tension (n,m) [N]
    WRAP: _decode_wrap,  # wrapped (n,m) bool, lengths, obstacle_force (n,3) [N]
    EXTERNAL_WRENCH: _decode_wrench_stamped,  # wrench (n,6)
    DIAGNOSTICS: lambda msgs: {"ambiguous": _diagnostic_values(msgs, "ambiguous_cables")},  # (n,) str, "" = absent
}


def _rclpy_class(msgtype: str) -> Any:
    import importlib

    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _deserialize(store: Any, raw: bytes, msgtype: str) -> Any:
    """rosbags typestore object; falls back to rclpy when rosbags refuses the bytes.

    rclpy (Fast-CDR) pads some messages with trailing bytes that rosbags' strict size check
    rejects, e.g. a ControllerStatus with an empty ``error`` followed by ``uint8 qp_status``
    (serialised 8 bytes longer than its content; seen with rclpy Jazzy). The rclpy message has
    the same field names, so the decoders below accept both.
    """
    try:
        return store.deserialize_cdr(raw, msgtype)
    except Exception:  # noqa: BLE001 - SerdeError and friends
        from rclpy.serialization import deserialize_message

        return deserialize_message(raw, _rclpy_class(msgtype))


def read_config(run_dir: Path) -> dict:
    """config.yaml of a run ({} when absent or unreadable)."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return {}
    return data if isinstance(data, dict) else {}


def load_run(run_dir: Path | str) -> RunData:
    """Decode ``run_dir/bag`` into a :class:`RunData`.

    Raises :class:`RunDataError` naming the directory for: a missing directory, no ``bag/``, a
    bag that cannot be read, an empty bag, a bag without /cdpr/state or /cdpr/controller_status.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDataError(f"run directory {run_dir} does not exist")
    bag = run_dir / "bag"
    if not bag.is_dir():
        raise RunDataError(f"run directory {run_dir} has no bag/ directory (not a recorded run)")
    try:
        store = bag_typestore(bag)
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        raw: dict[str, list] = {topic: [] for topic in DECODERS}
        for msg in read_bag(bag):
            counts[msg.topic] = counts.get(msg.topic, 0) + 1
            types.setdefault(msg.topic, msg.msgtype)
            if msg.topic in raw:
                raw[msg.topic].append(_deserialize(store, msg.raw, msg.msgtype))
    except BagError as exc:
        raise RunDataError(f"run directory {run_dir}: cannot read bag/: {exc}") from exc
    except Exception as exc:  # rosbags/mcap raise many kinds for corrupt data
        raise RunDataError(f"run directory {run_dir}: cannot decode bag/: {type(exc).__name__}: {exc}") from exc
    if not counts:
        raise RunDataError(f"run directory {run_dir}: bag/ is empty (no messages)")
    missing = [t for t in REQUIRED_TOPICS if not counts.get(t)]
    if missing:
        present = ", ".join(sorted(counts)) or "none"
        raise RunDataError(
            f"run directory {run_dir}: bag/ is not a CDPR run: no messages on "
            f"{' or '.join(missing)} (topics present: {present})"
        )
    series: dict[str, Series] = {}
    stamps = {topic: np.array([_stamp(m) for m in msgs], np.int64) for topic, msgs in raw.items() if msgs}
    t0 = int(stamps[STATE].min())
    for topic, msgs in raw.items():
        if not msgs:
            continue
        order = np.argsort(stamps[topic], kind="stable")
        msgs = [msgs[i] for i in order]
        stamp_ns = stamps[topic][order]
        series[topic] = Series(stamp_ns, (stamp_ns - t0) / NS_PER_S, DECODERS[topic](msgs))
    config = read_config(run_dir)
    options = config.get("options") if isinstance(config.get("options"), dict) else {}
    widths = [
        series[t][f].shape[1]
        for t, f in ((CABLE_STATES, "tension"), (BOUNDS, "upper"), (TENSION_CMD, "tension"))
        if t in series and series[t][f].ndim == 2
    ]
    return RunData(run_dir, config, dict(options), t0, counts, types, series, max(widths, default=0))


# ---- helpers ------------------------------------------------------------------------------------
def match_stamps(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) with a[ia] == b[ib] exactly; ``b`` sorted ascending; first match in b."""
    if a.size == 0 or b.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    pos = np.clip(np.searchsorted(b, a), 0, b.size - 1)
    hit = b[pos] == a
    return np.flatnonzero(hit), pos[hit]


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as (start, stop) index pairs (stop exclusive)."""
    m = np.concatenate(([False], np.asarray(mask, bool), [False]))
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def rms(x: np.ndarray) -> float | None:
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def _max(x: np.ndarray) -> float | None:
    x = np.asarray(x, float)
    return float(np.max(x)) if x.size else None


def _first_index(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles to (-pi, pi] [rad]."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def bound_violations(
    stamps: np.ndarray,
    tensions: np.ndarray,
    bound_stamps: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float = BOUND_TOLERANCE_N,
) -> dict[str, float | int]:
    """Tensions vs bounds of the same stamp: count of (sample, cable) pairs with excess > tol,
    max excess [N] (0 when none), number of unmatched samples."""
    ia, ib = match_stamps(stamps, bound_stamps)
    if ia.size == 0:
        return {"count": 0, "max_excess": 0.0, "unmatched": int(stamps.size)}
    tau, lo, hi = tensions[ia], lower[ib], upper[ib]
    m = min(tau.shape[1], lo.shape[1])
    excess = np.fmax(tau[:, :m] - hi[:, :m], lo[:, :m] - tau[:, :m])
    excess = np.where(np.isfinite(excess), excess, np.inf)  # NaN/missing entries count as violations
    bad = excess > tol
    return {
        "count": int(bad.sum()),
        "max_excess": float(excess[bad].max()) if bad.any() else 0.0,
        "unmatched": int(stamps.size - ia.size),
    }


# ---- contact ground truth -----------------------------------------------------------------------
@dataclass(frozen=True)
class Contact:
    source: str | None  # 'wrap' | 'external_wrench' | None
    onset: float | None  # t_c [s]
    end: float | None  # [s]
    cable: int | None  # ground-truth wrapped cable at onset (1..m)
    wrapped_cables: tuple[int, ...]


def contact_ground_truth(run: RunData) -> Contact:
    """Contact onset/end from sim/wrap (cable wrap) or sim/external_wrench (push)."""
    wrap = run.wrap
    if not wrap.empty and wrap["wrapped"].size and wrap["wrapped"].any():
        w = wrap["wrapped"]
        anyw = w.any(axis=1)
        i0 = _first_index(anyw)
        after = np.flatnonzero(~anyw[i0:])
        end = float(wrap.t[i0 + after[0]]) if after.size else None
        cables = tuple(int(c) + 1 for c in np.flatnonzero(w.any(axis=0)))
        return Contact("wrap", float(wrap.t[i0]), end, int(np.flatnonzero(w[i0])[0]) + 1, cables)
    ext = run.external_wrench
    if not ext.empty:
        pushing = np.linalg.norm(ext["wrench"], axis=1) > PUSH_THRESHOLD_N
        i0 = _first_index(pushing)
        if i0 is not None:
            after = np.flatnonzero(~pushing[i0:])
            end = float(ext.t[i0 + after[0]]) if after.size else None
            return Contact("external_wrench", float(ext.t[i0]), end, None, ())
    return Contact(None, None, None, None, ())


def collided_cable(run: RunData, contact: Contact) -> int | None:
    """Ground-truth cable, else the first managed cable, else the first detected cable (1..m)."""
    if contact.cable:
        return contact.cable
    for s, key in ((run.bounds, "cable"), (run.collision, "cable")):
        if not s.empty:
            nz = s[key][s[key] > 0]
            if nz.size:
                return int(nz[0])
    return None


# ---- tracking -----------------------------------------------------------------------------------
def tracking_error(run: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """(t [s], position error (n,3) [m], orientation error (n,3) [rad], source). When the bag has the
    plant's truth (sim/state: the pose was estimated), the error is truth minus reference: the
    controller's own error would be the estimate's."""
    truth = run.topic(SIM_STATE)
    if not truth.empty:
        ia, ib = match_stamps(run.reference.stamp_ns, truth.stamp_ns)
        if ia.size:
            d = truth["pose"][ib] - run.reference["pose"][ia]
            return run.reference.t[ia], d[:, 0:3], wrap_angle(d[:, 3:6]), "sim/state-reference"
    st = run.status
    if not st.empty:
        err = st["error"]
        ok = np.all(np.isfinite(err[:, :6]), axis=1)
        if ok.any():
            return st.t[ok], err[ok, 0:3], err[ok, 3:6], "controller_status"
    ref, state = run.reference, run.state
    ia, ib = match_stamps(ref.stamp_ns, state.stamp_ns)
    if ia.size:
        d = state["pose"][ib] - ref["pose"][ia]
        return ref.t[ia], d[:, 0:3], wrap_angle(d[:, 3:6]), "state-reference"
    return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), "none"


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0, 'valid' part only (len(x) - window + 1 rows)."""
    kernel = np.ones(window) / window
    return np.stack([np.convolve(x[:, j], kernel, mode="valid") for j in range(x.shape[1])], axis=1)


def settling_time(t: np.ndarray, err_norm: np.ndarray, t_c: float, band: float) -> float | None:
    """Time after t_c until err_norm stays <= band to the end; None when the last sample is above."""
    sel = t >= t_c
    tt, e = t[sel], err_norm[sel]
    if tt.size == 0 or e[-1] > band:
        return None
    outside = np.flatnonzero(e > band)
    if outside.size == 0:
        return 0.0
    return float(tt[outside[-1] + 1] - t_c)


def estimator_metrics(run: RunData) -> dict[str, Any]:
    """RMS of the published state against the plant's truth (sim/state), matched by stamp; None
    when the run has no truth topic (ideal sensing: state is the truth)."""
    truth, state = run.topic(SIM_STATE), run.state
    ia, ib = match_stamps(state.stamp_ns, truth.stamp_ns) if not truth.empty else (np.zeros(0, int), np.zeros(0, int))
    if ia.size == 0:
        return {"estimator_rms_position_mm": None, "estimator_rms_orientation_deg": None}
    d = state["pose"][ia] - truth["pose"][ib]
    return {
        "estimator_rms_position_mm": rms(np.linalg.norm(d[:, 0:3], axis=1) * 1e3),
        "estimator_rms_orientation_deg": rms(np.degrees(np.linalg.norm(wrap_angle(d[:, 3:6]), axis=1))),
    }


def _tracking_metrics(run: RunData, contact: Contact) -> dict[str, Any]:
    t, ep, eo, source = tracking_error(run)
    p_mm = np.linalg.norm(ep, axis=1) * 1e3
    o_deg = np.degrees(np.linalg.norm(eo, axis=1))
    out: dict[str, Any] = {
        "error_source": source,
        "rms_position_error_mm": rms(p_mm),
        "max_position_error_mm": _max(p_mm),
        "rms_orientation_error_deg": rms(o_deg),
        "max_orientation_error_deg": _max(o_deg),
        "final_position_error_mm": float(p_mm[-1]) if p_mm.size else None,
    }
    out.update(estimator_metrics(run))
    keys = (
        "rms_position_error_after_contact_mm",
        "max_position_error_after_contact_mm",
        "rms_orientation_error_after_contact_deg",
        "max_orientation_error_after_contact_deg",
        "overshoot_mm",
        "oscillation_mm",
        "settling_time_s",
        "settled",
    )
    out.update(dict.fromkeys(keys))
    if contact.onset is None or t.size == 0:
        return out
    after = t >= contact.onset
    if not after.any():
        return out
    pa, oa = p_mm[after], o_deg[after]
    out.update(
        {
            "rms_position_error_after_contact_mm": rms(pa),
            "max_position_error_after_contact_mm": _max(pa),
            "rms_orientation_error_after_contact_deg": rms(oa),
            "max_orientation_error_after_contact_deg": _max(oa),
            "overshoot_mm": float(max(pa.max() - pa[0], 0.0)),
        }
    )
    dt = float(np.median(np.diff(t))) if t.size > 1 else DEFAULT_CONTROL_PERIOD_S
    window = max(1, int(round(OSCILLATION_WINDOW_S / dt)))
    ea = ep[after] * 1e3
    if ea.shape[0] >= window:
        half = window // 2
        detrended = ea[half : half + ea.shape[0] - window + 1] - moving_average(ea, window)
        out["oscillation_mm"] = rms(np.linalg.norm(detrended, axis=1))
    ts = settling_time(t, p_mm, contact.onset, SETTLING_BAND_MM)
    out["settling_time_s"], out["settled"] = ts, ts is not None
    return out


# ---- tensions, bounds ---------------------------------------------------------------------------
def tension_rate_rms(run: RunData) -> float | None:
    """RMS [N/s] over consecutive tension_cmd messages and cables of the command increment / T_c."""
    cmd = run.tension_cmd
    if len(cmd) < 2:
        return None
    return rms((np.diff(cmd["tension"], axis=0) / control_period(run)).ravel())


def _tension_metrics(run: RunData, contact: Contact, cable: int | None) -> dict[str, Any]:
    out: dict[str, Any] = dict.fromkeys(
        (
            "peak_applied_tension_collided_n",
            "peak_commanded_tension_collided_n",
            "min_upper_bound_collided_n",
            "peak_obstacle_force_n",
            "mean_obstacle_force_after_contact_n",
        )
    )
    out["rms_tension_rate_n_per_s"] = tension_rate_rms(run)
    wrap = run.wrap
    if not wrap.empty:
        force = np.linalg.norm(wrap["obstacle_force"], axis=1)
        out["peak_obstacle_force_n"] = _max(force)
        if contact.onset is not None:
            late = (wrap.t >= contact.onset + 1.5) & wrap["wrapped"].any(axis=1)
            out["mean_obstacle_force_after_contact_n"] = float(np.mean(force[late])) if late.any() else None
    if cable is None:
        return out
    j = cable - 1
    t_c = contact.onset if contact.onset is not None else -math.inf
    for key, series, name in (
        ("peak_applied_tension_collided_n", run.cable_states, "tension"),
        ("peak_commanded_tension_collided_n", run.tension_cmd, "tension"),
    ):
        if not series.empty and series[name].shape[1] > j:
            sel = series.t >= t_c
            out[key] = _max(series[name][sel, j])
    b = run.bounds
    if not b.empty and b["upper"].shape[1] > j:
        out["min_upper_bound_collided_n"] = float(np.min(b["upper"][:, j]))
    return out


def _violation_metrics(run: RunData) -> dict[str, Any]:
    b, cmd, cab = run.bounds, run.tension_cmd, run.cable_states
    out: dict[str, Any] = {}
    if b.empty:
        return {
            k: None
            for k in (
                "commanded_violations",
                "commanded_max_excess_n",
                "commanded_unmatched",
                "applied_violations",
                "applied_max_excess_n",
                "applied_unmatched",
                "applied_violations_held",
                "applied_max_excess_held_n",
            )
        }
    if not cmd.empty:
        v = bound_violations(cmd.stamp_ns, cmd["tension"], b.stamp_ns, b["lower"], b["upper"])
        out.update(
            commanded_violations=v["count"], commanded_max_excess_n=v["max_excess"], commanded_unmatched=v["unmatched"]
        )
    else:
        out.update(commanded_violations=None, commanded_max_excess_n=None, commanded_unmatched=None)
    if not cab.empty and not cmd.empty:
        sel = cab.stamp_ns > cmd.stamp_ns[0]
        v = bound_violations(cab.stamp_ns[sel], cab["tension"][sel], b.stamp_ns, b["lower"], b["upper"])
        out.update(
            applied_violations=v["count"], applied_max_excess_n=v["max_excess"], applied_unmatched=v["unmatched"]
        )
        held = cmd.stamp_ns[np.searchsorted(cmd.stamp_ns, cab.stamp_ns[sel], side="left") - 1]
        v = bound_violations(held, cab["tension"][sel], b.stamp_ns, b["lower"], b["upper"])
        out.update(applied_violations_held=v["count"], applied_max_excess_held_n=v["max_excess"])
    else:
        out.update(
            applied_violations=None,
            applied_max_excess_n=None,
            applied_unmatched=None,
            applied_violations_held=None,
            applied_max_excess_held_n=None,
        )
    return out


# ---- detection ----------------------------------------------------------------------------------
def _detection_metrics(run: RunData, contact: Contact, cable: int | None) -> dict[str, Any]:
    keys = (
        "detection_time_s",
        "detection_latency_ms",
        "identified_cable",
        "identification_correct",
        "platform_detection_time_s",
        "platform_detection_latency_ms",
        "false_alarm_steps",
        "false_alarm_events",
        "wrong_cable_steps",
        "collision_end_detected_s",
        "collision_end_latency_ms",
        "reduction_time_s",
        "restoration_time_s",
    )
    out: dict[str, Any] = dict.fromkeys(keys)
    col = run.collision
    if col.empty:
        return out
    inc, kind, rep = col["in_collision"], col["kind"], col["cable"]
    cable_flag = inc & (kind == KIND_CABLE)
    t = col.t
    wrap = run.wrap
    if not wrap.empty:
        ia, ib = match_stamps(col.stamp_ns, wrap.stamp_ns)
        m = wrap["wrapped"].shape[1]
        wrapped = np.zeros((len(col), m), bool)
        wrapped[ia] = wrap["wrapped"][ib]
        anyw = wrapped.any(axis=1)
        false_steps, false_events = 0, 0
        for start, stop in runs_of(cable_flag):
            if not anyw[start:stop].any():
                false_steps += stop - start
                false_events += 1
        in_range = (rep >= 1) & (rep <= m)
        rep_wrapped = np.zeros(len(col), bool)
        rep_wrapped[in_range] = wrapped[np.flatnonzero(in_range), rep[in_range] - 1]
        out.update(
            false_alarm_steps=false_steps,
            false_alarm_events=false_events,
            wrong_cable_steps=int((cable_flag & anyw & ~rep_wrapped).sum()),
        )
    if contact.onset is None:
        return out
    if contact.source == "wrap":
        i = _first_index(cable_flag & (t >= contact.onset))
        if i is not None:
            out.update(
                detection_time_s=float(t[i]),
                detection_latency_ms=(float(t[i]) - contact.onset) * 1e3,
                identified_cable=int(rep[i]),
                identification_correct=bool(int(rep[i]) == cable),
            )
            if contact.end is not None:
                k = _first_index(~inc & (t >= contact.end))
                if k is not None:
                    out.update(
                        collision_end_detected_s=float(t[k]), collision_end_latency_ms=(float(t[k]) - contact.end) * 1e3
                    )
    else:
        i = _first_index(inc & (kind == KIND_PLATFORM) & (t >= contact.onset))
        if i is not None:
            out.update(
                platform_detection_time_s=float(t[i]), platform_detection_latency_ms=(float(t[i]) - contact.onset) * 1e3
            )
    b = run.bounds
    if not b.empty and cable is not None and out["detection_time_s"] is not None:
        managed = b["cable"] == cable
        r = _first_index(managed & (b["phase"] == PHASE_REDUCED) & (b.t >= out["detection_time_s"]))
        if r is not None:
            out["reduction_time_s"] = float(b.t[r]) - out["detection_time_s"]
        if out["collision_end_detected_s"] is not None:
            n = _first_index((b["phase"] == PHASE_NOMINAL) & (b.t >= out["collision_end_detected_s"]))
            if n is not None:
                out["restoration_time_s"] = float(b.t[n]) - out["collision_end_detected_s"]
    return out


# ---- solver -------------------------------------------------------------------------------------
def control_period(run: RunData) -> float:
    """Control period [s]: config scenario.rates.control_hz, else stamp spacing, else 20 ms."""
    rates = (run.config.get("scenario") or {}).get("rates") if isinstance(run.config.get("scenario"), dict) else None
    if isinstance(rates, dict) and rates.get("control_hz"):
        return 1.0 / float(rates["control_hz"])
    st = run.status
    if len(st) > 1:
        return float(np.median(np.diff(st.stamp_ns))) / NS_PER_S
    return DEFAULT_CONTROL_PERIOD_S


def is_clf(run: RunData) -> bool:
    """True for the CLF-QP controllers (the CLF constraint is enforced)."""
    return run.controller in ("res_iss_clf_qp", "clf_qp")


def _solver_metrics(run: RunData) -> dict[str, Any]:
    st = run.status
    period = control_period(run)
    status, solve = st["qp_status"], st["solve_time"]
    qp = ~np.isin(status, (QP_NOT_RUN, QP_STALE_INPUT))
    ms = solve[qp] * 1e3
    out: dict[str, Any] = {
        "control_period_ms": period * 1e3,
        "solve_time_median_ms": float(np.median(ms)) if ms.size else None,
        "solve_time_p99_ms": float(np.percentile(ms, 99)) if ms.size else None,
        "solve_time_max_ms": _max(ms),
        "deadline_misses": int((solve > period).sum()),
        "qp_failures": int(np.isin(status, (QP_MAX_ITER, QP_INFEASIBLE)).sum()),
        "stale_inputs": int((status == QP_STALE_INPUT).sum()),
        "clf_constraint_violations": None,
        "max_slack": None,
        "control_ticks": len(st),
        "qp_status_counts": {
            QP_STATUS_NAMES.get(int(s), str(int(s))): int((status == s).sum()) for s in np.unique(status)
        },
    }
    if is_clf(run):
        ran = status != QP_STALE_INPUT
        rate, bound, slack = st["lyapunov_rate"][ran], st["lyapunov_bound"][ran], st["slack"][ran]
        tol = CLF_TOLERANCE * np.maximum(1.0, np.maximum(np.abs(rate), np.abs(bound)))
        out["clf_constraint_violations"] = int((rate > bound + slack + tol).sum())
        out["max_slack"] = _max(slack)
    return out


# ---- entry points -------------------------------------------------------------------------------
def _clean(value: Any) -> Any:
    """numpy -> Python; NaN/inf -> None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def run_metrics(run: RunData) -> dict[str, Any]:
    """Every metric of :data:`METRICS` plus labels, message_counts and qp_status_counts."""
    contact = contact_ground_truth(run)
    cable = collided_cable(run, contact)
    out: dict[str, Any] = {
        "label": run.label,
        "scenario": run.scenario,
        "controller": run.controller,
        "management": run.management,
        "mode": run.options.get("mode"),
        "run_dir": str(run.run_dir),
        "duration_s": float(run.state.t[-1]) if len(run.state) else None,
        "contact_source": contact.source,
        "contact_onset_s": contact.onset,
        "contact_end_s": contact.end,
        "collided_cable": cable,
        "wrapped_cables": " ".join(str(c) for c in contact.wrapped_cables) or None,
    }
    out.update(_tracking_metrics(run, contact))
    out.update(_tension_metrics(run, contact, cable))
    out.update(_violation_metrics(run))
    out.update(_detection_metrics(run, contact, cable))
    out.update(sensing_metrics(run))
    out.update(_solver_metrics(run))
    out["message_counts"] = dict(sorted(run.counts.items()))
    missing = [k for k in METRIC_KEYS if k not in out]
    assert not missing, f"metrics not computed: {missing}"  # programming error, not data
    return _clean(out)


def compute_run_metrics(run_dir: Path) -> dict:
    """Metrics of one run directory (JSON-serialisable; see :data:`METRICS`)."""
    return run_metrics(load_run(run_dir))
