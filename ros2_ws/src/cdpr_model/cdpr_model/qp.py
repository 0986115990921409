"""Dense QPs with box constraints through proxsuite (every QP of the stack goes through here).

minimise 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub.

Each solve builds a fresh proxsuite problem (cold start): results then depend only on the
problem data, which keeps lockstep runs and replays bit-identical. Warm starting was measured
to move x by up to 6.5e-4 at eps_abs 1e-6, so it is not used.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from proxsuite import proxqp

STATUS_SOLVED = 0
STATUS_MAX_ITER = 1
STATUS_INFEASIBLE = 2

_STATUS = {
    proxqp.QPSolverOutput.PROXQP_SOLVED: STATUS_SOLVED,
    proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: STATUS_MAX_ITER,
    proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: STATUS_INFEASIBLE,
    proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: STATUS_INFEASIBLE,
    proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: STATUS_INFEASIBLE,
}


@dataclass(frozen=True)
class QPResult:
    """Solution x, dual variables (y equality, z inequality, z_box box), status and timing."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    z_box: np.ndarray
    status: int
    iterations: int
    solve_time: float

    @property
    def solved(self) -> bool:
        return self.status == STATUS_SOLVED and bool(np.all(np.isfinite(self.x)))


@dataclass(frozen=True)
class QPSettings:
    """Solver tolerances: eps_abs (absolute residual), eps_rel, max_iter."""

    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 1000


def solve_box_qp(
    hessian: np.ndarray,
    gradient: np.ndarray,
    lower_box: np.ndarray,
    upper_box: np.ndarray,
    eq_matrix: np.ndarray | None = None,
    eq_vector: np.ndarray | None = None,
    in_matrix: np.ndarray | None = None,
    in_lower: np.ndarray | None = None,
    in_upper: np.ndarray | None = None,
    settings: QPSettings = QPSettings(),
) -> QPResult:
    """Solve the dense box-constrained QP above with proxsuite (cold start)."""
    n = gradient.shape[0]
    n_eq = 0 if eq_matrix is None else eq_matrix.shape[0]
    n_in = 0 if in_matrix is None else in_matrix.shape[0]
    qp = proxqp.dense.QP(n, n_eq, n_in, True)
    qp.settings.eps_abs = settings.eps_abs
    qp.settings.eps_rel = settings.eps_rel
    qp.settings.max_iter = settings.max_iter
    qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
    qp.settings.verbose = False
    start = time.perf_counter()
    qp.init(hessian, gradient, eq_matrix, eq_vector, in_matrix, in_lower, in_upper, lower_box, upper_box)
    qp.solve()
    elapsed = time.perf_counter() - start
    res = qp.results
    status = _STATUS.get(res.info.status, STATUS_INFEASIBLE)
    z_all = np.array(res.z, copy=True)
    return QPResult(
        x=np.array(res.x, copy=True),
        y=np.array(res.y, copy=True),
        z=z_all[:n_in],
        z_box=z_all[n_in:],
        status=status,
        iterations=int(res.info.iter),
        solve_time=elapsed,
    )
