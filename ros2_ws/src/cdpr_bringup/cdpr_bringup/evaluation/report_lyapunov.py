"""Report figures of the Lyapunov evidence measured along each recorded run (issue 12).

For every run with a CLF controller (and the PID runs, whose V_eps is logged for comparison):
V_eps and its rate from the recorded /cdpr/state and /cdpr/reference (finite differences between
samples), the output-acceleration disturbance d_hat estimated from the data (state + applied
tensions, cdpr_control.lyapunov_evidence), the ISS comparison bound it implies, and the margin of
the CLF row from the model terms the controller published (bound + slack - LHS) instead of the
two overlapping curves. The RES-CLF (eps, eps_bar, q, r) is the bundled control.yaml's for the
run's controller.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import is_clf, match_stamps

GUARANTEE_TEXT = (
    "What the guarantee covers: along the continuous error chain with the disturbance d lumped on the output "
    "acceleration, the CLF row (model terms, satisfied at each tick without slack) gives V_dot <= -(c3/eps) V + "
    "(eps_bar/4)|d|^2, i.e. V below the comparison bound V_bar driven by the measured |d_hat|^2. It does not cover "
    "the zero-order hold between ticks (the row holds at t_k only), ticks where the slack is positive (bounds "
    "saturated), measurement noise, or the finite-difference error of d_hat; where V exceeds V_bar on the "
    "recorded data, one of these is the reason."
)


def run_evidence(run) -> Any | None:
    """LyapunovEvidence of one report Run (None when state, reference or tensions are missing)."""
    from cdpr_control.controllers import ControlConfigError, load_control_config, make_controller
    from cdpr_control.lyapunov_evidence import lyapunov_evidence
    from cdpr_model.scenario import load_scenario

    data = run.data
    st, ref, cab = data.state, data.reference, data.cable_states
    if st.empty or ref.empty or cab.empty:
        return None
    try:
        scenario = load_scenario(data.scenario)
        robot = scenario.robot
        controller = make_controller(data.controller, robot, load_control_config(None), scenario.control_period)
    except (ControlConfigError, ValueError, OSError):
        return None
    i_ref, i_st = match_stamps(ref.stamp_ns, st.stamp_ns)
    if i_ref.size < 3:
        return None
    stamps = ref.stamp_ns[i_ref]
    i_cab_src, i_cab = match_stamps(stamps, cab.stamp_ns)
    keep = np.zeros(stamps.size, bool)
    keep[i_cab_src] = True
    i_ref, i_st = i_ref[keep], i_st[keep]
    # tensions held over [t_k, t_k+1]: the applied value reported at t_k+1 (zero-order hold)
    tensions = np.vstack((cab["tension"][i_cab][1:], cab["tension"][i_cab][-1:]))
    states = np.hstack((st["pose"][i_st], st["twist"][i_st]))
    epsilon_bar = getattr(getattr(controller, "gains", None), "epsilon_bar", None)
    return lyapunov_evidence(
        controller.clf, epsilon_bar, robot, ref.t[i_ref], states, ref["pose"][i_ref], ref["velocity"][i_ref], tensions
    )


def fig_lyapunov_evidence(runs: Sequence, figure, mark_events):
    """Per run: V vs ISS bound (log), measured V_dot vs model LHS (symlog), |d_hat|."""
    chosen = [(r, run_evidence(r)) for r in runs]
    chosen = [(r, e) for r, e in chosen if e is not None]
    fig, axes = figure(max(len(chosen), 1), 3, width=14.0, height=2.8, sharex=False)
    if not chosen:
        axes[0, 0].text(0.5, 0.5, "no run with state, reference and cable tensions", ha="center", va="center")
        return fig
    for row, (run, ev) in zip(axes, chosen):
        ok = ev.value > 0
        row[0].semilogy(ev.time[ok], ev.value[ok], color=run.color, lw=1.2, label="V_eps measured")
        if np.isfinite(ev.iss_bound).any():
            row[0].semilogy(ev.time, ev.iss_bound, "k--", lw=1.0, label="ISS bound V_bar(|d_hat|)")
            held = 100.0 * float(np.mean(ev.bound_respected))
            late = ev.time >= ev.time[0] + 0.5  # the first samples start from V_bar_0 = V_0 ~ 0
            ratio = float(np.nanmax(ev.value[late] / np.where(ev.iss_bound[late] > 0, ev.iss_bound[late], np.nan)))
            row[0].set_title(
                f"{run.label}: V <= V_bar on {held:.0f} % of samples; max V/V_bar after 0.5 s = {ratio:.3g}", fontsize=8
            )
        else:
            row[0].set_title(f"{run.label}: no ISS term (no bound)", fontsize=8)
        row[1].plot(ev.time, ev.rate, color=run.color, lw=1.0, label="dV/dt measured (finite diff.)")
        st = run.data.status
        if not st.empty:
            row[1].plot(st.t, st["lyapunov_rate"], color="0.4", lw=0.8, ls=":", label="model L_FV + L_GV b")
            if is_clf(run.data):
                margin = st["lyapunov_bound"] + st["slack"] - st["lyapunov_rate"]
                row[2].plot(st.t, margin, color="0.3", lw=0.8, label="CLF row margin (bound + slack - LHS) [1/s]")
        row[1].set_yscale("symlog", linthresh=1e-2)
        row[2].plot(ev.time, ev.disturbance_norm, color=run.color, lw=1.0, label="|d_hat| [m/s^2, rad/s^2]")
        row[2].set_yscale("symlog", linthresh=1e-2)
        for ax in row:
            mark_events(ax, [run])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6, loc="upper left")
            ax.set_xlabel("t [s]")
    return fig


PAPER_SET = ("res_iss_clf_qp", "clf_qp", "pid")
MATCHED_SET = ("res_iss_clf_qp", "clf_qp_matched", "pid_matched", "res_iss_clf_qp_do")
COMPARISON_KEYS = (
    ("rms_position_error_mm", "RMS pos. error [mm]"),
    ("max_position_error_mm", "max pos. error [mm]"),
    ("max_orientation_error_deg", "max orient. error [deg]"),
    ("peak_obstacle_force_n", "peak arm force [N]"),
    ("applied_max_excess_n", "applied max excess [N]"),
)


def _comparison_table(runs: Sequence, names: Sequence[str], title: str) -> str:
    import html

    rows = [r for r in runs if r.data.controller in names and r.data.management]
    rows.sort(key=lambda r: (r.data.scenario, names.index(r.data.controller)))
    if not rows:
        return f"<p class='muted'>{html.escape(title)}: no managed runs of {', '.join(names)}.</p>"
    head = "<tr><th>run</th>" + "".join(f"<th>{html.escape(label)}</th>" for _, label in COMPARISON_KEYS) + "</tr>"
    body = []
    for r in rows:
        cells = []
        for key, _ in COMPARISON_KEYS:
            v = r.metrics.get(key)
            cells.append("–" if v is None else f"{v:.3g}" if isinstance(v, float) else html.escape(str(v)))
        body.append(f"<tr><td>{html.escape(r.label)}</td>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return f"<div><h3>{html.escape(title)}</h3><table>{head}{''.join(body)}</table></div>"


def comparison_section(runs: Sequence) -> str:
    """Two tables side by side: the controllers as in the paper, and at matched bandwidth (same w_n and
    zeta per axis as RES-ISS-CLF-QP, `cdpr gains`), so that what differs is the method, not the gains."""
    return (
        "<h2>Comparisons</h2><p class='muted'>Left: the controllers as configured in the paper (their "
        "effective stiffness differs: RES-ISS-CLF-QP 21.4 1/s^2, CLF-QP 2.4, PID 300; `cdpr gains`). Right: at "
        "matched bandwidth (clf_qp_matched, pid_matched: same natural frequency and damping ratio as "
        "RES-ISS-CLF-QP) and RES-ISS-CLF-QP with the disturbance observer.</p>"
        "<div style='display:flex;gap:2em;flex-wrap:wrap'>"
        + _comparison_table(runs, PAPER_SET, "As in the paper")
        + _comparison_table(runs, MATCHED_SET, "Matched bandwidth")
        + "</div>"
    )
