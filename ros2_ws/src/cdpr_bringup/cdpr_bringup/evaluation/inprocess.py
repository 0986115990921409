"""The in-process runner: a scenario + controller -> the metrics dict of `cdpr run` (no ROS).

:func:`run_scenario` runs :class:`cdpr_bringup.evaluation.closed_loop.ClosedLoop` (equal to the
lockstep ROS run to 1e-9), records every topic of the contract that the metrics read, as the nodes
would publish it (:class:`TopicRecorder`), and evaluates them with
:func:`cdpr_bringup.evaluation.metrics.run_metrics`, the same function that `cdpr run` applies to the
bag: a campaign row, a sweep row and the metrics.json of the same run in ROS carry the same values
under the same names. Used by the campaign (cdpr_bringup.campaign.runner) and the eps x eps_bar
sweep (cdpr_bringup.evaluation.sweep).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cdpr_collision.bounds import ManagerConfig
from cdpr_control.controllers import ControlConfig
from cdpr_model.scenario import Scenario
from cdpr_model.timebase import NS_PER_S
from cdpr_sim.sensing import SensingConfig
from cdpr_sim.simulator import PlantConfig

from . import metrics as M
from .closed_loop import ClosedLoop


class TopicRecorder:
    """ClosedLoop observer: the fields of each topic the metrics decode, per plant step / tick."""

    def __init__(self, controller: str, estimated: bool = False) -> None:
        self.controller = controller
        self.estimated = estimated  # record the plant's truth as /cdpr/sim/state (the pose is estimated)
        self.front_end = None  # estimated pose: the loop's SensedFrontEnd (its detector's ambiguous pairs)
        self.ambiguous_seen: set[int] = set()
        self.ambiguous: list[str] = []  # per step, as the detector node reports it on /diagnostics
        self.step_ns: list[int] = []
        self.tick_ns: list[int] = []
        self.rows: dict[str, list] = {
            k: []
            for k in (
                "pose",
                "twist",
                "length",
                "velocity",
                "tension",
                "lower",
                "upper",
                "b_cable",
                "phase",
                "schedule",
                "limited",
                "feasible_limit",
                "in_collision",
                "c_cable",
                "kind",
                "onset_ns",
                "end_ns",
                "residual",
                "wrapped",
                "wrapped_length",
                "straight_length",
                "obstacle_force",
                "obstacle_present",
                "external",
                "y_d",
                "yd_dot",
                "yd_ddot",
                "wrench",
                "lyapunov",
                "lyapunov_rate",
                "lyapunov_bound",
                "slack",
                "error",
                "qp_status",
                "solve_time",
                "proposal",
                "iterations",
                "command",
                "truth",
            )
        }

    def on_step(self, t: float, meas, detection, bounds, lower, upper, plant) -> None:
        r = self.rows
        signature = None if self.front_end is None else self.front_end.detector.last_signature
        if signature is not None:  # the detector node's ambiguous_cables value: union over the run
            self.ambiguous_seen.update(signature.ambiguous)
            self.ambiguous.append(" ".join(map(str, sorted(self.ambiguous_seen))) or "none")
        self.step_ns.append(int(round(t * NS_PER_S)))
        r["pose"].append(meas.state[0:6])
        r["twist"].append(meas.state[6:12])
        r["length"].append(meas.lengths)
        r["velocity"].append(meas.length_rates)
        r["tension"].append(meas.tensions)
        r["lower"].append(bounds.lower)
        r["upper"].append(bounds.upper)
        r["b_cable"].append(bounds.cable)
        r["phase"].append(bounds.phase)
        r["schedule"].append(bounds.schedule)
        r["limited"].append(bounds.limited_by_feasibility)
        r["feasible_limit"].append(bounds.feasible_limit)
        r["in_collision"].append(detection.in_collision)
        r["c_cable"].append(detection.cable)
        r["kind"].append(detection.kind)
        r["onset_ns"].append(int(detection.onset))  # DetectionOutput stamps are ns
        r["end_ns"].append(int(detection.end))
        r["residual"].append(detection.residual)
        snap = plant.wrap_snapshot()
        r["wrapped"].append(np.asarray(snap.geometry.wrapped, bool))
        r["wrapped_length"].append(snap.geometry.length)
        r["straight_length"].append(snap.geometry.straight_length)
        r["obstacle_force"].append(snap.obstacle_force)
        r["obstacle_present"].append(snap.obstacle is not None)
        r["external"].append(plant.external_wrench(snap.time))
        if self.estimated:
            r["truth"].append(plant.state.copy())

    def on_tick(self, t: float, tick) -> None:
        r, step, out = self.rows, tick.step, tick.step.output
        self.tick_ns.append(int(round(t * NS_PER_S)))
        r["y_d"].append(step.y_d)
        r["yd_dot"].append(step.yd_dot)
        r["yd_ddot"].append(step.yd_ddot)
        r["wrench"].append(out.wrench)
        for key in ("lyapunov", "lyapunov_rate", "lyapunov_bound", "slack", "qp_status", "solve_time", "iterations"):
            r[key].append(getattr(out, key))
        r["error"].append(out.error)
        r["proposal"].append(out.tensions_proposal)
        r["command"].append(tick.tensions)

    def run_data(self, options: dict, control_hz: float) -> M.RunData:
        """The recorded topics as the :class:`cdpr_bringup.evaluation.metrics.RunData` a bag would decode to."""
        r = self.rows
        step_ns, tick_ns = np.asarray(self.step_ns, np.int64), np.asarray(self.tick_ns, np.int64)
        t0 = int(step_ns[0])
        a = lambda key, dtype=float: np.asarray(r[key], dtype=dtype)  # noqa: E731
        stack = lambda key, width=None: M._stack(r[key], width)  # noqa: E731
        step = lambda fields: M.Series(step_ns, (step_ns - t0) / NS_PER_S, fields)  # noqa: E731
        tick = lambda fields: M.Series(tick_ns, (tick_ns - t0) / NS_PER_S, fields)  # noqa: E731
        wrench_of = np.asarray(r["wrench"], float).reshape(-1, 6)
        series = {
            M.STATE: step({"pose": a("pose").reshape(-1, 6), "twist": a("twist").reshape(-1, 6)}),
            M.CABLE_STATES: step(
                {"length": stack("length"), "velocity": stack("velocity"), "tension": stack("tension")}
            ),
            M.BOUNDS: step(
                {
                    "lower": stack("lower"),
                    "upper": stack("upper"),
                    "cable": a("b_cable", int),
                    "phase": a("phase", int),
                    "schedule": a("schedule"),
                    "limited": a("limited", bool),
                    "feasible_limit": a("feasible_limit"),
                }
            ),
            M.COLLISION: step(
                {
                    "in_collision": a("in_collision", bool),
                    "cable": a("c_cable", int),
                    "kind": a("kind", int),
                    "onset_ns": a("onset_ns", np.int64),
                    "end_ns": a("end_ns", np.int64),
                    "residual": stack("residual"),
                }
            ),
            M.WRAP: step(
                {
                    "wrapped": M._stack(r["wrapped"], dtype=bool),
                    "wrapped_length": stack("wrapped_length"),
                    "straight_length": stack("straight_length"),
                    "obstacle_force": a("obstacle_force").reshape(-1, 3),
                    "obstacle_present": a("obstacle_present", bool),
                }
            ),
            M.EXTERNAL_WRENCH: step({"wrench": a("external").reshape(-1, 6)}),
            M.REFERENCE: tick(
                {"pose": stack("y_d", 6), "velocity": stack("yd_dot", 6), "acceleration": stack("yd_ddot", 6)}
            ),
            M.WRENCH_CMD: tick({"wrench": wrench_of}),
            M.TENSION_CMD: tick({"tension": stack("command")}),
            M.STATUS: tick(
                {
                    "controller": np.array([self.controller] * len(tick_ns), dtype=object),
                    "lyapunov": a("lyapunov"),
                    "lyapunov_rate": a("lyapunov_rate"),
                    "lyapunov_bound": a("lyapunov_bound"),
                    "slack": a("slack"),
                    "error": stack("error", 12),
                    "qp_status": a("qp_status", int),
                    "solve_time": a("solve_time"),
                    "tension_proposal": stack("proposal"),
                    "wrench": wrench_of,
                    "iterations": a("iterations", int),
                }
            ),
        }
        if self.ambiguous:
            diag_ns = step_ns[len(step_ns) - len(self.ambiguous) :]
            series[M.DIAGNOSTICS] = M.Series(
                diag_ns, (diag_ns - t0) / NS_PER_S, {"ambiguous": np.array(self.ambiguous, dtype=object)}
            )
        if self.estimated:
            truth = a("truth").reshape(-1, 12)
            series[M.SIM_STATE] = step({"pose": truth[:, 0:6], "twist": truth[:, 6:12]})
        counts = {topic: len(s) for topic, s in series.items()}
        config = {"options": options, "scenario": {"rates": {"control_hz": control_hz}}}
        return M.RunData(
            Path("<in-process>"),
            config,
            dict(options),
            t0,
            counts,
            {},
            series,
            int(series[M.CABLE_STATES]["tension"].shape[1]),
        )


@dataclass(frozen=True)
class LoopSpec:
    """What to run on a scenario in-process (the options of `cdpr run` that the loop reads).

    controller: a name of cdpr_control.controllers.CONTROLLERS; management: the tension manager
    lowers the bounds of a detected cable (as the manager node's `management`); control_config,
    manager_config: None = the bundled files; plant_config: the plant's RK4 substeps, winch lag and
    sensors; sensing: None = the scenario's `sensing` section (ideal when absent); steps: plant steps,
    None = the whole scenario."""

    controller: str = "res_iss_clf_qp"
    management: bool = True
    control_config: ControlConfig | None = None
    plant_config: PlantConfig = PlantConfig()
    manager_config: ManagerConfig | None = None
    sensing: SensingConfig | None = None
    steps: int | None = None


def run_loop(scenario: Scenario, spec: LoopSpec = LoopSpec()) -> tuple[ClosedLoop, M.RunData]:
    """Run the in-process closed loop; returns the loop (its controller, plant) and the recorded topics.

    The tension manager runs with ``spec.management`` in its config, as the manager node does."""
    manager = dataclasses.replace(spec.manager_config or ManagerConfig.load(None), management=bool(spec.management))
    loop = ClosedLoop(
        scenario,
        spec.controller,
        management=spec.management,
        plant_config=spec.plant_config,
        control_config=spec.control_config,
        manager_config=manager,
        sensing=spec.sensing,
    )
    recorder = TopicRecorder(spec.controller, estimated=loop.sensing.estimated)
    recorder.front_end = loop.front_end
    loop.observer = recorder
    loop.run(spec.steps, record=False)  # the recorder has every topic; no second copy in a LoopRecord
    options = {
        "scenario": scenario.name,
        "controller": spec.controller,
        "management": bool(spec.management),
        "mode": "in-process",
        "sensing": loop.sensing.mode,
    }
    return loop, recorder.run_data(options, scenario.control_rate)


def run_scenario(scenario: Scenario, spec: LoopSpec = LoopSpec()) -> dict[str, Any]:
    """Metrics dict (:data:`cdpr_bringup.evaluation.metrics.METRICS` keys, plus supervisor_limited) of
    one in-process closed-loop run (:func:`run_loop`)."""
    _, data = run_loop(scenario, spec)
    out = M.run_metrics(data)
    out["supervisor_limited"] = supervisor_limited(data)
    return out


def supervisor_limited(run: M.RunData) -> bool:
    """True when the feasibility supervisor limited a release (any tension_bounds message with
    limited_by_feasibility); works on a bag's RunData too."""
    return bool(run.bounds["limited"].any()) if not run.bounds.empty else False
