"""`cdpr report`: figures, metrics table and a self-contained HTML page from run directories.

Everything is computed from each run's bag (``RUN/bag``) through :mod:`cdpr_bringup.evaluation.metrics`;
``RUN/config.yaml`` only provides labels and the reproduction command.

Output (default ``<parent of the first run>/report``):
- ``figures/*.png`` (matplotlib, Agg) and the same as ``.svg`` and ``.pdf``: the figures of docs/design.md §11
  (:data:`FIGURES`; the collided cable's bound with an inset near the lowered bound, orientation tracking);
- ``metrics.csv`` and ``metrics.md``: one row per run (label = scenario/controller/management);
- ``metrics.json``: the full metric dicts (with message counts and QP status counts);
- ``report.html``: one file with the figures embedded as base64 PNG (``data:`` URIs), the metrics
  table, the metric definitions and the commands that reproduce it. Plain HTML + CSS, no
  scripts, no external resources.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import shlex
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import (
    KIND_CABLE,
    KIND_PLATFORM,
    LABEL_KEYS,
    METRIC_KEYS,
    METRICS,
    RunData,
    RunDataError,
    is_clf,
    load_run,
    run_metrics,
    tracking_error,
)
from .report_lyapunov import GUARANTEE_TEXT, comparison_section, fig_lyapunov_evidence
from .report_sensing import sensing_section


class ReportError(RuntimeError):
    """A report that cannot be built; the message names the run directory and what is missing."""


@dataclass
class Run:
    """A loaded run with its metrics, display label and plot colour."""

    data: RunData
    metrics: dict
    label: str
    color: str


COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
CABLE_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")
DPI = 110
VECTOR_FORMATS = ("svg", "pdf")  # written next to every PNG


# ---- figure helpers -----------------------------------------------------------------------------
def _figure(rows: int = 1, cols: int = 1, width: float = 9.0, height: float = 3.2, sharex: bool = True):
    from matplotlib.figure import Figure  # Agg canvas, no pyplot global state

    fig = Figure(figsize=(width, height * rows), dpi=DPI, layout="constrained")
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def _mark_events(ax, runs: Sequence[Run]) -> None:
    """Contact onset (dashed) and detection (dotted) of every run, in the run's colour."""
    for run in runs:
        m = run.metrics
        if m.get("contact_onset_s") is not None:
            ax.axvline(m["contact_onset_s"], color=run.color, ls="--", lw=0.9, alpha=0.7)
        detected = (
            m.get("detection_time_s") if m.get("detection_time_s") is not None else m.get("platform_detection_time_s")
        )
        if detected is not None:
            ax.axvline(detected, color=run.color, ls=":", lw=1.2, alpha=0.9)
        if m.get("contact_end_s") is not None:
            ax.axvline(m["contact_end_s"], color=run.color, ls="-.", lw=0.8, alpha=0.6)


def _finish_stack(axes, runs: Sequence[Run], ylabels: Sequence[str]) -> None:
    """A column of time plots (axes (rows, 1)): events, y label and grid on each row, the time
    axis [s] under the last, the legend (runs and events) on the first."""
    for ax, ylabel in zip(axes[:, 0], ylabels, strict=True):
        _mark_events(ax, runs)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    _event_legend(axes[0, 0], runs)


def _event_legend(ax, runs: Sequence[Run], loc: str = "best") -> None:
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    if any(r.metrics.get("contact_onset_s") is not None for r in runs):
        handles.append(Line2D([], [], color="k", ls="--", lw=0.9))
        labels.append("contact onset (ground truth)")
    if any(
        r.metrics.get("detection_time_s") is not None or r.metrics.get("platform_detection_time_s") is not None
        for r in runs
    ):
        handles.append(Line2D([], [], color="k", ls=":", lw=1.2))
        labels.append("detection")
    if any(r.metrics.get("contact_end_s") is not None for r in runs):
        handles.append(Line2D([], [], color="k", ls="-.", lw=0.8))
        labels.append("contact end")
    if handles:
        ax.legend(handles, labels, fontsize=7, loc=loc)


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=10, color="0.4")


def _overlay_width(index: int, count: int) -> float:
    """Line width decreasing with the run index, so identical curves of several runs stay visible."""
    return 1.2 if count == 1 else 1.0 + 2.2 * (count - 1 - index) / (count - 1)


def _plot_cable(runs: Sequence[Run]) -> int | None:
    return next((r.metrics["collided_cable"] for r in runs if r.metrics.get("collided_cable")), None)


def fig_upper_bound(runs: Sequence[Run]):
    """Upper bound of the collided cable vs time (every run), its applied tension dotted."""
    fig, axes = _figure(1, 1, height=3.6)
    ax = axes[0, 0]
    common = _plot_cable(runs)
    drawn = False
    for i, run in enumerate(runs):
        cable = run.metrics.get("collided_cable") or common
        b = run.data.bounds
        if cable is None or b.empty or b["upper"].shape[1] < cable:
            continue
        ax.plot(
            b.t,
            b["upper"][:, cable - 1],
            color=run.color,
            lw=_overlay_width(i, len(runs)),
            label=f"{run.label}: upper bound cable {cable}",
        )
        cs = run.data.cable_states
        if not cs.empty and cs["tension"].shape[1] >= cable:
            ax.plot(
                cs.t,
                cs["tension"][:, cable - 1],
                color=run.color,
                lw=0.8,
                ls=(0, (1, 1)),
                alpha=0.8,
                label=f"{run.label}: applied tension",
            )
        drawn = True
    if not drawn:
        _no_data(ax, "no collided cable and no tension_bounds in these runs")
    else:
        _bound_inset(ax, runs, common)
    _mark_events(ax, runs)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tension [N]")
    ax.set_title(f"Upper bound of the collided cable (cable {common})" if common else "Upper bound")
    ax.grid(alpha=0.3)
    _event_legend(ax, runs)
    return fig


def bound_inset_window(t, upper, applied_t, applied, pad_s: float = 0.3) -> tuple[float, float, float, float] | None:
    """(t0, t1, y0, y1) of the zoom where the applied tension [N] comes closest to the lowered
    bound [N] (times [s]): the interval in which the bound is below its start value, padded, and
    a tension range around the lowest bound and the applied tension there; None when the bound
    never falls."""
    upper = np.asarray(upper, dtype=float)
    low = np.flatnonzero(upper < upper[0] - 1e-9) if upper.size else np.array([], dtype=int)
    if low.size == 0:
        return None
    t0, t1 = float(t[low[0]]) - pad_s, float(t[low[-1]]) + pad_s
    inside = (np.asarray(applied_t) >= t0) & (np.asarray(applied_t) <= t1)
    floor = float(np.min(upper[low]))
    values = np.concatenate(([floor], np.asarray(applied, dtype=float)[inside]))
    near = values[values <= floor + 5.0]  # the part of the applied tension near the bound
    y0, y1 = float(np.min(near)), float(np.max(near))
    margin = max(0.5, 0.15 * (y1 - y0))
    return t0, t1, y0 - margin, y1 + margin


def _bound_inset(ax, runs: Sequence[Run], common: int | None) -> None:
    """Inset: bound and applied tension near the bound (effects of ~1 N hidden on a 100 N axis)."""
    window = None
    for run in runs:
        cable = run.metrics.get("collided_cable") or common
        b, cs = run.data.bounds, run.data.cable_states
        if cable is None or b.empty or cs.empty or cs["tension"].shape[1] < cable:
            continue
        window = bound_inset_window(b.t, b["upper"][:, cable - 1], cs.t, cs["tension"][:, cable - 1])
        if window is not None:
            break
    if window is None:
        return
    t0, t1, y0, y1 = window
    inset = ax.inset_axes([0.07, 0.3, 0.4, 0.5])  # left: the bound is flat at tau_max there, legend right
    for line in list(ax.get_lines()):
        inset.plot(
            line.get_xdata(),
            line.get_ydata(),
            color=line.get_color(),
            lw=line.get_linewidth(),
            ls=line.get_linestyle(),
            alpha=line.get_alpha(),
        )
    inset.set_xlim(t0, t1)
    inset.set_ylim(y0, y1)
    inset.tick_params(labelsize=7)
    inset.grid(alpha=0.3)
    inset.set_title("near the lowered bound", fontsize=7)
    ax.indicate_inset_zoom(inset, edgecolor="0.4")


def fig_orientation(runs: Sequence[Run]):
    """Roll, pitch, yaw [deg] of every run vs the reference orientation."""
    fig, axes = _figure(3, 1, height=2.2)
    for i in range(3):
        ax = axes[i, 0]
        for j, run in enumerate(runs):
            s = run.data.state
            if s.empty or s["pose"].shape[1] < 6:
                continue
            ax.plot(
                s.t,
                np.degrees(s["pose"][:, 3 + i]),
                color=run.color,
                lw=_overlay_width(j, len(runs)),
                label=run.label if i == 0 else None,
            )
        refs = [r for r in runs if not r.data.reference.empty and r.data.reference["pose"].shape[1] >= 6]
        if refs:
            ref = refs[0].data.reference
            ax.plot(ref.t, np.degrees(ref["pose"][:, 3 + i]), "k--", lw=1.0, label="reference" if i == 0 else None)
    _finish_stack(axes, runs, [f"{name} [deg]" for name in ("roll", "pitch", "yaw")])
    axes[0, 0].set_title("Orientation tracking: ZYX angles of the platform vs the reference")
    return fig


def fig_tracking(runs: Sequence[Run]):
    """x, y, z of every run vs the reference (one dashed black line when all runs share it)."""
    fig, axes = _figure(3, 1, height=2.4)
    with_ref = [r for r in runs if not r.data.reference.empty]
    base = with_ref[0].data.reference if with_ref else None

    def same_as_base(ref) -> bool:
        return base is not None and ref["pose"].shape == base["pose"].shape and np.allclose(ref["pose"], base["pose"])

    for i in range(3):
        ax = axes[i, 0]
        for j, run in enumerate(runs):
            s = run.data.state
            ax.plot(
                s.t,
                s["pose"][:, i],
                color=run.color,
                lw=_overlay_width(j, len(runs)),
                label=run.label if i == 0 else None,
            )
            ref = run.data.reference
            if not ref.empty and ref is not base and not same_as_base(ref):
                ax.plot(
                    ref.t,
                    ref["pose"][:, i],
                    ls="--",
                    color=run.color,
                    lw=0.8,
                    alpha=0.8,
                    label=f"reference ({run.label})" if i == 0 else None,
                )
        if base is not None:
            ax.plot(base.t, base["pose"][:, i], "k--", lw=1.0, label="reference" if i == 0 else None)
    _finish_stack(axes, runs, [f"{name} [m]" for name in "xyz"])
    axes[0, 0].set_title("Tracking: platform position vs reference")
    return fig


def _error_runs(runs: Sequence[Run]) -> list[Run]:
    chosen = [r for r in runs if r.data.controller == "res_iss_clf_qp"]
    return (chosen or list(runs))[:4]


def fig_errors(runs: Sequence[Run]):
    """Position and orientation error components of the RES-ISS-CLF-QP runs (else every run)."""
    chosen = _error_runs(runs)
    fig, axes = _figure(2, len(chosen), width=max(9.0, 4.5 * len(chosen)), height=2.8)
    for j, run in enumerate(chosen):
        t, ep, eo, source = tracking_error(run.data)
        for c, name in enumerate("xyz"):
            axes[0, j].plot(t, ep[:, c] * 1e3, color=CABLE_COLORS[c], lw=1.1, label=f"e_{name}")
        for c, name in enumerate(("roll", "pitch", "yaw")):
            axes[1, j].plot(t, np.degrees(eo[:, c]), color=CABLE_COLORS[c], lw=1.1, label=f"e_{name}")
        for ax in axes[:, j]:
            _mark_events(ax, [run])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper left")
        axes[0, j].set_title(f"Errors {run.label}\n({source})", fontsize=9)
        axes[1, j].set_xlabel("t [s]")
    axes[0, 0].set_ylabel("position error [mm]")
    axes[1, 0].set_ylabel("orientation error [deg]")
    return fig


def _grid(n: int) -> tuple[int, int]:
    cols = 1 if n == 1 else 2
    return (n + cols - 1) // cols, cols


def fig_tensions(runs: Sequence[Run]):
    """Applied tensions of the 8 cables, one panel per run; the collided cable's bound dashed."""
    rows, cols = _grid(len(runs))
    fig, axes = _figure(rows, cols, width=9.0 if cols == 1 else 12.0, height=3.0, sharex=False)
    for ax in axes.flat[len(runs) :]:
        ax.set_visible(False)
    for ax, run in zip(axes.flat, runs):
        cs, b = run.data.cable_states, run.data.bounds
        cable = run.metrics.get("collided_cable")
        if cs.empty:
            _no_data(ax, "no /cdpr/cable_states")
        else:
            for i in range(cs["tension"].shape[1]):
                hit = cable == i + 1
                ax.plot(
                    cs.t,
                    cs["tension"][:, i],
                    color=CABLE_COLORS[i % len(CABLE_COLORS)],
                    lw=1.8 if hit else 0.9,
                    label=f"{i + 1}{' (collided)' if hit else ''}",
                )
        if not b.empty:
            ax.plot(b.t, b["lower"].min(axis=1), color="0.5", lw=0.7, ls="-")
            if cable is not None and b["upper"].shape[1] >= cable:
                ax.plot(b.t, b["upper"][:, cable - 1], "k--", lw=1.0, label=f"upper bound {cable}")
            top = np.nanmax(cs["tension"]) if not cs.empty else 100.0
            ax.set_ylim(0, min(float(np.nanmax(b["upper"])) * 1.02, max(top * 1.3, 10.0)))
        _mark_events(ax, [run])
        ax.set_title(run.label, fontsize=9)
        ax.set_ylabel("tension [N]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=5, loc="upper left", title="cable", title_fontsize=6)
    return fig


def fig_lyapunov(runs: Sequence[Run]):
    """V_eps of every controller (log scale)."""
    fig, axes = _figure(1, 1, height=3.6)
    ax = axes[0, 0]
    for run in runs:
        st = run.data.status
        v = st["lyapunov"]
        pos = v > 0
        if pos.any():
            name = str(st["controller"][0])
            ax.semilogy(
                st.t[pos],
                v[pos],
                color=run.color,
                lw=1.2,
                label=run.label if name in run.label else f"{run.label} ({name})",
            )
    _mark_events(ax, runs)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V_eps [-]")
    ax.set_title("Lyapunov function V_eps(eta) (controller_status.lyapunov; PID: logged for comparison)")
    ax.grid(alpha=0.3, which="both")
    _event_legend(ax, runs)
    return fig


def fig_clf_constraint(runs: Sequence[Run]):
    """CLF constraint: LHS (lyapunov_rate) vs its bound (+ slack), CLF controllers."""
    chosen = [r for r in runs if is_clf(r.data)]
    if not chosen:
        fig, axes = _figure(1, 1, height=2.0)
        _no_data(axes[0, 0], "no CLF-QP run (PID only): the CLF constraint is not enforced")
        axes[0, 0].set_axis_off()
        return fig
    rows, cols = _grid(len(chosen))
    fig, axes = _figure(rows, cols, width=9.0 if cols == 1 else 12.0, height=3.0, sharex=False)
    for ax in axes.flat[len(chosen) :]:
        ax.set_visible(False)
    for ax, run in zip(axes.flat, chosen):
        st = run.data.status
        margin = st["lyapunov_bound"] + st["slack"] - st["lyapunov_rate"]
        ax.plot(st.t, margin, color=run.color, lw=1.2, label="margin: bound + slack - LHS (>= 0: row holds)")
        if np.any(st["slack"] > 0):
            ax.plot(st.t, st["slack"], color="0.5", lw=0.8, ls=":", label="slack")
        ax.set_yscale("symlog", linthresh=1e-2)
        _mark_events(ax, [run])
        ax.set_title(run.label, fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("[1/s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    return fig


def fig_contact(runs: Sequence[Run]):
    """Force on the obstacle and detector output vs ground truth."""
    fig, axes = _figure(2, 1, height=2.6)
    for k, run in enumerate(runs):
        w, col = run.data.wrap, run.data.collision
        if not w.empty:
            axes[0, 0].plot(w.t, np.linalg.norm(w["obstacle_force"], axis=1), color=run.color, lw=1.2, label=run.label)
            axes[1, 0].fill_between(
                w.t, k, k + 0.4 * w["wrapped"].any(axis=1), step="post", color=run.color, alpha=0.25, lw=0
            )
        if not col.empty:
            cable_det = col["in_collision"] & (col["kind"] == KIND_CABLE)
            plat_det = col["in_collision"] & (col["kind"] == KIND_PLATFORM)
            axes[1, 0].step(col.t, k + 0.8 * cable_det, where="post", color=run.color, lw=1.2)
            if plat_det.any():
                axes[1, 0].step(col.t, k + 0.6 * plat_det, where="post", color=run.color, lw=0.9, ls="--")
    axes[0, 0].set_ylabel("|obstacle force| [N]")
    axes[0, 0].set_title("Contact: force of the cables on the obstacle; detection vs ground truth")
    axes[0, 0].grid(alpha=0.3)
    if runs:
        axes[0, 0].legend(fontsize=7, loc="upper left")
    axes[1, 0].set_yticks([k + 0.4 for k in range(len(runs))], [r.label for r in runs], fontsize=7)
    axes[1, 0].set_xlabel("t [s]  (shaded: a cable wrapped; solid step: CABLE detection; dashed: PLATFORM)")
    for ax in axes[:, 0]:
        _mark_events(ax, runs)
    return fig


@dataclass(frozen=True)
class FigureSpec:
    name: str
    title: str
    caption: str
    make: Callable[[Sequence[Run]], Any]


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "upper_bound",
        "Upper bound of the collided cable",
        "Managed upper bound (I - S(t)) tau_max of the collided cable from /cdpr/tension_bounds, every run "
        "(solid), with that cable's applied tension from /cdpr/cable_states (dotted).",
        fig_upper_bound,
    ),
    FigureSpec(
        "tracking",
        "Tracking of each controller",
        "Platform position x, y, z (/cdpr/state) against the reference (/cdpr/reference, dashed).",
        fig_tracking,
    ),
    FigureSpec(
        "orientation",
        "Orientation tracking",
        "Platform roll, pitch, yaw (/cdpr/state euler_zyx, degrees) against the reference orientation "
        "(/cdpr/reference, dashed).",
        fig_orientation,
    ),
    FigureSpec(
        "errors",
        "Errors of RES-ISS-CLF-QP",
        "Position (mm) and orientation (deg, ZYX) error components eta[0:6] of the RES-ISS-CLF-QP runs "
        "(every run when there is none).",
        fig_errors,
    ),
    FigureSpec(
        "tensions",
        "Cable tensions",
        "Applied tensions of every cable (/cdpr/cable_states effort), one panel per run; the collided "
        "cable thick, its upper bound dashed, tau_min grey.",
        fig_tensions,
    ),
    FigureSpec("lyapunov", "Lyapunov functions", "V_eps(eta) published by each controller (log scale).", fig_lyapunov),
    FigureSpec(
        "clf_constraint",
        "CLF constraint",
        "Margin of the CLF constraint, bound + slack - LHS (LHS = lyapunov_rate = L_FV + L_GV b at the chosen "
        "u, model terms), CLF controllers; symmetric log scale. The model terms hold by construction; the "
        "measured evidence is in the next figure.",
        fig_clf_constraint,
    ),
    FigureSpec(
        "lyapunov_evidence",
        "Lyapunov evidence measured along the recorded trajectory",
        "Left: V_eps from the recorded state and reference, against the ISS bound implied by the disturbance "
        "d_hat estimated from the data. Middle: its measured rate (finite differences) and the model's "
        "L_FV + L_GV b. Right: |d_hat| and the CLF row margin of the model terms (>= 0 when the row holds). "
        + GUARANTEE_TEXT,
        lambda runs: fig_lyapunov_evidence(runs, _figure, _mark_events),
    ),
    FigureSpec(
        "contact",
        "Contact and detection",
        "Norm of the force of the cables on the obstacle (/cdpr/sim/wrap) and the detector's output "
        "(/cdpr/collision) against the wrap ground truth.",
        fig_contact,
    ),
)


# ---- tables -------------------------------------------------------------------------------------
def format_value(key: str, value: Any, row: dict | None = None) -> str:
    """Display text of a metric value (4 significant digits; empty = not applicable)."""
    if key == "settling_time_s" and value is None and row is not None and row.get("settled") is False:
        return "not settled"
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _csv_value(value: Any) -> Any:
    return "" if value is None else value


def write_csv(rows: Sequence[dict], path: Path) -> Path:
    keys = LABEL_KEYS + METRIC_KEYS
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(keys)
        for row in rows:
            writer.writerow([_csv_value(row.get(k)) for k in keys])
    return path


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def write_markdown(rows: Sequence[dict], path: Path) -> Path:
    """One row per run; header = metric key [unit]; definitions below the table."""
    units = {d.key: d.unit for d in METRICS}
    header = ["label"] + [f"{k} [{units[k]}]" if units[k] != "-" else k for k in METRIC_KEYS]
    lines = ["# Metrics", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [row["label"]] + [format_value(k, row.get(k), row) for k in METRIC_KEYS]
        lines.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
    lines += ["", "## Definitions", "", "| metric | unit | definition |", "|---|---|---|"]
    lines += [f"| {d.key} | {d.unit} | {_md_cell(d.definition)} |" for d in METRICS]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---- HTML ---------------------------------------------------------------------------------------
CSS = """
body { font-family: DejaVu Sans, Arial, Helvetica, sans-serif; margin: 24px auto; max-width: 1280px;
       color: #222; background: #fff; line-height: 1.4; padding: 0 16px; }
h1 { font-size: 1.6em; border-bottom: 2px solid #444; padding-bottom: 4px; }
h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #bbb; }
table { border-collapse: collapse; margin: 8px 0 16px 0; font-size: 0.82em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.group td { background: #fafafa; font-weight: bold; color: #555; }
figure { margin: 16px 0 28px 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.88em; color: #444; margin-top: 4px; }
pre { background: #f6f6f6; border: 1px solid #ddd; padding: 8px; overflow-x: auto; font-size: 0.85em; }
.wide { overflow-x: auto; }
.muted { color: #666; font-size: 0.88em; }
"""


def _esc(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _runs_table(runs: Sequence[Run]) -> str:
    head = (
        "<tr><th>label</th><th>run directory</th><th>scenario</th><th>controller</th><th>management</th>"
        "<th>mode</th><th>duration [s]</th><th>messages</th></tr>"
    )
    body = []
    for r in runs:
        m = r.metrics
        body.append(
            "<tr>"
            + "".join(
                f"<td>{_esc(v)}</td>"
                for v in (
                    r.label,
                    m["run_dir"],
                    m["scenario"],
                    m["controller"],
                    format_value("management", m["management"]),
                    m.get("mode") or "?",
                    format_value("duration_s", m["duration_s"]),
                    sum(m["message_counts"].values()),
                )
            )
            + "</tr>"
        )
    return f"<table>{head}{''.join(body)}</table>"


def _metrics_table(runs: Sequence[Run]) -> str:
    """Transposed for reading: one row per metric, one column per run (metrics.csv: row per run)."""
    head = "<tr><th>metric</th><th>unit</th>" + "".join(f"<th>{_esc(r.label)}</th>" for r in runs) + "</tr>"
    body, group = [], None
    for d in METRICS:
        if d.group != group:
            group = d.group
            body.append(f'<tr class="group"><td colspan="{len(runs) + 2}">{_esc(group)}</td></tr>')
        cells = "".join(
            f'<td class="num">{_esc(format_value(d.key, r.metrics.get(d.key), r.metrics))}</td>' for r in runs
        )
        body.append(f'<tr><td title="{_esc(d.definition)}">{_esc(d.key)}</td><td>{_esc(d.unit)}</td>{cells}</tr>')
    return f'<div class="wide"><table>{head}{"".join(body)}</table></div>'


def _definitions_table() -> str:
    rows = "".join(
        f"<tr><td>{_esc(d.key)}</td><td>{_esc(d.unit)}</td><td>{_esc(d.definition)}</td></tr>" for d in METRICS
    )
    return f"<table><tr><th>metric</th><th>unit</th><th>definition</th></tr>{rows}</table>"


def _counts_table(runs: Sequence[Run]) -> str:
    topics = sorted({t for r in runs for t in r.metrics["message_counts"]})
    head = "<tr><th>topic</th>" + "".join(f"<th>{_esc(r.label)}</th>" for r in runs) + "</tr>"
    body = "".join(
        "<tr><td>"
        + _esc(t)
        + "</td>"
        + "".join(f'<td class="num">{r.metrics["message_counts"].get(t, 0)}</td>' for r in runs)
        + "</tr>"
        for t in topics
    )
    return f'<div class="wide"><table>{head}{body}</table></div>'


def run_command(run: RunData) -> str:
    """The `cdpr run` command line that reproduces a run (from config.yaml options)."""
    o = run.options
    if not o:
        return f"# {run.run_dir}: no config.yaml; options unknown"
    args = [
        "python",
        "-m",
        "cdpr_bringup",
        "run",
        str(o.get("scenario", "reference")),
        "--controller",
        str(o.get("controller", "res_iss_clf_qp")),
        "--management",
        "on" if o.get("management", True) else "off",
        "--mode",
        str(o.get("mode", "lockstep")),
        "--out",
        str(o.get("out") or run.run_dir),
    ]
    if o.get("duration") is not None:
        args += ["--duration", str(o["duration"])]
    if o.get("sensing"):
        args += ["--sensing", str(o["sensing"])]
    for node, params in (o.get("node_params") or {}).items():
        for name, value in (params or {}).items():
            args += ["--param", f"{node}:{name}={json.dumps(value) if not isinstance(value, str) else value}"]
    line = " ".join(shlex.quote(a) for a in args)
    if run.config.get("generated_by"):
        line = f"# generated by {run.config['generated_by']}; the equivalent ROS run:\n{line}"
    return line


def _git_revision(path: Path) -> str | None:
    """Short HEAD revision of the checkout holding `path` (marked when tracked files changed); None
    outside git."""

    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True, timeout=5, check=False)

    try:
        out = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def _reproduce_section(runs: Sequence[Run], out: Path) -> str:
    lines = ["# from the repository root, with the environment of scripts/setup.sh", ". scripts/env.sh"]
    lines += [run_command(r.data) for r in runs]
    lines.append(
        " ".join(
            shlex.quote(a)
            for a in ["python", "-m", "cdpr_bringup", "report", *[str(r.data.run_dir) for r in runs], "--out", str(out)]
        )
    )
    revision = _git_revision(Path(__file__).resolve().parent)
    rev = f'<p class="muted">Source revision: {_esc(revision)}.</p>' if revision else ""
    return (
        f'<pre>{_esc(chr(10).join(lines))}</pre>{rev}<p class="muted">Metrics are computed only from each '
        "run's bag (RUN/bag) by cdpr_bringup.evaluation.metrics; <code>cdpr run</code> also writes them to "
        "RUN/metrics.json. Lockstep runs are deterministic apart from wall-clock fields (solve_time).</p>"
    )


def write_html(runs: Sequence[Run], figures: dict[str, Path], out: Path) -> Path:
    generated = datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    figs = []
    for spec in FIGURES:
        path = figures[spec.name]
        figs.append(
            f'<figure id="fig-{spec.name}"><h3>{_esc(spec.title)}</h3>'
            f'<img src="{_png_data_uri(path)}" alt="{_esc(spec.title)}">'
            f"<figcaption>{_esc(spec.caption)} Vertical lines: contact onset (dashed), detection "
            f"(dotted), contact end (dash-dot), in the run's colour.</figcaption></figure>"
        )
    doc = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>CDPR human-cable interaction: run report</title>
<style>{CSS}</style>
</head>
<body>
<h1>CDPR human–cable interaction: run report</h1>
<p class="muted">Generated {_esc(generated)} from {len(runs)} run(s). RES-ISS-CLF-QP vs CLF-QP vs PID-QP with
QP tension distribution and a time-varying upper bound on the collided cable (docs/design.md §11).</p>
<h2>Runs</h2>
{_runs_table(runs)}
<h2>Metrics</h2>
<p class="muted">One column per run (metrics.csv and metrics.md hold one row per run). "–" = not applicable
(e.g. no contact in the run). Definitions below.</p>
{_metrics_table(runs)}
{comparison_section(runs)}
{sensing_section(runs)}
<h2>Figures</h2>
{"".join(figs)}
<h2>Metric definitions</h2>
{_definitions_table()}
<h2>Message counts</h2>
{_counts_table(runs)}
<h2>How reproduced</h2>
{_reproduce_section(runs, out)}
</body>
</html>
"""
    path = out / "report.html"
    path.write_text(doc, encoding="utf-8")
    return path


# ---- entry point --------------------------------------------------------------------------------
def _unique_labels(datas: Sequence[RunData]) -> list[str]:
    """scenario/controller/management; duplicates get their directory (and, if still equal, #index)."""
    labels = [d.label for d in datas]
    out: list[str] = []
    for i, (label, data) in enumerate(zip(labels, datas)):
        if labels.count(label) > 1:
            label = f"{label} [{data.run_dir.parent.name}/{data.run_dir.name}]"
        if label in out:
            label = f"{label} #{i + 1}"
        out.append(label)
    return out


def load_runs(run_dirs: Sequence[Path | str]) -> list[Run]:
    """Load and evaluate every run; ReportError naming the first bad directory."""
    if not run_dirs:
        raise ReportError("no run directories given")
    datas = []
    for d in run_dirs:
        try:
            datas.append(load_run(Path(d)))
        except RunDataError as exc:
            raise ReportError(str(exc)) from exc
    labels = _unique_labels(datas)
    runs = []
    for i, (data, label) in enumerate(zip(datas, labels)):
        metrics = run_metrics(data)
        metrics["label"] = label
        runs.append(Run(data, metrics, label, COLORS[i % len(COLORS)]))
    return runs


def render_figures(runs: Sequence[Run], folder: Path) -> dict[str, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for spec in FIGURES:
        fig = spec.make(runs)
        path = folder / f"{spec.name}.png"
        fig.savefig(path, format="png", dpi=DPI)
        for fmt in VECTOR_FORMATS:  # for papers: the same figure as vector graphics
            fig.savefig(folder / f"{spec.name}.{fmt}", format=fmt)
        paths[spec.name] = path
    return paths


def build_report(run_dirs: list[Path], out: Path | None = None) -> Path:
    """Build figures, metrics.csv/.md/.json and report.html; returns the report.html path.

    ``out`` defaults to ``<parent of the first run>/report``. Raises :class:`ReportError` for a
    missing run directory, a run without bag/, an empty bag or a bag of another system.
    """
    runs = load_runs(run_dirs)
    out = Path(out) if out is not None else Path(run_dirs[0]).resolve().parent / "report"
    out.mkdir(parents=True, exist_ok=True)
    figures = render_figures(runs, out / "figures")
    rows = [r.metrics for r in runs]
    write_csv(rows, out / "metrics.csv")
    write_markdown(rows, out / "metrics.md")
    (out / "metrics.json").write_text(json.dumps(rows, indent=2, sort_keys=True))
    return write_html(runs, figures, out)
