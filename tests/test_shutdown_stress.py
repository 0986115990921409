"""Clean shutdown every time (issue 17 item 10): the lockstep reference run N times in a row
(CDPR_STRESS_RUNS, default 2 in the suite; `CDPR_STRESS_RUNS=20 scripts/test.sh
tests/test_shutdown_stress.py` for the longer stress) with no failure, in particular none at shutdown
("node ... exited with status -9 at shutdown"); a hung node's stacks (py-spy) would be in
logs/<node>.hang.txt. The suite runs the lockstep reference about a dozen more times elsewhere
(test_run_e2e, test_compose, test_run_bag_complete, test_run_hardening, test_report), each also
failing on an unclean shutdown; 2 here keep the whole suite inside its 15-minute budget on a
2-core machine with a core busy (20 runs cost about 320 s of a worker there, 2026-12-25; with 4
the suite took 14 min 38 s from a fresh clone, session 8).

One test item per run, in order, in one file (so on one xdist worker, one after the other, as
before): full-length runs and the same checks, each failure reported with its run
index. As 20 items the file is scheduled among the first by `--dist loadgroup`/`loadfile` (xdist
orders groups by their number of tests), instead of last as a single 3-minute test, which kept one
worker busy minutes after the other had finished."""

from __future__ import annotations

import os

import pytest
from cli import cdpr, run_args

pytestmark = [pytest.mark.slow, pytest.mark.ros]

RUNS = int(os.environ.get("CDPR_STRESS_RUNS", "2"))


@pytest.mark.parametrize("run", range(RUNS))
def test_the_lockstep_reference_completes_n_times_in_a_row(tmp_path, run):
    out = tmp_path / "run"
    res = cdpr(*run_args("reference", out), timeout=600)
    hangs = sorted(p.name for p in (out / "logs").glob("*.hang.txt")) if (out / "logs").exists() else []
    dumps = "\n".join((out / "logs" / h).read_text()[-3000:] for h in hangs)
    assert res.returncode == 0 and not hangs, f"run {run}/{RUNS}: exit {res.returncode}: {res.stderr[-800:]} {dumps}"
    assert (out / "bag" / "metadata.yaml").exists()
