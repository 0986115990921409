"""Test isolation: each pytest session gets its own ROS domain and localhost-only discovery.

A domain id is reserved with an exclusive file lock (/tmp/cdpr-ros-domain-<id>.lock), so two
test runs on one machine never share a domain; child processes inherit the environment.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from cdpr_common.isolation import reserve_ros_domain

REPO = Path(__file__).resolve().parents[1]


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
