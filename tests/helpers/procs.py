"""Stopping the helper processes a test started (no rclpy here)."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Sequence


def stop_processes(procs: Sequence[subprocess.Popen], sig: int = signal.SIGINT, timeout: float = 10.0) -> None:
    """Send `sig` to every process still running, wait up to `timeout` [s] for each, then SIGKILL
    (and reap) the ones left."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(sig)
    for proc in procs:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def holders_of(path: str) -> dict[int, str]:
    """pid -> command line of every process that has `path` open, in any of its threads (a
    process whose main thread has exited, its command line already empty, can still hold its
    descriptors in another thread for a while; /proc/<pid>/fd alone would miss it)."""
    import os

    found: dict[int, str] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        try:
            tasks = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for task in tasks:
            try:
                fds = os.listdir(f"/proc/{pid}/task/{task}/fd")
            except OSError:
                continue
            if any(_link(f"/proc/{pid}/task/{task}/fd/{fd}") == path for fd in fds):
                try:
                    with open(f"/proc/{pid}/cmdline", "rb") as handle:
                        found[pid] = handle.read().replace(b"\0", b" ").decode(errors="replace").strip()
                except OSError:
                    found[pid] = ""
                break
    return found


def _link(path: str) -> str:
    import os

    try:
        return os.readlink(path)
    except OSError:
        return ""


def flock_owners(path: str) -> list[int]:
    """Pids that took the flock locks held on `path` now (/proc/locks). A flock belongs to its open
    file description and outlives the process that took it while another process (a child given
    the descriptor) keeps it open; /proc/locks still names the pid that took it, which tells one
    holder's lock from another's on the same file (e.g. a killed run's from the next run's)."""
    import os

    try:
        st = os.stat(path)
    except OSError:
        return []
    device = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    owners = []
    with open("/proc/locks") as handle:
        for line in handle:
            words = line.split()
            if len(words) >= 6 and words[1] == "FLOCK" and words[5] == device:
                owners.append(int(words[4]))
    return owners


def describe_process(pid: int, limit: int = 3000) -> str:
    """What a process that did not exit is doing, for a failure message: its CPU time so far
    (starved or busy), each thread's name, state and kernel wait channel (/proc), and its
    Python and native stacks when py-spy is installed (``py-spy dump --native``)."""
    import os
    import shutil
    import subprocess

    lines = []
    try:
        with open(f"/proc/{pid}/stat") as handle:
            fields = handle.read().rsplit(")", 1)[1].split()
        ticks = os.sysconf("SC_CLK_TCK")
        lines.append(f"cpu {(int(fields[11]) + int(fields[12])) / ticks:.1f} s (user+system), state {fields[0]}")
        for task in sorted(os.listdir(f"/proc/{pid}/task"), key=int):
            base = f"/proc/{pid}/task/{task}"
            with open(f"{base}/comm") as c, open(f"{base}/stat") as s, open(f"{base}/wchan") as w:
                lines.append(f"  thread {task} {c.read().strip()}: {s.read().rsplit(')', 1)[1].split()[0]} {w.read()}")
    except (OSError, IndexError, ValueError) as exc:
        lines.append(f"(/proc/{pid}: {exc})")
    spy = shutil.which("py-spy")
    if spy is not None:
        try:
            dump = [spy, "dump", "--native", "--pid", str(pid)]
            res = subprocess.run(dump, capture_output=True, text=True, timeout=60)
            lines.append(res.stdout + res.stderr)
        except (OSError, subprocess.SubprocessError) as exc:
            lines.append(f"(py-spy: {exc})")
    return "\n".join(lines)[-limit:]
