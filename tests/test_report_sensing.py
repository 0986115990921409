"""The report per sensing mode (issue 13): real lockstep node runs of the reference scenario under
`--sensing realistic` and `realistic_tracker` (state_estimator + detector on the estimate), cut at
5.5 s (contact onset ~4.64 s), evaluated from their bags.

Checked against numpy computations on the bag's own messages (read here with rosbags, not through
cdpr_bringup.evaluation.metrics): the tracking error is the plant's truth (sim/state) minus the
reference, not the controller's error of the estimate; the estimator error is state minus
sim/state by stamp; the detection is the first CABLE message of /cdpr/collision; the ambiguous
cables are what the detector put on /diagnostics. The report's Sensing section shows them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shared_run import shared_run

pytest.importorskip("rclpy")
from rclpy.serialization import deserialize_message

from cdpr_bringup.evaluation import report as report_module
from cdpr_bringup.evaluation.metrics import compute_run_metrics
from cdpr_bringup.evaluation.report import build_report
from cdpr_bringup.tools.bagio import read_bag
from cdpr_bringup.tools.topic_tools import message_class

pytestmark = [pytest.mark.ros, pytest.mark.slow]
DURATION_S = 5.5


def bag_messages(run_dir: Path) -> dict[str, list]:
    """topic -> deserialised messages in bag order."""
    out: dict[str, list] = {}
    for topic, msgtype, _t, raw in read_bag(run_dir / "bag"):
        out.setdefault(topic, []).append(deserialize_message(raw, message_class(msgtype)))
    return out


def stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def poses(msgs) -> dict[int, np.ndarray]:
    return {
        stamp(m): np.array(
            [m.pose.position.x, m.pose.position.y, m.pose.position.z, m.euler_zyx.x, m.euler_zyx.y, m.euler_zyx.z]
        )
        for m in msgs
    }


def reference_poses(msgs) -> dict[int, np.ndarray]:
    return {stamp(m): np.asarray(m.pose, float) for m in msgs}


@pytest.fixture(scope="module")
def sensed_runs(tmp_path_factory) -> dict[str, Path]:
    """sensing -> run directory; the realistic_tracker run is test_sensing_ros's lockstep run too,
    made once per session (tests/helpers/shared_run.py)."""
    sensings = ("realistic", "realistic_tracker")
    return {
        s: shared_run(tmp_path_factory, "reference", "--sensing", s, "--duration", str(DURATION_S)) for s in sensings
    }


@pytest.mark.parametrize("sensing", ["realistic", "realistic_tracker"])
def test_sensed_run_metrics_against_the_bag(sensed_runs, sensing):
    run_dir = sensed_runs[sensing]
    m = compute_run_metrics(run_dir)
    msgs = bag_messages(run_dir)
    assert m["sensing_mode"] == sensing
    assert "/cdpr/sim/state" in msgs and len(msgs["/cdpr/sim/state"]) == len(msgs["/cdpr/cable_states"])
    truth, state = poses(msgs["/cdpr/sim/state"]), poses(msgs["/cdpr/state"])
    ref = reference_poses(msgs["/cdpr/reference"])
    # tracking from the plant's truth: |p_truth - p_d| at every reference stamp with a truth sample
    common = sorted(set(ref) & set(truth))
    e_truth = np.array([np.linalg.norm(truth[k][:3] - ref[k][:3]) for k in common]) * 1e3
    assert m["error_source"] == "sim/state-reference"
    assert m["rms_position_error_mm"] == pytest.approx(float(np.sqrt(np.mean(e_truth**2))), rel=1e-9)
    # the estimator: |p_state - p_truth| by stamp
    both = sorted(set(state) & set(truth))
    assert len(both) >= 0.95 * len(truth)
    e_est = np.array([np.linalg.norm(state[k][:3] - truth[k][:3]) for k in both]) * 1e3
    assert m["estimator_rms_position_mm"] == pytest.approx(float(np.sqrt(np.mean(e_est**2))), rel=1e-9)
    assert m["estimator_rms_position_mm"] > 0.0
    # detection: the first CABLE collision message at or after the geometric onset (first wrapped step)
    wrapped = [stamp(w) for w in msgs["/cdpr/sim/wrap"] if any(w.wrapped)]
    assert wrapped, "the reference contact did not start within the run"
    onset = min(wrapped)
    flagged = [c for c in msgs["/cdpr/collision"] if c.in_collision and c.kind == 1 and stamp(c) >= onset]
    assert flagged, f"{sensing}: no cable detected after the onset at {onset * 1e-9:.2f} s"
    first = min(flagged, key=stamp)
    assert m["detection_latency_ms"] == pytest.approx((stamp(first) - onset) * 1e-6)
    assert m["identified_cable"] == first.cable
    assert m["collided_cable"] == 2
    # ambiguity reported by the detector itself on /diagnostics
    reported = {
        kv.value for d in msgs["/diagnostics"] for st in d.status for kv in st.values if kv.key == "ambiguous_cables"
    }
    cables = sorted({int(c) for v in reported for c in v.split() if c.isdigit()})
    assert m["ambiguous_cables"] == (" ".join(map(str, cables)) if cables else "none")
    if sensing == "realistic":  # FK only: cable 2 and 6 have the same length signature
        assert first.cable in (2, 6) and m["ambiguous_cables"] == str(8 - first.cable), m
    else:  # the tracker separates them
        assert first.cable == 2 and m["ambiguous_cables"] == "none", m
    print(
        sensing,
        {
            k: m[k]
            for k in (
                "estimator_rms_position_mm",
                "estimator_rms_orientation_deg",
                "rms_position_error_mm",
                "detection_latency_ms",
                "identified_cable",
                "ambiguous_cables",
            )
        },
    )


def test_report_sensing_section(sensed_runs, tmp_path, monkeypatch):
    monkeypatch.setattr(report_module, "VECTOR_FORMATS", ())  # PNG only: nothing here reads the figures
    html = build_report([sensed_runs["realistic"], sensed_runs["realistic_tracker"]], tmp_path / "report").read_text()
    assert 'id="sensing"' in html
    assert "--sensing realistic_tracker\n" in html and "--sensing realistic\n" in html  # how reproduced
    section = html[html.index('id="sensing"') :]
    section = section[: section.index("</table>")]
    for sensing in ("realistic", "realistic_tracker"):
        m = compute_run_metrics(sensed_runs[sensing])
        row = section[section.index(f'<td class="num">{sensing}</td>') :]
        row = row[: row.index("</tr>")]
        assert f"{m['estimator_rms_position_mm']:.4g}" in row and f"{m['detection_latency_ms']:.4g}" in row, row
        assert "sim/state-reference" in row and f">{m['ambiguous_cables']}<" in row, row
