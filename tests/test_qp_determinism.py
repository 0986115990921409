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


def _fresh_object_solve(problem: tuple, settings: QPSettings) -> tuple[bytes, bytes, bytes, int]:
    """The same QP through a new proxsuite object (how cdpr_model.qp solved before it re-used objects)."""
    hessian, gradient, lower, upper, eq_matrix, eq_vector = problem
    qp = qp_module.proxqp.dense.QP(gradient.size, eq_matrix.shape[0], 0, True)
    qp.settings.eps_abs, qp.settings.eps_rel, qp.settings.max_iter = (
        settings.eps_abs,
        settings.eps_rel,
        settings.max_iter,
    )
    qp.settings.preconditioner_max_iter = settings.ruiz_iterations
    qp.settings.default_mu_eq = settings.mu_eq
    qp.settings.initial_guess = qp_module.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
    qp.init(hessian, gradient, eq_matrix, eq_vector, None, None, None, lower, upper)
    qp.solve()
    res = qp.results
    return res.x.tobytes(), res.y.tobytes(), res.z.tobytes(), res.info.iter


def _problems() -> list[tuple]:
    """Allocator-like problems of one shape: feasible ones, an infeasible one (wrench beyond the
    box) and one with a pinned cable (lower == upper), in a fixed pseudo-random order."""
    rng = np.random.default_rng(11)
    out = []
    for k in range(12):
        w_matrix = rng.normal(size=(6, 8))
        tau = rng.uniform(10.0, 300.0, 8)
        lower, upper = np.full(8, 10.0), np.full(8, 300.0)
        if k == 4:
            tau = tau * 50.0  # beyond the box: not solvable exactly
        if k == 7:
            lower[1] = upper[1] = tau[1]
        out.append((np.eye(8), rng.normal(size=8) if k % 3 else np.zeros(8), lower, upper, w_matrix, w_matrix @ tau))
    return out


@pytest.mark.parametrize("ruiz_iterations", [5, 10])
def test_a_reused_solver_object_gives_the_bits_of_a_fresh_one_in_any_order(ruiz_iterations):
    settings = QPSettings(eps_abs=1e-9, eps_rel=0.0, max_iter=1000, polish=False, ruiz_iterations=ruiz_iterations)
    other_ruiz = QPSettings(  # another Ruiz count and proxsuite's own initial mu_eq
        eps_abs=1e-9, eps_rel=0.0, max_iter=1000, polish=False, ruiz_iterations=15 - ruiz_iterations, mu_eq=1e-3
    )
    problems = _problems()
    expected = [_fresh_object_solve(p, settings) for p in problems]
    assert len({e[0] for e in expected}) == len(problems)  # the problems really differ
    order = list(range(len(problems))) * 3
    np.random.default_rng(5).shuffle(order)
    for i in order:
        r = solve_box_qp(*problems[i], settings=settings)
        got = (r.x.tobytes(), r.y.tobytes(), np.concatenate((r.z, r.z_box)).tobytes(), r.iterations)
        assert got == expected[i], f"problem {i} differs from a fresh solver object"
        # solves with other settings in between (other cached objects: fewer iterations, other
        # Ruiz iteration count and mu_eq) change nothing
        solve_box_qp(*problems[(i + 1) % len(problems)], settings=QPSettings(max_iter=3, polish=False))
        solve_box_qp(*problems[(i + 2) % len(problems)], settings=other_ruiz)
    # these are real settings: they give other bits on some problem
    assert any(_fresh_object_solve(p, other_ruiz)[0] != e[0] for p, e in zip(problems, expected))


def test_results_do_not_alias_the_solver_object_and_threads_get_their_own():
    import threading

    problems = _problems()
    first = solve_box_qp(*problems[0], settings=UNPOLISHED)
    kept = first.x.copy()
    solve_box_qp(*problems[1], settings=UNPOLISHED)
    assert first.x.tobytes() == kept.tobytes()  # the next solve did not overwrite the returned arrays
    results: dict[int, list[bytes]] = {}

    def worker(k: int) -> None:
        results[k] = [solve_box_qp(*p, settings=UNPOLISHED).x.tobytes() for p in problems for _ in range(5)]

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    expected = [_fresh_object_solve(p, UNPOLISHED)[0] for p in problems for _ in range(5)]
    assert all(results[k] == expected for k in range(3))
