"""A realistic run directory without ROS nodes, for fast report/metrics tests.

:func:`make_run` runs the in-process closed loop (``cdpr_bringup.evaluation.closed_loop.ClosedLoop``: plant,
detector, tension manager, controller, allocator stepped like the lockstep ROS run) and writes
what the nodes would publish into ``<run_dir>/bag`` (real rclpy messages built with the
cdpr_common.messages helpers, serialised with ``rclpy.serialization.serialize_message``, written
with ``cdpr_bringup.tools.bagio.BagWriter``; log time = header stamp, as the lockstep recorder does),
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
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from cdpr_bringup.evaluation.closed_loop import ClosedLoop, LoopRecord
from cdpr_bringup.tools.bagio import BagWriter
from cdpr_collision.detector_node import detection_to_msg
from cdpr_common.messages import bounds_to_msg, ns_to_stamp, state_to_msg, tensions_to_msg, wrench_stamped_to_msg
from cdpr_control.controller_node import controller_status_msg, reference_msg
from cdpr_model.scenario import load_scenario
from cdpr_sim.plant_node import wrap_state_msg

NS_PER_S = 1_000_000_000


@dataclass
class Capture:
    """What the LoopRecord lacks, captured from the loop objects (one entry per call)."""

    measurements: list = field(default_factory=list)  # cdpr_sim Measurement per plant step
    snapshots: list = field(default_factory=list)  # WrapSnapshot per plant step
    external: list = field(default_factory=list)  # external wrench (6,) per plant step
    detections: list = field(default_factory=list)  # DetectionOutput per plant step
    bounds: list = field(default_factory=list)  # BoundsOutput per plant step
    outputs: list = field(default_factory=list)  # ControlOutput per control tick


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


def make_run(
    run_dir: Path | str,
    scenario: str = "reference",
    controller: str = "res_iss_clf_qp",
    management: bool = True,
    steps: int | None = None,
    write_config: bool = True,
) -> GeneratedRun:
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
            put("/cdpr/sim/wrap", "cdpr_msgs/msg/WrapState", stamp, wrap_state_msg(cap.snapshots[k], stamp))
            put(
                "/cdpr/sim/external_wrench",
                "geometry_msgs/msg/WrenchStamped",
                stamp,
                wrench_stamped_to_msg(cap.external[k], stamp),
            )
            put("/cdpr/collision", "cdpr_msgs/msg/CollisionEvent", stamp, detection_to_msg(det, stamp))
            cable, phase, sched = (bnd.cable, bnd.phase, bnd.schedule) if management else (0, 0, 0.0)
            put(
                "/cdpr/tension_bounds",
                "cdpr_msgs/msg/TensionBounds",
                stamp,
                bounds_to_msg(
                    robot.tension_min if not management else bnd.lower,
                    rec.upper[k],
                    stamp,
                    cable,
                    phase,
                    sched,
                    bool(bnd.limited_by_feasibility) and management,
                    float(bnd.feasible_limit) if management else 0.0,
                ),
            )
            if k % dec == 0:
                out = cap.outputs[tick]
                put(
                    "/cdpr/controller_status",
                    "cdpr_msgs/msg/ControllerStatus",
                    stamp,
                    controller_status_msg(loop.controller.name, out, stamp),
                )
                put(
                    "/cdpr/reference",
                    "cdpr_msgs/msg/PlatformReference",
                    stamp,
                    reference_msg(*loop.trajectory.sample(t), stamp),
                )
                put(
                    "/cdpr/wrench_cmd",
                    "geometry_msgs/msg/WrenchStamped",
                    stamp,
                    wrench_stamped_to_msg(out.wrench, stamp),
                )
                put(
                    "/cdpr/tension_cmd", "cdpr_msgs/msg/CableTensions", stamp, tensions_to_msg(rec.command[tick], stamp)
                )
                tick += 1
            if k % 10 == 0:
                put("/cdpr/markers", "visualization_msgs/msg/MarkerArray", stamp, MarkerArray())
            if k % 100 == 0 and k > 0:
                diag = DiagnosticArray()
                diag.header.stamp = ns_to_stamp(stamp)
                diag.status = [
                    DiagnosticStatus(
                        level=DiagnosticStatus.OK,
                        name="/cdpr/make_run",
                        message="ok",
                        values=[KeyValue(key="step", value=str(k))],
                    )
                ]
                put("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", stamp, diag)
        counts = {topic: n for (topic, _type), n in bag.counts.items()}
    if write_config:
        config = {
            "options": {
                "scenario": scenario,
                "controller": controller,
                "management": bool(management),
                "mode": "lockstep",
                "out": str(run_dir),
            },
            "scenario": {
                "name": spec.name,
                "rates": {"plant_hz": 1.0 / spec.plant_period, "control_hz": 1.0 / (spec.plant_period * dec)},
            },
            "generated_by": "tests/helpers/make_run.py (in-process closed loop, no ROS nodes)",
        }
        (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    assert tick == len(rec.tick_time) == len(cap.outputs)
    return GeneratedRun(run_dir, rec, cap, period_ns, dec, counts)
