"""`cdpr campaign` (issue 14): Dask execution, determinism across cluster kinds, worker loss,
resume, export + run.sh reproducing a sample's metrics.

A small variant of campaigns/smoke.yaml (8 samples of 2 s) keeps each test near a minute on a
loaded 2-core machine. Rows are compared without the columns that measure wall time or name
the worker process.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from procs import stop_processes

from cdpr_bringup.campaign.execute import run_campaign
from cdpr_bringup.campaign.sampling import STATUS_OK, draw_sample, sample_rng
from cdpr_bringup.campaign.spec import spec_from_dict
from cdpr_bringup.campaign.store import finished_samples, read_results, sample_path
from cdpr_bringup.evaluation.metrics import METRIC_KEYS

REPO = Path(__file__).resolve().parents[1]
# wall-clock measurements and process names: legitimately different between two executions
VOLATILE = {
    "wall_time_s",
    "cpu_time_s",
    "worker",
    "solve_time_median_ms",
    "solve_time_p99_ms",
    "solve_time_max_ms",
    "deadline_misses",
}
SAMPLES = 8


def small_spec() -> dict:
    raw = yaml.safe_load((REPO / "campaigns" / "smoke.yaml").read_text())
    raw.update(name="test_small", samples=SAMPLES, duration=2.0)
    raw["obstacle"].update(hit_time=[0.4, 1.2], contact_duration=[0.3, 0.6])
    raw["push"].update(start_time=[0.3, 1.2], duration=[0.3, 0.5], probability=0.3)
    return raw


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "small.yaml"
    path.write_text(yaml.safe_dump(small_spec()))
    return path


def comparable(table) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in VOLATILE} for row in table.to_pylist()]


def same_rows(a: list[dict], b: list[dict]) -> bool:
    def eq(x, y):
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            return True
        return x == y

    return len(a) == len(b) and all(set(r) == set(s) and all(eq(r[k], s[k]) for k in r) for r, s in zip(a, b))


@pytest.fixture(scope="module")
def local_run(spec_file, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "campaign"
    result = run_campaign(spec_file, out, workers=2, progress=False)
    assert result.ran == SAMPLES and result.failed == 0
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class HandCluster:
    """`dask scheduler` and `dask worker` processes started as a lab would, over TCP on localhost."""

    def __init__(self, workers: int, tmp: Path) -> None:
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        self.log = tmp
        self.procs.append(
            self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"])
        )
        self.wait(lambda c: True)
        self.workers = [
            self._start(
                f"worker{i}",
                [
                    "worker",
                    self.address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--no-nanny",
                    "--host",
                    "127.0.0.1",
                ],
            )
            for i in range(workers)
        ]
        self.procs += self.workers
        self.wait(lambda c: len(c.scheduler_info()["workers"]) >= workers)

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.log / f"{name}.log", "w")  # noqa: SIM115 (the worker process writes it)
        exe = str(Path(sys.executable).with_name("dask"))
        return subprocess.Popen([exe, *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def wait(self, predicate, timeout: float = 120.0) -> None:
        from distributed import Client

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                with Client(self.address, timeout="5s") as client:
                    if predicate(client):
                        return
            except OSError:
                pass
            time.sleep(0.5)
        raise AssertionError(f"dask cluster at {self.address} not ready; logs in {self.log}")

    def close(self) -> None:
        stop_processes(self.procs, signal.SIGTERM, timeout=20.0)


def test_sample_parameters_depend_only_on_seed_and_id():
    spec = spec_from_dict(small_spec())
    a, b = draw_sample(spec, 5), draw_sample(spec, 5)
    assert same_rows([a.params], [b.params]) and a.scenario == b.scenario
    assert not same_rows([draw_sample(spec, 4).params], [a.params])
    rng, seed = sample_rng(spec.seed, 5)
    assert seed == a.seed and isinstance(rng.uniform(), float)


def test_contact_placement_hits_the_chosen_cable_first_on_the_nominal_path():
    """Independent check of the placement: the straight segment A_i B_i(p_d(t)) comes within the
    radius of the cylinder's axis segment first for the target cable (closest points of two
    segments by dense sampling), and a miss stays clear by the margin."""
    from cdpr_bringup.campaign.sampling import NominalPath
    from cdpr_model.scenario import scenario_from_dict

    spec = spec_from_dict(small_spec())
    checked = {"hit": 0, "miss": 0}
    for k in range(SAMPLES):
        s = draw_sample(spec, k)
        if s.status != STATUS_OK:
            continue
        ob = s.scenario["obstacle"]
        path = NominalPath(scenario_from_dict(s.scenario))
        c, ax = np.array(ob["center"]), np.array(ob["axis"])
        u = np.linspace(0, 1, 200)[:, None]
        w = np.linspace(-ob["length"] / 2, ob["length"] / 2, 41)[:, None]
        axis_pts = c + w * ax  # (41, 3)
        t_end = s.params.get("nominal_contact_s")
        dists = []
        for B in path.anchors:
            seg = path.robot.exit_points[:, None, :] + u[None] * (B - path.robot.exit_points)[:, None, :]  # (8,400,3)
            d = np.linalg.norm(seg[:, :, None, :] - axis_pts[None, None], axis=3).min(axis=(1, 2))
            dists.append(d)
        dists = np.array(dists)  # (times, 8)
        if s.params["target_cable"]:
            first = np.flatnonzero((dists < ob["radius"] + 2e-3).any(axis=1))[0]
            hit = np.flatnonzero(dists[first] < ob["radius"] + 2e-3) + 1
            assert hit.tolist() == [s.params["target_cable"]], (k, hit)
            assert abs(path.times[first] - t_end) <= 0.1
            checked["hit"] += 1
        else:
            assert dists.min() > ob["radius"] + spec.obstacle.miss_margin - 2e-3, k
            checked["miss"] += 1
    assert checked["hit"] >= 3 and checked["miss"] >= 1, checked


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_local_cluster_writes_one_row_per_sample_with_the_issue_columns(local_run):
    table = read_results(local_run)
    assert table.column("sample").to_pylist() == list(range(SAMPLES))
    for name in (
        "sample",
        "seed",
        "controller",
        "management",
        "collided_cable",
        "identified_cable",
        "detection_latency_s",
        "false_alarm_events",
        "max_position_error_m",
        "max_orientation_error_rad",
        "peak_obstacle_force_n",
        "applied_max_excess_n",
        "supervisor_limited",
        "status",
        "obstacle_radius_m",
        "payload_rel",
        "speed_scale",
        "push_force_n",
        "sensing_mode",
    ):
        assert name in table.column_names, name
    rows = table.to_pylist()
    ok = [r for r in rows if r["status"] == STATUS_OK]
    assert ok and all(r["collided_cable"] in range(9) for r in ok)
    for r in ok:  # derived columns equal their metrics definitions
        assert r["max_position_error_m"] == pytest.approx(r["max_position_error_mm"] / 1e3, rel=1e-12)
        if r["collided_cable"]:
            assert r["collided_cable"] == r["target_cable"]  # ground truth: the targeted cable wrapped
    assert any(r["collided_cable"] for r in ok) and any(not r["collided_cable"] for r in ok)
    assert (local_run / "results.parquet").is_file()


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_resume_does_no_work_twice(local_run, spec_file):
    files = {k: sample_path(local_run, k).stat().st_mtime_ns for k in range(SAMPLES)}
    before = comparable(read_results(local_run))
    again = run_campaign(spec_file, local_run, workers=1, progress=False)
    assert again.ran == 0 and again.skipped == SAMPLES
    for k in (2, 5):
        sample_path(local_run, k).unlink()
    partial = run_campaign(spec_file, local_run, workers=1, progress=False)
    assert partial.ran == 2 and partial.skipped == SAMPLES - 2
    for k, mtime in files.items():
        if k not in (2, 5):
            assert sample_path(local_run, k).stat().st_mtime_ns == mtime, k
    assert same_rows(comparable(read_results(local_run)), before)


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_another_spec_in_the_same_directory_is_refused(local_run, tmp_path):
    from cdpr_bringup.campaign.spec import CampaignSpecError

    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({**small_spec(), "seed": 1}))
    with pytest.raises(CampaignSpecError, match="another campaign"):
        run_campaign(other, local_run, workers=1, progress=False)


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_scheduler_and_two_workers_over_tcp_give_identical_rows(local_run, spec_file, tmp_path):
    cluster = HandCluster(2, tmp_path)
    try:
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "cdpr_bringup",
                "campaign",
                str(spec_file),
                "--out",
                str(tmp_path / "tcp"),
                "--scheduler",
                cluster.address,
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=400,
        )
        assert res.returncode == 0, res.stderr[-3000:]
    finally:
        cluster.close()
    tcp = read_results(tmp_path / "tcp")
    assert len(set(tcp.column("worker").to_pylist())) == 2  # both workers took part
    assert same_rows(comparable(tcp), comparable(read_results(local_run)))


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_kill_9_of_a_worker_mid_campaign_leaves_every_sample_exactly_once(local_run, spec_file, tmp_path):
    cluster = HandCluster(2, tmp_path)
    out = tmp_path / "killed"
    result: dict = {}
    try:
        thread = threading.Thread(
            target=lambda: result.update(r=run_campaign(spec_file, out, scheduler=cluster.address, progress=False))
        )
        thread.start()
        deadline = time.monotonic() + 300
        while len(finished_samples(out)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(finished_samples(out)) < SAMPLES, "campaign finished before the kill"
        os.kill(cluster.workers[0].pid, signal.SIGKILL)
        thread.join(timeout=400)
        assert not thread.is_alive()
    finally:
        cluster.close()
    assert cluster.workers[0].returncode == -signal.SIGKILL
    table = read_results(out)
    assert sorted(table.column("sample").to_pylist()) == list(range(SAMPLES))  # each exactly once
    assert result["r"].ran == SAMPLES and result["r"].failed == 0
    assert same_rows(comparable(table), comparable(read_results(local_run)))


TIMING = {"solve_time_median_ms", "solve_time_p99_ms", "solve_time_max_ms", "deadline_misses"}


@pytest.mark.ros
def test_export_and_run_sh_reproduce_the_row_metrics(local_run, tmp_path):
    from cdpr_bringup.evaluation.inprocess import supervisor_limited
    from cdpr_bringup.evaluation.metrics import load_run

    rows = [r for r in read_results(local_run).to_pylist() if r["status"] == STATUS_OK]
    # prefer an estimated-pose sample (realistic sensing: the export must start the state estimator)
    row = next(
        (r for r in rows if r["collided_cable"] and r["controller"] != "pid" and r["sensing_mode"] != "ideal"),
        next((r for r in rows if r["collided_cable"] and r["controller"] != "pid"), rows[0]),
    )
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "cdpr_bringup",
            "campaign",
            "export",
            str(local_run),
            str(row["sample"]),
            "--out",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    run_sh = tmp_path / "x" / "run.sh"
    assert os.access(run_sh, os.X_OK) and (tmp_path / "x" / "scenario.yaml").is_file()
    assert f"--sensing {row['sensing_mode']}" in run_sh.read_text()
    exported = yaml.safe_load((tmp_path / "x" / "scenario.yaml").read_text())
    assert exported["sensing"]["mode"] == row["sensing_mode"] and exported["sensing"]["seed"] == row["seed"]
    env = dict(os.environ, PYTHON=sys.executable)
    res = subprocess.run([str(run_sh)], capture_output=True, text=True, timeout=400, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((tmp_path / "x" / "run" / "metrics.json").read_text())
    compared = 0
    for key in METRIC_KEYS:
        if key in TIMING:
            continue
        want, got = row[key], metrics[key]
        if key in ("collided_cable", "identified_cable") and got is None:
            got = 0
        if isinstance(want, float) and math.isnan(want):
            want = None
        if isinstance(want, (int, float)) and not isinstance(want, bool) and got is not None:
            assert got == pytest.approx(want, rel=1e-7, abs=1e-9), key
        else:
            assert got == want, key
        compared += 1
    assert compared > 40
    estimator_log = tmp_path / "x" / "run" / "logs" / "state_estimator.log"
    assert estimator_log.is_file() == (row["sensing_mode"] != "ideal")
    if row["sensing_mode"] != "ideal":  # the plant published its truth and the metrics used it
        assert (
            metrics["message_counts"].get("/cdpr/sim/state", 0) > 0 and metrics["error_source"] == "sim/state-reference"
        )
    assert supervisor_limited(load_run(tmp_path / "x" / "run")) == row["supervisor_limited"]
    assert json.loads((tmp_path / "x" / "row.json").read_text())["sample"] == row["sample"]


def test_an_infeasible_trajectory_is_a_row_with_its_status_not_a_dropped_sample():
    from cdpr_bringup.campaign.runner import evaluate_sample
    from cdpr_bringup.campaign.sampling import STATUS_INFEASIBLE

    raw = {**small_spec(), "payload": [9.0, 9.0]}  # plant mass x 10: no static hold within tau_max
    row = evaluate_sample(raw, 0)
    assert row["status"] == STATUS_INFEASIBLE and row["sample"] == 0 and row["payload_rel"] == 9.0
    assert "detection_latency_s" not in row  # not run


@pytest.mark.parametrize(
    "change, field",
    [
        ({"samples": 0}, "samples"),
        ({"controllers": ["lqr"]}, "controllers"),
        ({"obstacle": {"radius": [0.08, 0.03]}}, "obstacle.radius"),
        ({"sensing": {"noisy": {}}}, "sensing.noisy"),
        ({"sensing": {"realistic": {"encoder_noise_stdd": 1e-4}}}, "sensing.realistic.encoder_noise_stdd"),
        ({"sensing": {"realistic": {"seed": 3}}}, "sensing.realistic.seed"),
        ({"pushes": {}}, "pushes"),
    ],
)
def test_a_bad_spec_names_the_field(change, field):
    from cdpr_bringup.campaign.spec import CampaignSpecError

    with pytest.raises(CampaignSpecError, match=f"'{field}'"):
        spec_from_dict({**small_spec(), **change})
