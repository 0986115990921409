"""Clean shutdown every time (issue 17 item 10): the lockstep reference run N times in a row
(CDPR_STRESS_RUNS, default 20) with no failure, in particular none at shutdown ("node ... exited
with status -9 at shutdown"); a hung node's stacks (py-spy) would be in logs/<node>.hang.txt."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.ros]

RUNS = int(os.environ.get("CDPR_STRESS_RUNS", "20"))


@pytest.mark.timeout(60 * RUNS + 120)
def test_the_lockstep_reference_completes_20_times_in_a_row(tmp_path):
    failures = []
    for i in range(RUNS):
        out = tmp_path / f"run{i}"
        res = subprocess.run(
            [sys.executable, "-m", "cdpr_bringup", "run", "reference", "--out", str(out), "--quiet", "--no-metrics"],
            capture_output=True,
            text=True,
            timeout=600,
        )
        hangs = sorted(p.name for p in (out / "logs").glob("*.hang.txt")) if (out / "logs").exists() else []
        if res.returncode != 0 or hangs:
            dumps = "\n".join((out / "logs" / h).read_text()[-3000:] for h in hangs)
            failures.append(f"run {i}: exit {res.returncode}: {res.stderr[-800:]} {dumps}")
        assert (out / "bag" / "metadata.yaml").exists() or res.returncode != 0
    assert not failures, f"{len(failures)}/{RUNS} runs failed:\n" + "\n".join(failures)
