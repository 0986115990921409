"""Test isolation, tiers and shared in-process runs.

Isolation: each pytest process (each xdist worker too) gets its own ROS domain and localhost-only
discovery. A domain id is reserved with an exclusive file lock (/tmp/cdpr-ros-domain-<id>.lock),
so two test runs on one machine never share a domain; child processes inherit the environment.

Tiers: a test that starts a process (subprocess, multiprocessing: ROS nodes, CLI runs, the drive
emulator, dask workers, chromium; `git` excepted) or a DDS participant (rclpy.init) must be marked
`ros`; an unmarked one that tries fails at once, naming the marker, so `-m "not ros"` stays
in-process. (Processes started by module-scoped fixtures are not policed: they run before it.)
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from cdpr_common.isolation import reserve_ros_domain

REPO = Path(__file__).resolve().parents[1]
# shared test helpers (tests/helpers/*.py) import as top-level modules: `from cli import cdpr`
sys.path.insert(0, str(REPO / "tests" / "helpers"))


reserve_ros_domain(11, 100)  # own ROS_DOMAIN_ID + localhost discovery, inherited by child processes
os.environ.setdefault("RCUTILS_LOGGING_USE_STDOUT", "0")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("CDPR_GATEWAY_TOKEN", "test-gateway-token")  # shared secret of the drive gateway tests
os.environ.setdefault("CDPR_OPERATOR_TOKEN", "test-operator-token")  # releases the plant's e-stop


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


def python_executable() -> str:
    return sys.executable


# ---- in-process runs shared by several test files (computed once per pytest process; read-only) ----
@pytest.fixture(scope="session")
def reference_run(tmp_path_factory):
    """`reference`, RES-ISS-CLF-QP, managed: the in-process closed loop written as a run directory
    (tests/helpers/make_run.py). Tests only read it (copy it to change it)."""
    from make_run import make_run

    return make_run(tmp_path_factory.mktemp("shared") / "ref_res_iss", "reference", "res_iss_clf_qp", management=True)


@pytest.fixture(scope="session")
def withdraw_run(tmp_path_factory):
    """`withdraw` (the contact ends), PID, managed: end of collision and recovery (read-only)."""
    from make_run import make_run

    return make_run(tmp_path_factory.mktemp("shared") / "withdraw_pid", "withdraw", "pid", management=True)


@pytest.fixture(scope="session")
def reference_report(reference_run, withdraw_run, tmp_path_factory) -> Path:
    """report.html (figures/, metrics.*) of `reference_run` and `withdraw_run`, built once
    (matplotlib renders 9 figures x 3 formats per build: ~12 s of CPU)."""
    from cdpr_bringup.evaluation.report import build_report

    return build_report([reference_run.run_dir, withdraw_run.run_dir], tmp_path_factory.mktemp("reference_report"))


# ---- xdist groups and the realtime marker (scripts/test.sh) ------------------------------------------
# Files whose tests run realtime stacks (wall-clock rates, ages, watchdogs, best-effort topics) get
# the `realtime` marker: scripts/test.sh runs them after the rest, in one process, so that they share
# the machine with nothing of the suite's own (with two workers beside them, two of them failed on a
# quiet 2-core machine: 274 of >= 359 commands in test_two_hosts, no plant /diagnostics within
# check-plant's window); with a CI neighbour keeping one core busy that is the "one core busy" case.
# With -n N they also form one xdist group (never two realtime stacks at once). Every other file is
# its own group (as --dist loadfile: module fixtures run once). test_run_e2e and test_run_hardening
# (lockstep runs, kill -9 and SIGINT among them) were kept here after a run ended early and a bag
# missed messages beside other lockstep runs; both causes are fixed (every node holds the run's
# domain lock; the recorder's start barrier: docs/notes/s5-suite.md), so test_run_hardening runs on
# the workers and test_run_e2e keeps only its realtime SIGINT test here (docs/notes/s6-suite.md).
REALTIME_FILES = {
    "test_backends.py",
    "test_bag_tools.py",
    "test_check_plant.py",
    "test_control_nodes.py",
    "test_fault_relay.py",
    "test_foxglove_bridge.py",
    "test_fuzz_subscribers.py",
    "test_kill_plant.py",
    "test_move_to.py",
    "test_namespaces.py",
    "test_plant_safety_node.py",
    "test_qos.py",
    "test_ros_verbs.py",
    "test_run_e2e.py",
    "test_sensing_ros.py",
    "test_two_hosts.py",
    "test_watchdog_kill.py",
}


# A test of those files that asserts no wall-clock quantity (pure, lockstep, or functional with
# readiness waits only: no rate, age, watchdog or loss-in-time bound) is marked `workers`: it runs
# in the first stage, on the workers, beside the other files (its file's group). A module fixture
# must not be shared between `workers` tests and realtime ones of one file (it would run in both
# stages).


def in_realtime_stage(item) -> bool:
    return item.path.name in REALTIME_FILES and item.get_closest_marker("workers") is None


# A test that shares no module fixture with the rest of its file may carry its own
# `@pytest.mark.xdist_group("<file>::<name>")`, so that a long one runs beside its file on the other worker.

# Stage 1's schedule: xdist hands a worker the next group in collection order whenever it is done
# with one (pytest.ini: --no-loadscope-reorder; xdist's default orders the groups by their number of
# tests, which left a long file of few tests to start near the end, alone on one worker). The
# longest groups go first, longest first, so that the short ones fill the end on both workers.
# Wall time per group in a stage-1 run on a loaded machine (load 16-48, 2026-12-25 01:39-02:07 UTC;
# `--durations`, setup + call + teardown; only the order matters):
LONG_GROUPS = (
    "test_shutdown_stress.py",  # 750 s
    "test_report.py",  # 325 s
    "test_campaign.py",  # 210 s
    "test_report_sensing.py",  # 200 s
    "test_bad_params.py",  # 171 s
    "test_run_hardening.py",  # 155 s
    "test_compose.py",  # 147 s
    "test_report.py::node_run",  # 145 s
    "test_sensing.py",  # 135 s
    "test_collision_core.py",  # 135 s
    "test_run_e2e.py",  # 95 s
    "test_collision_closed_loop.py",  # 60 s
    "test_run_bag_complete.py",  # 48 s
    "test_ros_verbs.py",  # 46 s
)


def _schedule_rank(item) -> int:
    mark = item.get_closest_marker("xdist_group")
    group = mark.args[0] if mark and mark.args else item.path.name
    return LONG_GROUPS.index(group) if group in LONG_GROUPS else len(LONG_GROUPS)


@pytest.hookimpl(tryfirst=True)  # markers set before -m deselects
def pytest_collection_modifyitems(config, items):
    for item in items:
        realtime = in_realtime_stage(item)
        if realtime:  # one group, whatever the file says (never two realtime stacks at once)
            item.add_marker(pytest.mark.xdist_group("realtime"), append=False)
            item.add_marker(pytest.mark.realtime)
        elif item.get_closest_marker("xdist_group") is None:  # a test file may give a test its own group
            item.add_marker(pytest.mark.xdist_group(item.path.name))
    items.sort(key=_schedule_rank)  # stable: every group's tests keep their order and stay together
