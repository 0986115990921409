"""Realistic sensing over DDS (issue 13): `cdpr run --sensing realistic_tracker` in lockstep starts
the state_estimator node; its `state` equals the in-process loop's estimate and the plant's truth
goes to `sim/state`; a realtime run publishes state from the estimator too."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from cli import CDPR, cdpr, run_args
from shared_run import shared_run

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_bringup.tools.bagio import read_bag, read_messages
from cdpr_model.scenario import load_scenario
from cdpr_sim.sensing import sensing_config_from_dict

pytestmark = [pytest.mark.slow, pytest.mark.ros]  # `cdpr run` processes (fast tier: -m "not ros")
DURATION = "5.5"  # past the cable-2 onset at ~4.56 s


def by_stamp(bag, topic):
    out = {}
    for _topic, _y, _t, msg in read_messages(bag, [topic]):
        out[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = msg
    return out


def pose_of(msg) -> np.ndarray:
    p, e = msg.pose.position, msg.euler_zyx
    return np.array([p.x, p.y, p.z, e.x, e.y, e.z])


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """The lockstep run's bag; the same run as test_report_sensing's realistic_tracker one, made once
    per session (tests/helpers/shared_run.py)."""
    return shared_run(tmp_path_factory, "reference", "--sensing", "realistic_tracker", "--duration", DURATION) / "bag"


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_lockstep_estimator_equals_in_process(lockstep_run):
    topics = {t for t, *_ in read_bag(lockstep_run)}
    assert {"/cdpr/state", "/cdpr/sim/state", "/cdpr/tracker/pose", "/cdpr/state_estimate"} <= topics
    states, truth = by_stamp(lockstep_run, "/cdpr/state"), by_stamp(lockstep_run, "/cdpr/sim/state")
    collisions, cmds = by_stamp(lockstep_run, "/cdpr/collision"), by_stamp(lockstep_run, "/cdpr/tension_cmd")
    scenario = load_scenario("reference")
    steps = int(round(float(DURATION) * scenario.plant_rate))
    assert sorted(states) == [k * 10_000_000 for k in range(steps + 1)]
    loop = ClosedLoop(scenario, "res_iss_clf_qp", sensing=sensing_config_from_dict({}, "realistic_tracker"))
    rec = loop.run(steps).arrays()
    dds_state = np.array([pose_of(states[k]) for k in sorted(states)])
    dds_truth = np.array([pose_of(truth[k]) for k in sorted(truth)])
    # the tracker pose goes through a quaternion on the wire: equal to ~1e-12, not bit for bit
    np.testing.assert_allclose(dds_state, rec["state"][:, :6], rtol=0, atol=1e-8)
    np.testing.assert_allclose(dds_truth, rec["true_state"][:, :6], rtol=0, atol=1e-8)
    assert np.max(np.abs(dds_state - dds_truth)) > 1e-6  # the published state is an estimate, not the truth
    cables = np.array([collisions[k].cable for k in sorted(collisions)])
    np.testing.assert_array_equal(cables, rec["collision_cable"])
    assert 2 in set(cables.tolist())
    np.testing.assert_allclose(np.array([cmds[k].tension for k in sorted(cmds)]), rec["command"], rtol=0, atol=1e-6)


def test_realtime_run_publishes_the_estimate(tmp_path):
    """Runs until the bag being written holds more than 100 estimated states with their truth (a
    readiness predicate: a fixed 3 s realtime run recorded 12 pairs on a loaded machine, load ~10,
    the nodes being discovered late in it), then stops the run with SIGINT."""
    out = tmp_path / "rt"
    args = run_args("free", out, "--sensing", "realistic", "--mode", "realtime", "--duration", "300")
    proc = subprocess.Popen([*CDPR, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)

    def paired() -> list[int]:  # stamps with an estimate and the truth in the bag (being written)
        try:
            return sorted(set(by_stamp(out / "bag", "/cdpr/state")) & set(by_stamp(out / "bag", "/cdpr/sim/state")))
        except Exception:  # noqa: BLE001 -- being written: not created yet, or no complete chunk yet
            return []

    try:
        deadline = time.monotonic() + 120.0
        while len(paired()) <= 100 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()[1].decode()[-3000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    states, truth = by_stamp(out / "bag", "/cdpr/state"), by_stamp(out / "bag", "/cdpr/sim/state")
    common = sorted(set(states) & set(truth))
    assert len(common) > 100, err.decode()[-3000:]
    error = np.array([pose_of(states[k])[:3] - pose_of(truth[k])[:3] for k in common])
    assert np.sqrt(np.mean(np.sum(error**2, axis=1))) < 5e-4  # estimator RMS goal on `free`


@pytest.mark.parametrize(
    "module, params, needle",
    [
        ("cdpr_collision.estimator_node", ["mode:=fast"], "parameter 'mode'"),
        ("cdpr_collision.estimator_node", ["tracker:=true", "tracker_rate:=30.0"], "parameter 'tracker_rate'"),
        ("cdpr_collision.detector_node", ["pose_source:=guess"], "parameter 'pose_source'"),
        ("cdpr_sim.plant_node", ["sensing:=perfect"], "sensing.mode"),
    ],
)
@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_bad_sensing_parameters_stop_the_node_with_exit_2(module, params, needle):
    args = [sys.executable, "-m", module, "--ros-args"] + [x for p in params for x in ("-p", p)]
    res = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert needle in res.stdout + res.stderr


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_cdpr_run_rejects_an_unknown_sensing_mode(tmp_path):
    res = cdpr("run", "free", "--sensing", "perfect", "--out", str(tmp_path / "x"), timeout=60)
    assert res.returncode == 2 and "--sensing" in res.stderr
