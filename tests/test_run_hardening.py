"""`cdpr run` hardening (issue 17): unusable --out gives one line and exit 2; kill -9 of the
orchestrator leaves no node running (parent-death signal), and the recorder's bag is closed."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros


def cdpr(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cdpr_bringup", *args], capture_output=True, text=True, **kwargs)


@pytest.mark.parametrize("kind", ["file", "under_a_file", "read_only"])
def test_out_on_a_file_or_a_read_only_place_is_one_line_and_exit_2(tmp_path, kind):
    target = {"file": tmp_path / "afile", "under_a_file": tmp_path / "afile" / "run", "read_only": "/sys/cdpr-run"}[kind]
    (tmp_path / "afile").write_text("not a directory")
    res = cdpr("run", "free", "--duration", "0.5", "--out", str(target), timeout=120)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith("cdpr run: --out:"), res.stderr
    assert "Traceback" not in res.stderr


def pids_of(out) -> list[int]:
    res = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    return [int(p) for p in res.stdout.split()]


def test_kill_9_of_cdpr_run_leaves_no_node_after_5_s_and_a_readable_bag(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cdpr_bringup", "run", "reference", "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        recorder_log = out / "logs" / "recorder.log"
        while time.monotonic() < deadline:  # readiness: the recorder records and the plant steps
            if recorder_log.exists() and "recording" in recorder_log.read_text(errors="replace") and len(pids_of(out)) >= 6:
                break
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.2)
        nodes = pids_of(out)
        assert len(nodes) >= 6, f"nodes did not start: {nodes}"
        proc.kill()  # SIGKILL of the orchestrator: no handler runs
        proc.wait()
        killed = time.monotonic()
        while pids_of(out) and time.monotonic() - killed < 5.0:
            time.sleep(0.1)
        left = pids_of(out)
        assert not left, f"{len(left)} node processes still running 5 s after kill -9 of cdpr run: {left}"
    finally:
        for pid in pids_of(out):
            os.kill(pid, signal.SIGKILL)
    from cdpr_bringup.bagio import read_messages

    count = sum(1 for _ in read_messages(out / "bag", ["/cdpr/state"]))
    assert count > 0, "the recorder's bag is not readable"
