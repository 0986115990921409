"""A `cdpr run` made once per pytest session and read by every test file that asks for the same
arguments, on whichever xdist worker it runs.

A lockstep run is deterministic (test_run_e2e: two runs give equal messages), so two files that
need the same run (test_report_sensing and test_sensing_ros: `reference --sensing
realistic_tracker --duration 5.5`; test_compose and test_run_bag_complete: `reference --duration 3.0
--compose none|all`) can read one. The run directory lives in the session's temp
root, which the workers of one `pytest -n N` share (`tmp_path_factory.getbasetemp().parent`; the
basetemp itself without xdist); an exclusive file lock makes the first caller run it while a
second one waits, then reads it. Callers only read the directory (copy it to change it)."""

from __future__ import annotations

import fcntl
import os
import re
import shutil
from pathlib import Path

import pytest
from cli import cdpr, run_args


def session_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temp folder shared by every xdist worker of this pytest session."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def shared_run(
    tmp_path_factory: pytest.TempPathFactory, scenario: str, *extra: str, metrics: bool = False, timeout: float = 400.0
) -> Path:
    """The run directory of `cdpr run <scenario> [extra...] --out <dir> --quiet [--no-metrics]`
    (cli.run_args), made once per session for the same arguments; fails (assert, with the run's
    stderr) when the run fails."""
    key = re.sub(r"[^A-Za-z0-9_.]+", "_", "_".join((scenario, *extra, "metrics" if metrics else "no_metrics")))
    folder = session_root(tmp_path_factory) / "shared_runs" / key
    folder.mkdir(parents=True, exist_ok=True)
    out, done = folder / "run", folder / "done"
    with (folder / "lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.exists():  # nobody made it yet, or the one who tried failed: (re)make it
            shutil.rmtree(out, ignore_errors=True)
            res = cdpr(*run_args(scenario, out, *extra, metrics=metrics), timeout=timeout)
            assert res.returncode == 0, (
                f"cdpr run {scenario} {' '.join(extra)}: exit {res.returncode}\n{res.stderr[-3000:]}"
            )
            done.touch()
    return out
