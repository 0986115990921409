"""Test isolation: each pytest session gets its own ROS domain and localhost-only discovery.

A domain id is reserved with an exclusive file lock (/tmp/cdpr-ros-domain-<id>.lock), so two
test runs on one machine never share a domain; child processes inherit the environment.
"""
from __future__ import annotations

import fcntl
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_LOCK = None


def _reserve_domain() -> int:
    global _LOCK
    for domain in range(11, 101):
        handle = open(f"/tmp/cdpr-ros-domain-{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCK = handle
        return domain
    raise RuntimeError("no free ROS domain id in 11..100")


os.environ["ROS_DOMAIN_ID"] = str(_reserve_domain())
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("RCUTILS_LOGGING_USE_STDOUT", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return REPO.parent / "shared"


def python_executable() -> str:
    return sys.executable
