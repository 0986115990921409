"""Private ROS domains for test and benchmark runs (no rclpy).

A domain id is held with an exclusive lock file (/tmp/cdpr-ros-domain-<id>.lock) for the life of
the process, so concurrent runs on one machine never share a domain; ROS_DOMAIN_ID and
localhost-only discovery are set in os.environ and inherited by child processes.
"""
from __future__ import annotations

import fcntl
import os

_LOCK = None


def reserve_ros_domain(first: int, last: int, random_start: bool = False) -> int:
    """Reserve a free ROS_DOMAIN_ID in [first, last] and export it (idempotent per process).

    random_start: try ids from a random offset so concurrent manual runs rarely collide first."""
    global _LOCK
    if _LOCK is not None:
        return int(os.environ["ROS_DOMAIN_ID"])
    span = last - first + 1
    start = int.from_bytes(os.urandom(2), "little") % span if random_start else 0
    for i in range(span):
        domain = first + (start + i) % span
        handle = open(f"/tmp/cdpr-ros-domain-{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCK = handle
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        return domain
    raise RuntimeError(f"no free ROS domain id in {first}..{last}")


def release_ros_domain() -> None:
    """Give up the reserved domain (e.g. to try another one); the next reservation picks anew."""
    global _LOCK
    if _LOCK is not None:
        _LOCK.close()
        _LOCK = None


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(signum: int = 15) -> None:
    """In a child process (subprocess preexec_fn): receive `signum` (SIGTERM: a clean shutdown,
    bag closed) when the parent dies by any signal, SIGKILL included (prctl PR_SET_PDEATHSIG,
    kept across exec). When the parent is already gone (its death raced this call) the signal is
    sent at once. No-op off Linux."""
    import ctypes
    import signal as _signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, _signal.Signals(signum), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), signum)
