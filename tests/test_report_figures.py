"""Report figures (issue 15): every figure also as SVG and PDF, the orientation-tracking figure,
and the inset near the lowered bound (its window against the run's own bound and tensions)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "helpers"))
pytest.importorskip("rclpy")


from cdpr_bringup.evaluation.report import FIGURES, bound_inset_window, fig_upper_bound, load_runs


def test_inset_window_of_a_synthetic_release():
    t = np.linspace(0.0, 10.0, 1001)
    upper = np.where((t > 4.0) & (t < 7.0), 1.0, 100.0)
    applied = np.where((t > 4.0) & (t < 7.0), 2.4, 30.0)
    t0, t1, y0, y1 = bound_inset_window(t, upper, t, applied)
    assert t0 == pytest.approx(4.01 - 0.3) and t1 == pytest.approx(6.99 + 0.3)
    assert y0 < 1.0 and 2.4 < y1 < 7.0  # the bound and the applied tension near it, not the 30 N around
    assert bound_inset_window(t, np.full_like(t, 100.0), t, applied) is None


def test_report_writes_vector_figures_orientation_and_inset(reference_run, reference_report):
    run, html = reference_run, reference_report  # shared (tests/conftest.py): report of reference + withdraw
    folder = html.parent / "figures"
    names = {spec.name for spec in FIGURES}
    assert "orientation" in names
    for name in names:
        assert (folder / f"{name}.svg").read_text().lstrip().startswith(("<?xml", "<svg")), name
        assert (folder / f"{name}.pdf").read_bytes().startswith(b"%PDF"), name
    (run_obj,) = load_runs([run.run_dir])
    fig = fig_upper_bound([run_obj])
    ax = fig.axes[0]
    insets = [child for child in ax.child_axes]
    assert len(insets) == 1
    inset = insets[0]
    cable = run_obj.metrics["collided_cable"]
    lowest = float(np.min(run_obj.data.bounds["upper"][:, cable - 1]))
    y0, y1 = inset.get_ylim()
    assert y0 < lowest < y1 and y1 - y0 < 20.0, (y0, y1, lowest)  # zoomed: the main axis spans ~100 N
    # the orientation figure draws the measured roll/pitch/yaw in degrees
    orientation = next(s for s in FIGURES if s.name == "orientation").make([run_obj])
    roll = orientation.axes[0].get_lines()[0].get_ydata()
    assert np.allclose(roll, np.degrees(run_obj.data.state["pose"][:, 3]))
