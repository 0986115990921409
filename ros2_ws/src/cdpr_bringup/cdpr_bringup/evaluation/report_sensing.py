"""The report's sensing section (issue 13): per run, the sensing mode, the state estimator's error
against the plant's truth (sim/state, matched by stamp), the tracking error and where it comes from
(the plant's truth whenever the pose is estimated: the controller's own error would be the
estimate's), and the detection (latency after the geometric onset, identified cable, whether it is
the wrapped one, the cables the detector reported as indistinguishable, false alarms).

Values come from cdpr_bringup.evaluation.metrics (see its METRICS for the definitions); this module
only lays them out (HTML, no computation)."""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Any

COLUMNS = (  # (metric key, column heading)
    ("sensing_mode", "sensing"),
    ("estimator_rms_position_mm", "estimator RMS position [mm]"),
    ("estimator_rms_orientation_deg", "estimator RMS orientation [deg]"),
    ("error_source", "tracking error from"),
    ("rms_position_error_mm", "tracking RMS position [mm]"),
    ("rms_orientation_error_deg", "tracking RMS orientation [deg]"),
    ("detection_latency_ms", "detection latency [ms]"),
    ("identified_cable", "identified cable"),
    ("collided_cable", "wrapped cable (truth)"),
    ("identification_correct", "right cable"),
    ("ambiguous_cables", "ambiguous with"),
    ("false_alarm_events", "false alarms"),
    ("wrong_cable_steps", "wrong-cable steps"),
)


def sensing_rows(runs: Sequence[Any]) -> list[dict[str, Any]]:
    """One dict per run (label + COLUMNS keys), in run order."""
    return [{"label": r.label, **{key: r.metrics.get(key) for key, _ in COLUMNS}} for r in runs]


def sensing_section(runs: Sequence[Any]) -> str:
    """HTML section 'Sensing'; empty when every run has ideal sensing (nothing is estimated)."""
    from .report import format_value

    rows = sensing_rows(runs)
    if all((row["sensing_mode"] or "ideal") == "ideal" for row in rows):
        return ""
    esc = html.escape
    head = "<tr><th>run</th>" + "".join(f"<th>{esc(title)}</th>" for _, title in COLUMNS) + "</tr>"

    def cells(row: dict[str, Any]) -> str:
        return "".join(f'<td class="num">{esc(format_value(key, row[key], row))}</td>' for key, _ in COLUMNS)

    body = "".join(f"<tr><td>{esc(row['label'])}</td>{cells(row)}</tr>" for row in rows)
    return f"""<h2 id="sensing">Sensing: estimator and detection per sensing mode</h2>
<p class="muted">ideal: the controller and the detector see the plant's exact state. realistic: encoders and
winch tensions, the pose by FK (state_estimator); realistic_tracker: plus a motion-capture tracker. With an
estimated pose the tracking error is the plant's truth (sim/state) minus the reference, and the estimator's error
is its published state minus that truth, by stamp. "ambiguous with": cables whose length signature the detector
could not tell from the flagged one (FK only: the diagonal pairs (1,5), (2,6), (3,7), (4,8) of CRAFT).</p>
<div class="wide"><table>{head}{body}</table></div>
"""
