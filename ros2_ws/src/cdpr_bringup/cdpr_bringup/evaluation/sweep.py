"""The eps x eps_bar sweep on the in-process runner (cdpr_bringup.evaluation.inprocess, shared with the campaign).

:func:`closed_loop_metrics`: a scenario plus a controller configuration -> the metrics.py dict of the
run (the same numbers `cdpr run` writes to metrics.json) plus the label and effective gains. :func:`run_sweep` evaluates
eps in {1, 0.5, 0.3, 0.2, 0.1} x eps_bar in {none, 1.7, 0.5}, each RES-(ISS-)CLF-QP with its
matched PID (pid_matched: same w_n and zeta per axis, cdpr_control.variants), and
:func:`sweep_figure` plots tracking error vs peak arm force vs tension rate.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from cdpr_control.controllers import ControlConfig, load_control_config
from cdpr_control.gains import analytic_gains
from cdpr_model.scenario import Scenario, load_scenario
from cdpr_sim.simulator import PlantConfig

from .inprocess import LoopSpec, run_loop, supervisor_limited
from .metrics import run_metrics

SWEEP_EPSILONS = (1.0, 0.5, 0.3, 0.2, 0.1)
SWEEP_EPSILON_BARS: tuple[float | None, ...] = (None, 1.7, 0.5)


@dataclass(frozen=True)
class ControllerSpec:
    """A controller to run: name (any of cdpr_control.controllers.CONTROLLER_NAMES), and overrides of
    RES-ISS-CLF-QP's eps / eps_bar ('none' = no ISS term: the nominal CLF-QP at that eps) applied to
    control.yaml before the controller (and the matched baselines derived from it) is built."""

    name: str = "res_iss_clf_qp"
    epsilon: float | None = None
    epsilon_bar: float | str | None = None  # None: keep control.yaml; "none": no ISS term
    observer_bandwidth: float | None = None

    def config(self, base: ControlConfig) -> ControlConfig:
        gains = base.res_iss_clf_qp
        if self.epsilon is not None:
            gains = replace(gains, epsilon=float(self.epsilon))
        if self.epsilon_bar == "none":
            gains = replace(gains, epsilon_bar=None)
        elif self.epsilon_bar is not None:
            gains = replace(gains, epsilon_bar=float(self.epsilon_bar))
        config = replace(base, res_iss_clf_qp=gains)
        if self.observer_bandwidth is not None:
            config = replace(config, observer_bandwidth=float(self.observer_bandwidth))
        return config

    def label(self) -> dict[str, Any]:
        return {
            "controller": self.name,
            "epsilon": self.epsilon,
            "epsilon_bar": self.epsilon_bar if self.epsilon_bar != "none" else None,
        }


def closed_loop_metrics(
    scenario: Scenario | str,
    spec: ControllerSpec = ControllerSpec(),
    management: bool = True,
    plant_config: PlantConfig = PlantConfig(),
    base_config: ControlConfig | None = None,
    duration: float | None = None,
) -> dict[str, Any]:
    """One sweep row: the in-process run's metrics (:func:`cdpr_bringup.evaluation.inprocess.run_scenario`,
    the metrics.py dict of `cdpr run`: rms/max_position_error_mm, max_orientation_error_deg,
    peak_obstacle_force_n, rms_tension_rate_n_per_s, applied_max_excess_n, ...), the spec's label and
    the analytic effective gains of the controller along x (stiffness, damping, natural_frequency,
    damping_ratio; cdpr_control.gains). ``duration`` [s] None = the whole scenario."""
    scenario = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
    config = spec.config(base_config if base_config is not None else load_control_config(None))
    steps = None if duration is None else int(round(duration / scenario.plant_period))
    loop, data = run_loop(scenario, LoopSpec(spec.name, management, config, plant_config, steps=steps))
    metrics = run_metrics(data)
    gains = analytic_gains(loop.controller, config)
    out = dict(metrics)
    out.update(spec.label())
    out.update(
        {
            "scenario": scenario.name,
            "management": management,
            "supervisor_limited": supervisor_limited(data),
            "stiffness": float(gains.stiffness[0]),
            "damping": float(gains.damping[0]),
            "natural_frequency": float(gains.natural_frequency[0]),
            "damping_ratio": float(gains.damping_ratio[0]),
        }
    )
    return out


def sweep_specs(
    epsilons: Iterable[float] = SWEEP_EPSILONS, epsilon_bars: Iterable[float | None] = SWEEP_EPSILON_BARS
) -> list[ControllerSpec]:
    """RES-(ISS-)CLF-QP and its pid_matched for every (eps, eps_bar)."""
    specs = []
    for eps in epsilons:
        for eps_bar in epsilon_bars:
            bar = "none" if eps_bar is None else eps_bar
            specs += [ControllerSpec("res_iss_clf_qp", eps, bar), ControllerSpec("pid_matched", eps, bar)]
    return specs


def run_sweep(
    scenario: str = "reference",
    management: bool = True,
    specs: list[ControllerSpec] | None = None,
    duration: float | None = None,
    progress=None,
) -> list[dict[str, Any]]:
    """closed_loop_metrics for every spec (sequential, in process)."""
    rows = []
    for spec in specs if specs is not None else sweep_specs():
        row = closed_loop_metrics(scenario, spec, management, duration=duration)
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows


def sweep_figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Two panels: max position error vs peak arm force, and vs RMS tension rate; marker = controller,
    colour = eps, label eps_bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    eps_values = sorted({r["epsilon"] for r in rows})
    cmap = plt.get_cmap("viridis")
    markers = {None: "o", 1.7: "s", 0.5: "^"}
    for r in rows:
        colour = cmap(eps_values.index(r["epsilon"]) / max(len(eps_values) - 1, 1))
        filled = r["controller"] != "pid_matched"
        kw = dict(
            marker=markers.get(r["epsilon_bar"], "D"), s=45, edgecolors=colour, facecolors=colour if filled else "none"
        )
        axes[0].scatter(r["peak_obstacle_force_n"], r["max_position_error_mm"], **kw)
        axes[1].scatter(r["rms_tension_rate_n_per_s"], r["max_position_error_mm"], **kw)
    axes[0].set_xlabel("peak force on the arm [N]")
    axes[1].set_xlabel("RMS tension rate [N/s]")
    for ax in axes:
        ax.set_ylabel("max position error [mm]")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    handles = [plt.Line2D([], [], marker=m, ls="", color="k", label=f"eps_bar={b}") for b, m in markers.items()]
    handles += [
        plt.Line2D([], [], marker="o", ls="", color=cmap(i / max(len(eps_values) - 1, 1)), label=f"eps={e:g}")
        for i, e in enumerate(eps_values)
    ]
    handles += [plt.Line2D([], [], marker="o", ls="", mfc="none", color="k", label="pid_matched (open)")]
    axes[1].legend(handles=handles, fontsize=8, loc="best")
    fig.suptitle("RES-(ISS-)CLF-QP (filled) vs matched PID (open): error vs arm force vs chattering")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_sweep(rows: list[dict[str, Any]], out_dir: Path) -> tuple[Path, Path]:
    """sweep.json and sweep.png in out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    data = out_dir / "sweep.json"
    data.write_text(json.dumps(rows, indent=1))
    return data, sweep_figure(rows, out_dir / "sweep.png")
