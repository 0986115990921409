"""Run metrics and the HTML report (cdpr_bringup.evaluation.metrics, cdpr_bringup.evaluation.report).

Run directories are produced without ROS nodes by tests/helpers/make_run.py (in-process closed
loop -> real messages -> MCAP bag). Metric values are checked against numpy computations on the
closed loop's own record (not on the bag), and against deliberately corrupted copies of a bag
(bound violations, false alarms, slow solves injected at known stamps). A last test runs the real
node stack (`python -m cdpr_bringup run free`) and builds the report from its directory.
"""

from __future__ import annotations

import base64
import csv
import importlib
import json
import math
import os
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "helpers"))

pytest.importorskip("rclpy")
from rclpy.serialization import deserialize_message, serialize_message

from cdpr_bringup.evaluation import report as report_module
from cdpr_bringup.evaluation.metrics import (
    LABEL_KEYS,
    METRIC_KEYS,
    METRICS,
    OSCILLATION_WINDOW_S,
    SETTLING_BAND_MM,
    compute_run_metrics,
    load_run,
)
from cdpr_bringup.evaluation.report import FIGURES, ReportError, build_report
from cdpr_bringup.tools.bagio import BagWriter, read_bag

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NS = 1_000_000_000


# ---- fixtures -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def runs_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def ref(reference_run):
    """reference scenario, RES-ISS-CLF-QP, managed (the paper's main run; shared, tests/conftest.py)."""
    return reference_run


@pytest.fixture(scope="module")
def withdraw(withdraw_run):
    """withdraw scenario (contact ends), PID, managed: end-of-collision and recovery (shared)."""
    return withdraw_run


@pytest.fixture(scope="module")
def ref_metrics(ref):
    return compute_run_metrics(ref.run_dir)


@pytest.fixture(scope="module")
def report_dir(reference_report):
    """The report of [ref, withdraw] (shared, tests/conftest.py)."""
    return reference_report.parent


def rewrite_bag(src: Path, dst: Path, edit) -> Path:
    """Copy run ``src`` to ``dst`` with every message passed through ``edit(topic, t_ns, msg)``
    (rclpy message, modified in place; return False to drop it)."""
    dst.mkdir(parents=True)
    if (src / "config.yaml").exists():
        shutil.copy(src / "config.yaml", dst / "config.yaml")
    classes: dict[str, type] = {}
    with BagWriter(dst / "bag", flush_period=-1) as writer:
        for topic, msgtype, t_ns, raw in read_bag(src / "bag"):
            if msgtype not in classes:
                pkg, _, name = msgtype.split("/")
                classes[msgtype] = getattr(importlib.import_module(f"{pkg}.msg"), name)
            msg = deserialize_message(raw, classes[msgtype])
            if edit(topic, t_ns, msg) is False:
                continue
            writer.write(topic, msgtype, t_ns, serialize_message(msg))
    return dst


def png_only(patch: pytest.MonkeyPatch) -> None:
    """Builds that assert nothing of the figure files write them as PNG only (no SVG and PDF
    copies: about 5 of a build's 8.5 s of CPU); the vector copies are checked on the session report
    (test_report_figures.py)."""
    patch.setattr(report_module, "VECTOR_FORMATS", ())


def step(t: float, period_ns: int) -> int:
    return int(round(t * NS / period_ns))


# ---- load_run -----------------------------------------------------------------------------------
def test_load_run_arrays(ref):
    run = load_run(ref.run_dir)
    rec = ref.record
    n, ticks = len(rec.time), len(rec.tick_time)
    assert run.label == "reference/res_iss_clf_qp/managed"
    assert run.cable_count == 8 and run.t0_ns == 0
    assert np.array_equal(run.state.stamp_ns, np.arange(n) * ref.period_ns)
    np.testing.assert_allclose(run.state.t, rec.time, atol=1e-12)
    np.testing.assert_array_equal(run.state["pose"], np.asarray(rec.state)[:, :6])
    np.testing.assert_array_equal(run.state["twist"], np.asarray(rec.state)[:, 6:])
    np.testing.assert_array_equal(run.cable_states["tension"], np.asarray(rec.applied))
    np.testing.assert_array_equal(run.status["error"], np.asarray(rec.error))
    np.testing.assert_array_equal(run.tension_cmd["tension"], np.asarray(rec.command))
    np.testing.assert_array_equal(run.bounds["upper"], np.asarray(rec.upper))
    np.testing.assert_array_equal(run.wrap["wrapped"], np.asarray(rec.wrapped))
    np.testing.assert_array_equal(run.collision["kind"], np.asarray(rec.collision_kind))
    np.testing.assert_array_equal(run.reference["pose"], np.asarray(rec.reference))
    assert len(run.status) == ticks and run.status["controller"][0] == "res_iss_clf_qp"
    assert run.counts == ref.messages


# ---- metrics vs independent computations ----------------------------------------------------------
def test_every_metric_present_and_json(ref_metrics):
    missing = [k for k in METRIC_KEYS + LABEL_KEYS if k not in ref_metrics]
    assert not missing
    text = json.dumps(ref_metrics, allow_nan=False)  # strict JSON: no NaN/inf
    assert json.loads(text) == ref_metrics
    assert len({d.key for d in METRICS}) == len(METRICS)
    assert all(d.unit and len(d.definition) > 20 for d in METRICS)
    assert ref_metrics["sensing_mode"] == "ideal"
    # the main run has a contact, a detection and a QP: these must all be defined
    for key in METRIC_KEYS:
        if key in (
            "contact_end_s",
            "platform_detection_time_s",
            "platform_detection_latency_ms",
            "collision_end_detected_s",
            "collision_end_latency_ms",
            "restoration_time_s",
            "estimator_rms_position_mm",
            "estimator_rms_orientation_deg",
            "ambiguous_cables",
        ):  # ideal sensing: no estimate, the detector reports no ambiguity
            assert ref_metrics[key] is None, key
        else:
            assert ref_metrics[key] is not None, key


def test_tracking_metrics_match_numpy(ref, ref_metrics):
    rec = ref.record
    t_tick = np.asarray(rec.tick_time)
    err = np.asarray(rec.error)
    ep = np.sqrt((err[:, 0:3] ** 2).sum(axis=1)) * 1e3
    eo = np.degrees(np.sqrt((err[:, 3:6] ** 2).sum(axis=1)))
    wrapped_any = np.asarray(rec.wrapped).any(axis=1)
    onset = rec.time[int(np.argmax(wrapped_any))]
    assert ref_metrics["contact_source"] == "wrap"
    assert ref_metrics["contact_onset_s"] == pytest.approx(onset, abs=1e-12)
    assert 4.4 < onset < 4.7  # docs/design.md §10: cable 2 meets the arm at about 4.56 s
    assert ref_metrics["collided_cable"] == 2 and ref_metrics["wrapped_cables"] == "2"
    after = t_tick >= onset
    expect = {
        "rms_position_error_mm": math.sqrt(np.mean(ep**2)),
        "max_position_error_mm": ep.max(),
        "rms_orientation_error_deg": math.sqrt(np.mean(eo**2)),
        "max_orientation_error_deg": eo.max(),
        "rms_position_error_after_contact_mm": math.sqrt(np.mean(ep[after] ** 2)),
        "max_position_error_after_contact_mm": ep[after].max(),
        "rms_orientation_error_after_contact_deg": math.sqrt(np.mean(eo[after] ** 2)),
        "max_orientation_error_after_contact_deg": eo[after].max(),
        "final_position_error_mm": ep[-1],
        "overshoot_mm": ep[after].max() - ep[after][0],
    }
    for key, value in expect.items():
        assert ref_metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # oscillation: sliding-window mean (a different implementation than the module's convolution)
    from numpy.lib.stride_tricks import sliding_window_view

    w = int(round(OSCILLATION_WINDOW_S / 0.02))
    ea = err[after, 0:3] * 1e3
    mean = sliding_window_view(ea, w, axis=0).mean(axis=-1)
    resid = ea[w // 2 : w // 2 + len(mean)] - mean
    assert ref_metrics["oscillation_mm"] == pytest.approx(math.sqrt(np.mean((resid**2).sum(axis=1))), rel=1e-9)
    # settling: scan backwards for the last sample outside the band
    ta, pa = t_tick[after], ep[after]
    last_out = max((i for i in range(len(pa)) if pa[i] > SETTLING_BAND_MM), default=None)
    assert pa[-1] <= SETTLING_BAND_MM  # this run settles (RES-ISS recovers from the contact)
    expected = 0.0 if last_out is None else ta[last_out + 1] - onset
    assert ref_metrics["settled"] is True
    assert ref_metrics["settling_time_s"] == pytest.approx(expected, abs=1e-9)


def test_tension_detection_solver_metrics_match_numpy(ref, ref_metrics):
    rec, cap = ref.record, ref.capture
    time = np.asarray(rec.time)
    onset = ref_metrics["contact_onset_s"]
    applied, command, upper = np.asarray(rec.applied), np.asarray(rec.command), np.asarray(rec.upper)
    t_tick = np.asarray(rec.tick_time)
    assert ref_metrics["peak_applied_tension_collided_n"] == pytest.approx(applied[time >= onset, 1].max(), rel=1e-12)
    assert ref_metrics["peak_commanded_tension_collided_n"] == pytest.approx(
        command[t_tick >= onset, 1].max(), rel=1e-12
    )
    assert ref_metrics["min_upper_bound_collided_n"] == pytest.approx(upper[:, 1].min())
    assert ref_metrics["min_upper_bound_collided_n"] == pytest.approx(1.0)  # released down to tau_min
    force = np.array([np.linalg.norm(s.obstacle_force) for s in cap.snapshots])
    assert ref_metrics["peak_obstacle_force_n"] == pytest.approx(force.max(), rel=1e-12) and force.max() > 0.5
    # detection
    inc, kind, cable = np.asarray(rec.in_collision), np.asarray(rec.collision_kind), np.asarray(rec.collision_cable)
    k = int(np.flatnonzero(inc & (kind == 1) & (time >= onset))[0])
    assert ref_metrics["detection_time_s"] == pytest.approx(time[k])
    assert ref_metrics["detection_latency_ms"] == pytest.approx((time[k] - onset) * 1e3)
    assert 0 < ref_metrics["detection_latency_ms"] <= 100.0  # prior work: detection within 100 ms
    assert ref_metrics["identified_cable"] == cable[k] == 2 and ref_metrics["identification_correct"] is True
    assert ref_metrics["false_alarm_steps"] == 0 and ref_metrics["false_alarm_events"] == 0
    assert ref_metrics["wrong_cable_steps"] == 0
    phases = np.array([b.phase for b in cap.bounds])
    r = int(np.flatnonzero((phases == 2) & (time >= time[k]))[0])
    assert ref_metrics["reduction_time_s"] == pytest.approx(time[r] - time[k])
    # commanded tensions inside the bounds of their stamp (independent comparison)
    ticks = np.arange(len(t_tick)) * ref.decimation
    lower = np.array([b.lower for b in cap.bounds])
    excess = np.maximum(command - upper[ticks], lower[ticks] - command)
    assert ref_metrics["commanded_violations"] == int((excess > 1e-6).sum()) == 0
    # applied vs same-stamp bounds (after the first command): the ZOH lag during the ramp
    sel = time > 0
    a_exc = np.maximum(applied[sel] - upper[sel], lower[sel] - applied[sel])
    assert ref_metrics["applied_violations"] == int((a_exc > 1e-6).sum())
    assert ref_metrics["applied_max_excess_n"] == pytest.approx(max(a_exc.max(), 0.0) if (a_exc > 1e-6).any() else 0.0)
    assert ref_metrics["applied_violations_held"] == 0
    # solver
    solve = np.array([o.solve_time for o in cap.outputs])
    assert ref_metrics["solve_time_median_ms"] == pytest.approx(np.median(solve) * 1e3, rel=1e-12)
    assert ref_metrics["solve_time_p99_ms"] == pytest.approx(np.percentile(solve, 99) * 1e3, rel=1e-12)
    assert ref_metrics["deadline_misses"] == int((solve > 0.02).sum())
    assert ref_metrics["control_period_ms"] == pytest.approx(20.0)
    assert ref_metrics["control_ticks"] == len(t_tick)
    rate, bound = np.asarray(rec.lyapunov_rate), np.asarray(rec.lyapunov_bound)
    slack = np.asarray(rec.slack)
    tol = 1e-6 * np.maximum(1, np.maximum(abs(rate), abs(bound)))
    assert ref_metrics["clf_constraint_violations"] == int((rate > bound + slack + tol).sum())
    assert ref_metrics["max_slack"] == pytest.approx(slack.max())
    assert ref_metrics["message_counts"] == dict(sorted(ref.messages.items()))


def test_end_of_collision_and_pid(withdraw):
    m = compute_run_metrics(withdraw.run_dir)
    rec, cap = withdraw.record, withdraw.capture
    time = np.asarray(rec.time)
    wrapped_any = np.asarray(rec.wrapped).any(axis=1)
    k0 = int(np.argmax(wrapped_any))
    k_end = k0 + int(np.argmax(~wrapped_any[k0:]))
    assert not wrapped_any[k_end] and time[k_end] < 9.0
    assert m["contact_end_s"] == pytest.approx(time[k_end])
    inc = np.asarray(rec.in_collision)
    k_det_end = k_end + int(np.argmax(~inc[k_end:]))
    assert m["collision_end_detected_s"] == pytest.approx(time[k_det_end])
    assert m["collision_end_latency_ms"] == pytest.approx((time[k_det_end] - time[k_end]) * 1e3)
    phases = np.array([b.phase for b in cap.bounds])
    k_nom = k_det_end + int(np.argmax(phases[k_det_end:] == 0))
    if phases[k_nom] == 0:
        assert m["restoration_time_s"] == pytest.approx(time[k_nom] - time[k_det_end])
    else:
        assert m["restoration_time_s"] is None
    # PID: no QP, so no solver statistics and no CLF constraint
    assert m["controller"] == "pid" and m["qp_status_counts"] == {"not_run": len(rec.tick_time)}
    for key in ("solve_time_median_ms", "solve_time_p99_ms", "clf_constraint_violations", "max_slack"):
        assert m[key] is None, key


def test_injected_faults_are_counted(ref, ref_metrics, runs_root):
    """Bound violations, false alarms, a wrong cable and slow solves injected at known stamps."""
    p = ref.period_ns
    cmd_up, cmd_low = step(1.0, p) * p, step(1.5, p) * p  # control ticks (multiples of 20 ms)
    applied_steps = {step(t, p) * p for t in (2.01, 2.02, 2.5, 3.0)}
    false_alarm = {step(1.0, p) * p + i * p for i in range(5)}
    det = ref_metrics["detection_time_s"]
    wrong = {step(det + 0.2, p) * p + i * p for i in range(3)}
    slow = {step(t, p) * p for t in (0.5, 1.0, 2.0)}
    src = load_run(ref.run_dir).bounds
    bounds = {int(s): (lo, up) for s, lo, up in zip(src.stamp_ns, src["lower"], src["upper"])}

    def edit(topic, t_ns, msg):
        if topic == "/cdpr/tension_cmd" and t_ns in (cmd_up, cmd_low):
            lower, upper = bounds[t_ns]
            tension = list(msg.tension)
            tension[2] = upper[2] + 5.0 if t_ns == cmd_up else lower[2] - 2.5
            msg.tension = tension
        elif topic == "/cdpr/cable_states" and t_ns in applied_steps:
            lower, upper = bounds[t_ns]
            effort = list(msg.effort)
            effort[4] = upper[4] + 7.0
            msg.effort = effort
        elif topic == "/cdpr/collision" and t_ns in false_alarm:
            msg.in_collision, msg.kind, msg.cable = True, 1, 5
        elif topic == "/cdpr/collision" and t_ns in wrong:
            assert msg.in_collision and msg.kind == 1
            msg.cable = 6
        elif topic == "/cdpr/controller_status" and t_ns in slow:
            msg.solve_time = 0.05

    faulty = rewrite_bag(ref.run_dir, runs_root / "faulty", edit)
    m = compute_run_metrics(faulty)
    base = ref_metrics
    assert m["commanded_violations"] == base["commanded_violations"] + 2
    assert m["commanded_max_excess_n"] == pytest.approx(5.0, abs=1e-9)
    assert m["applied_violations"] == base["applied_violations"] + 4
    assert m["applied_max_excess_n"] == pytest.approx(7.0, abs=1e-9)
    assert m["applied_violations_held"] == 4  # these are not explained by the hold lag
    assert m["false_alarm_steps"] == 5 and m["false_alarm_events"] == 1
    assert m["wrong_cable_steps"] == 3
    assert m["detection_latency_ms"] == pytest.approx(base["detection_latency_ms"])
    # solve_time is wall clock: on a busy machine a real tick at an injected stamp may already have
    # missed the 20 ms deadline, or a real solve may exceed the injected 50 ms
    status = load_run(ref.run_dir).status
    original = dict(zip(status.stamp_ns.tolist(), status["solve_time"].tolist()))
    newly_missed = sum(1 for t in slow if original[t] <= base["control_period_ms"] * 1e-3)
    assert m["deadline_misses"] == base["deadline_misses"] + newly_missed
    assert m["solve_time_max_ms"] == pytest.approx(max(50.0, base["solve_time_max_ms"]))
    # untouched metrics stay identical
    for key in ("rms_position_error_mm", "peak_obstacle_force_n", "settling_time_s", "oscillation_mm"):
        assert m[key] == base[key], key


def test_error_fallback_state_minus_reference(ref, ref_metrics, runs_root):
    """Without eta in controller_status the error is state - reference matched by stamp."""

    def edit(topic, _t, msg):
        if topic == "/cdpr/controller_status":
            msg.error = []

    m = compute_run_metrics(rewrite_bag(ref.run_dir, runs_root / "no_eta", edit))
    assert m["error_source"] == "state-reference"
    for key in ("rms_position_error_mm", "max_orientation_error_deg", "overshoot_mm"):
        assert m[key] == pytest.approx(ref_metrics[key], rel=1e-9, abs=1e-9), key


def test_config_absent_still_evaluates(ref, runs_root):
    bare = runs_root / "bare"
    bare.mkdir()
    shutil.copytree(ref.run_dir / "bag", bare / "bag")
    m = compute_run_metrics(bare)
    assert m["scenario"] == "?" and m["controller"] == "res_iss_clf_qp"  # from the status message
    assert m["control_period_ms"] == pytest.approx(20.0)  # from the stamps
    assert m["detection_latency_ms"] is not None


# ---- report -------------------------------------------------------------------------------------
class _Refs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for name, value in attrs:
            if name in ("src", "href", "srcset", "data", "poster", "action"):
                self.refs.append((tag, name, value or ""))


def test_report_files_and_figures(report_dir):
    for spec in FIGURES:
        path = report_dir / "figures" / f"{spec.name}.png"
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC), spec.name
        import matplotlib.image

        image = matplotlib.image.imread(path)
        assert image.shape[0] > 200 and image.shape[1] > 400, spec.name
        assert float(np.std(image[..., :3])) > 0.02, f"{spec.name} looks blank"
    for name in ("metrics.csv", "metrics.md", "metrics.json", "report.html"):
        assert (report_dir / name).stat().st_size > 0, name


def test_metrics_tables(report_dir, ref, withdraw):
    rows = list(csv.DictReader((report_dir / "metrics.csv").open()))
    assert [r["label"] for r in rows] == ["reference/res_iss_clf_qp/managed", "withdraw/pid/managed"]
    assert list(rows[0]) == list(LABEL_KEYS + METRIC_KEYS)
    for row, gen in zip(rows, (ref, withdraw)):
        m = compute_run_metrics(gen.run_dir)
        for key in METRIC_KEYS:
            value = m[key]
            if value is None:
                assert row[key] == "", key
            elif isinstance(value, bool):
                assert row[key] == str(value), key
            elif isinstance(value, (int, float)):
                assert float(row[key]) == pytest.approx(value, rel=1e-12), key
    md = (report_dir / "metrics.md").read_text().splitlines()
    table = [line for line in md if line.startswith("| ") and ("/managed" in line)]
    assert len(table) == 2
    header = next(line for line in md if line.startswith("| label"))
    assert header.count("|") == table[0].count("|") - table[0].count("\\|") == len(METRIC_KEYS) + 2
    assert "rms_position_error_mm [mm]" in header
    assert sum(line.startswith(f"| {d.key} |") for line in md for d in METRICS) == len(METRICS)
    assert len(json.loads((report_dir / "metrics.json").read_text())) == 2


def test_html_self_contained(report_dir, ref, withdraw):
    text = (report_dir / "report.html").read_text(encoding="utf-8")
    parser = _Refs()
    parser.feed(text)
    external = [r for r in parser.refs if not r[2].startswith("data:")]
    assert not external, external
    images = [r for r in parser.refs if r[0] == "img"]
    assert len(images) == len(FIGURES)
    for _tag, _name, uri in images:
        assert uri.startswith("data:image/png;base64,")
        assert base64.b64decode(uri.split(",", 1)[1]).startswith(PNG_MAGIC)
    assert "script" not in parser.tags and "link" not in parser.tags and "iframe" not in parser.tags
    lowered = text.lower()
    assert "http://" not in lowered and "https://" not in lowered and "@import" not in lowered
    for label in ("reference/res_iss_clf_qp/managed", "withdraw/pid/managed"):
        assert label in text
    for d in METRICS:
        assert f"<td>{d.key}</td>" in text, d.key
    assert "How reproduced" in text and "python -m cdpr_bringup report" in text
    assert f"--out {ref.run_dir}" in text and "--controller pid" in text


@pytest.fixture(scope="module")
def duplicate_report(ref, runs_root) -> tuple[Path, Path]:
    """A report of a copy of `ref` and `ref` itself (the same label twice), built without --out;
    returns (first run directory, report.html). One build serves the two tests below. Figures as
    PNG only (png_only): these tests read paths and metrics.csv."""
    copy = runs_root / "copy" / ref.run_dir.name
    shutil.copytree(ref.run_dir, copy)
    with pytest.MonkeyPatch.context() as patch:
        png_only(patch)
        return copy, build_report([copy, ref.run_dir])


def test_default_output_dir(duplicate_report):
    first, html = duplicate_report
    assert html == first.parent / "report" / "report.html" and html.exists()


def test_duplicate_labels_are_distinguished(duplicate_report):
    _first, html = duplicate_report
    rows = list(csv.DictReader((html.parent / "metrics.csv").open()))
    assert len(rows) == 2 and len({r["label"] for r in rows}) == 2


# ---- errors -------------------------------------------------------------------------------------
def test_missing_run_dir(tmp_path):
    with pytest.raises(ReportError, match=r"nope.*does not exist"):
        build_report([tmp_path / "nope"], tmp_path / "out")


def test_run_dir_without_bag(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text("options: {scenario: reference}\n")
    with pytest.raises(ReportError, match=r"run.*no bag/"):
        build_report([tmp_path / "run"], tmp_path / "out")


def test_empty_bag(tmp_path):
    run = tmp_path / "empty_run"
    run.mkdir()
    with BagWriter(run / "bag") as writer:
        writer.add_topic("/cdpr/state", "cdpr_msgs/msg/PlatformState")
    with pytest.raises(ReportError, match=r"empty_run.*empty \(no messages\)"):
        build_report([run], tmp_path / "out")


def test_foreign_bag(tmp_path):
    from std_msgs.msg import String

    run = tmp_path / "foreign_run"
    run.mkdir()
    with BagWriter(run / "bag") as writer:
        for i in range(3):
            writer.write("/chatter", "std_msgs/msg/String", i, serialize_message(String(data=f"hi {i}")))
    with pytest.raises(ReportError) as info:
        build_report([run], tmp_path / "out")
    text = str(info.value)
    assert "foreign_run" in text and "/cdpr/state" in text and "/cdpr/controller_status" in text
    assert "/chatter" in text  # says what the bag does contain


def test_bag_without_controller_status(ref, tmp_path):
    partial = rewrite_bag(ref.run_dir, tmp_path / "no_status", lambda topic, _t, _m: topic != "/cdpr/controller_status")
    with pytest.raises(ReportError, match=r"no_status.*/cdpr/controller_status") as info:
        build_report([partial], tmp_path / "out")
    assert "/cdpr/state or" not in str(info.value)  # only what is missing is named


def test_cli_report_error_exit_code(tmp_path, capsys):
    from cdpr_bringup.cli import main

    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "missing" in capsys.readouterr().err


# ---- a real run of the node stack -----------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.xdist_group("test_report.py::node_run")  # a lockstep run of its own: beside the file (conftest)
def test_report_from_real_node_run(tmp_path, ref, monkeypatch):
    """`python -m cdpr_bringup run free` (all nodes as processes, lockstep) -> metrics.json and the
    report. A run that does not complete fails the test (it is the stack under test)."""
    out = tmp_path / "free_real"
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, "-m", "cdpr_bringup", "run", "free", "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=150,
        env=env,
    )
    assert proc.returncode == 0, f"node run failed (status {proc.returncode}): {proc.stderr[-800:]}"
    assert (out / "metrics.json").exists(), f"node run wrote no metrics.json: {proc.stderr[-800:]}"
    written = json.loads((out / "metrics.json").read_text())
    m = compute_run_metrics(out)
    assert written["rms_position_error_mm"] == pytest.approx(m["rms_position_error_mm"])
    assert m["label"] == "free/res_iss_clf_qp/managed" and m["contact_source"] is None
    assert m["message_counts"]["/cdpr/state"] == m["message_counts"]["/cdpr/cable_states"] >= 900
    assert m["commanded_violations"] == 0 and m["commanded_unmatched"] == 0
    assert m["false_alarm_steps"] == 0
    png_only(monkeypatch)
    html = build_report([out, ref.run_dir], tmp_path / "report")
    assert "free/res_iss_clf_qp/managed" in html.read_text()
