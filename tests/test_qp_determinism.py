"""cdpr_model.qp: identical proxsuite solves give bit-identical results without the polish,
in one process (whatever the heap layout) and across processes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cdpr_model import qp as qp_module
from cdpr_model.qp import QPSettings, solve_box_qp

UNPOLISHED = QPSettings(eps_abs=1e-9, eps_rel=0.0, max_iter=1000, polish=False)
# A tension-distribution-like problem: 8 cables, 6 wrench equalities, two cables at their bounds.
_RNG = np.random.default_rng(7)
W = _RNG.normal(size=(6, 8))
TAU = np.array([10.0, 55.0, 120.0, 300.0, 80.0, 40.0, 200.0, 65.0])
WRENCH = W @ TAU
LOWER, UPPER = np.full(8, 10.0), np.full(8, 300.0)


def _solve() -> np.ndarray:
    return solve_box_qp(np.eye(8), np.zeros(8), LOWER, UPPER, W, WRENCH, settings=UNPOLISHED).x


def test_the_deterministic_proxsuite_build_is_loaded():
    assert qp_module.PROXSUITE_BUILD == "proxsuite_pywrap"
    assert qp_module.DETERMINISTIC_BUILD


def test_repeated_unpolished_solves_are_bit_identical_under_varying_heap_layout():
    first = _solve()
    assert np.max(np.abs(W @ first - WRENCH)) < 1e-6
    kept = []  # keep some solver results and arrays alive so workspaces land at other addresses
    for i in range(300):
        x = _solve()
        assert x.tobytes() == first.tobytes(), f"solve {i} differs by {np.max(np.abs(x - first)):.3g}"
        if i % 3 == 0:
            kept.append(np.empty(i % 17 + 1))


@pytest.mark.ros  # starts processes (fast tier: -m "not ros")
def test_unpolished_solves_are_bit_identical_across_processes():
    code = (
        f"import sys; sys.path.insert(0, {str(__import__('pathlib').Path(__file__).parent)!r}); "
        "import test_qp_determinism as t; sys.stdout.write(t._solve().tobytes().hex())"
    )
    outputs = {
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
        for _ in range(3)
    }
    assert outputs == {_solve().tobytes().hex()}
