"""A realistic run directory without ROS nodes, for fast report/metrics tests.

:func:`make_run` runs the in-process closed loop (``cdpr_bringup.closed_loop.ClosedLoop``: plant,
detector, tension manager, controller, allocator stepped like the lockstep ROS run) and writes
what the nodes would publish into ``<run_dir>/bag`` (real rclpy messages built with the
cdpr_common.messages helpers, serialised with ``rclpy.serialization.serialize_message``, written
with ``cdpr_bringup.bagio.BagWriter``; log time = header stamp, as the lockstep recorder does),
plus ``<run_dir>/config.yaml`` with ``options: {scenario, controller, management, mode}`` and the
scenario's rates.

Besides the LoopRecord it captures, per plant step, the measurement (length rates), the wrap
ground truth (``plant.wrap_snapshot()``, which the loop itself does not call), the detector and
manager outputs, and per control tick the controller output (solve time, iterations) and the
reference derivatives, by wrapping the loop objects' methods. Not reproduced exactly as the
nodes publish them: markers (an empty MarkerArray every 10 steps), /diagnostics (one status per
second), and the stamps of topics a node may publish with a different timing in realtime mode.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from cdpr_bringup.bagio import BagWriter
from cdpr_bringup.closed_loop import ClosedLoop, LoopRecord
from cdpr_common.messages import (bounds_to_msg, ns_to_stamp, state_to_msg, tensions_to_msg, wrench_stamped_to_msg,
                                  wrench_to_msg)
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CollisionEvent, ControllerStatus, PlatformReference, WrapState

NS_PER_S = 1_000_000_000


@dataclass
class Capture:
    """What the LoopRecord lacks, captured from the loop objects (one entry per call)."""

    measurements: list = field(default_factory=list)   # cdpr_sim Measurement per plant step
    snapshots: list = field(default_factory=list)      # WrapSnapshot per plant step
    external: list = field(default_factory=list)       # external wrench (6,) per plant step
    detections: list = field(default_factory=list)     # DetectionOutput per plant step
    bounds: list = field(default_factory=list)         # BoundsOutput per plant step
    outputs: list = field(default_factory=list)        # ControlOutput per control tick


@dataclass
class GeneratedRun:
    run_dir: Path
    record: LoopRecord
    capture: Capture
    period_ns: int
    decimation: int
    messages: dict[str, int]


def _wrap_method(obj: Any, name: str, sink: list, extra=None) -> None:
    original = getattr(obj, name)

    def wrapper(*args, **kwargs):
        result = original(*args, **kwargs)
        sink.append(result)
        if extra is not None:
            extra(result)
        return result

    setattr(obj, name, wrapper)


def _instrument(loop: ClosedLoop) -> Capture:
    cap = Capture()
    plant = loop.plant

    def after_measure(_meas) -> None:
        cap.snapshots.append(plant.wrap_snapshot())
        cap.external.append(plant.external_wrench(plant.time))

    _wrap_method(plant, "measure", cap.measurements, after_measure)
    _wrap_method(loop.detector, "update", cap.detections)
    _wrap_method(loop.manager, "update", cap.bounds)
    _wrap_method(loop.controller, "compute", cap.outputs)
    return cap


def _time(seconds: float) -> Time:
    return ns_to_stamp(int(round(seconds * NS_PER_S)))


def _wrap_msg(snap, stamp: int) -> WrapState:
    g = snap.geometry
    msg = WrapState()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.wrapped = [bool(w) for w in g.wrapped]
    msg.wrapped_length = [float(v) for v in g.length]
    msg.straight_length = [float(v) for v in g.straight_length]
    msg.point_c = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in g.point_c]
    msg.point_d = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in g.point_d]
    f = snap.obstacle_force
    msg.obstacle_force.x, msg.obstacle_force.y, msg.obstacle_force.z = (float(c) for c in f)
    msg.obstacle_present = snap.obstacle is not None
    if snap.obstacle is not None:
        c = snap.obstacle.center
        msg.obstacle_pose.position.x, msg.obstacle_pose.position.y, msg.obstacle_pose.position.z = (float(v) for v in c)
    return msg


def _collision_msg(det, stamp: int) -> CollisionEvent:
    msg = CollisionEvent()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.in_collision = bool(det.in_collision)
    msg.cable, msg.kind = int(det.cable), int(det.kind)
    msg.onset, msg.end = _time(det.onset), _time(det.end)
    msg.residual = [float(v) for v in det.residual]
    msg.wrench_residual = [float(v) for v in det.wrench_residual]
    return msg


def _status_msg(name: str, out, stamp: int) -> ControllerStatus:
    msg = ControllerStatus()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.controller = name
    msg.lyapunov, msg.lyapunov_rate = float(out.lyapunov), float(out.lyapunov_rate)
    msg.lyapunov_bound, msg.slack = float(out.lyapunov_bound), float(out.slack)
    msg.error = [float(v) for v in out.error]
    msg.qp_status = int(out.qp_status)
    msg.solve_time = float(out.solve_time)
    msg.tension_proposal = [float(v) for v in out.tensions_proposal]
    msg.wrench = wrench_to_msg(out.wrench)
    msg.iterations = int(out.iterations)
    return msg


def _reference_msg(sample, stamp: int) -> PlatformReference:
    y_d, yd_dot, yd_ddot = sample
    msg = PlatformReference()
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "world"
    msg.pose = [float(v) for v in y_d]
    msg.velocity = [float(v) for v in yd_dot]
    msg.acceleration = [float(v) for v in yd_ddot]
    return msg


def make_run(run_dir: Path | str, scenario: str = "reference", controller: str = "res_iss_clf_qp",
             management: bool = True, steps: int | None = None, write_config: bool = True) -> GeneratedRun:
    """Run the closed loop and write run_dir/bag (+ config.yaml); returns the data used."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    spec = load_scenario(scenario)
    loop = ClosedLoop(spec, controller, management=management)
    cap = _instrument(loop)
    rec = loop.run(steps)
    robot = spec.robot
    period_ns, dec = loop.period_ns, spec.control_decimation
    names = [f"cable_{i + 1}" for i in range(robot.cable_count)]
    with BagWriter(run_dir / "bag", flush_period=-1) as bag:
        def put(topic: str, msgtype: str, stamp: int, msg) -> None:
            bag.write(topic, msgtype, stamp, serialize_message(msg))

        tick = 0
        for k, t in enumerate(rec.time):
            stamp = k * period_ns
            meas, det, bnd = cap.measurements[k], cap.detections[k], cap.bounds[k]
            put("/clock", "rosgraph_msgs/msg/Clock", stamp, Clock(clock=ns_to_stamp(stamp)))
            put("/cdpr/state", "cdpr_msgs/msg/PlatformState", stamp, state_to_msg(rec.state[k], stamp))
            js = JointState(name=names)
            js.header.stamp, js.header.frame_id = ns_to_stamp(stamp), "world"
            js.position = [float(v) for v in rec.lengths[k]]
            js.velocity = [float(v) for v in meas.length_rates]
            js.effort = [float(v) for v in meas.tensions]
            put("/cdpr/cable_states", "sensor_msgs/msg/JointState", stamp, js)
            put("/cdpr/sim/wrap", "cdpr_msgs/msg/WrapState", stamp, _wrap_msg(cap.snapshots[k], stamp))
            put("/cdpr/sim/external_wrench", "geometry_msgs/msg/WrenchStamped", stamp,
                wrench_stamped_to_msg(cap.external[k], stamp))
            put("/cdpr/collision", "cdpr_msgs/msg/CollisionEvent", stamp, _collision_msg(det, stamp))
            cable, phase, sched = (bnd.cable, bnd.phase, bnd.schedule) if management else (0, 0, 0.0)
            put("/cdpr/tension_bounds", "cdpr_msgs/msg/TensionBounds", stamp,
                bounds_to_msg(robot.tension_min if not management else bnd.lower, rec.upper[k], stamp, cable, phase,
                              sched, bool(bnd.limited_by_feasibility) and management,
                              float(bnd.feasible_limit) if management else 0.0))
            if k % dec == 0:
                out = cap.outputs[tick]
                put("/cdpr/controller_status", "cdpr_msgs/msg/ControllerStatus", stamp,
                    _status_msg(loop.controller.name, out, stamp))
                put("/cdpr/reference", "cdpr_msgs/msg/PlatformReference", stamp,
                    _reference_msg(loop.trajectory.sample(t), stamp))
                put("/cdpr/wrench_cmd", "geometry_msgs/msg/WrenchStamped", stamp, wrench_stamped_to_msg(out.wrench, stamp))
                put("/cdpr/tension_cmd", "cdpr_msgs/msg/CableTensions", stamp, tensions_to_msg(rec.command[tick], stamp))
                tick += 1
            if k % 10 == 0:
                put("/cdpr/markers", "visualization_msgs/msg/MarkerArray", stamp, MarkerArray())
            if k % 100 == 0 and k > 0:
                diag = DiagnosticArray()
                diag.header.stamp = ns_to_stamp(stamp)
                diag.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="/cdpr/make_run", message="ok",
                                                values=[KeyValue(key="step", value=str(k))])]
                put("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", stamp, diag)
        counts = {topic: n for (topic, _type), n in bag.counts.items()}
    if write_config:
        config = {"options": {"scenario": scenario, "controller": controller, "management": bool(management),
                              "mode": "lockstep", "out": str(run_dir)},
                  "scenario": {"name": spec.name, "rates": {"plant_hz": 1.0 / spec.plant_period,
                                                            "control_hz": 1.0 / (spec.plant_period * dec)}},
                  "generated_by": "tests/helpers/make_run.py (in-process closed loop, no ROS nodes)"}
        (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    assert tick == len(rec.tick_time) == len(cap.outputs)
    return GeneratedRun(run_dir, rec, cap, period_ns, dec, counts)
