"""Dense QPs with box constraints through proxsuite (every QP of the stack goes through here).

minimise 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub.

Each solve builds a fresh proxsuite problem (cold start). Warm starting was measured to move x
by up to 6.5e-4 at eps_abs 1e-6, so it is not used. proxsuite itself was measured here to return
results that differ by ~1e-14 between identical calls in one process (memory-alignment dependent
vectorisation), which would break bit-identical lockstep runs and replays. The solution is
therefore *polished*: the active set is read off proxsuite's primal/dual solution and the
equality-constrained KKT system of that active set is solved with numpy (a pure function of the
problem data). The polished point is accepted only if it is primal feasible and its multipliers
have the right signs; otherwise proxsuite's solution is returned (flag `polished` False).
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

    polished: bool = False

    @property
    def solved(self) -> bool:
        return self.status == STATUS_SOLVED and bool(np.all(np.isfinite(self.x)))


@dataclass(frozen=True)
class QPSettings:
    """Solver tolerances: eps_abs (absolute residual), eps_rel, max_iter."""

    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 1000
    polish: bool = True
    active_tolerance: float = 1e-7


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
    result = QPResult(
        x=np.array(res.x, copy=True),
        y=np.array(res.y, copy=True),
        z=z_all[:n_in],
        z_box=z_all[n_in:],
        status=status,
        iterations=int(res.info.iter),
        solve_time=elapsed,
    )
    if settings.polish and status == STATUS_SOLVED:
        polished = _polish(result, hessian, gradient, lower_box, upper_box, eq_matrix, eq_vector,
                           in_matrix, in_lower, in_upper, settings.active_tolerance)
        if polished is not None:
            return polished
    return result


def _near(values: np.ndarray, bounds: np.ndarray, tol: float) -> np.ndarray:
    """|value - bound| <= tol * max(1, |bound|) for finite bounds (infinite bounds never active)."""
    finite = np.isfinite(bounds)
    safe = np.where(finite, bounds, 0.0)
    return finite & (np.abs(values - safe) <= tol * np.maximum(1.0, np.abs(safe)))


def _polish(result: QPResult, hessian, gradient, lower_box, upper_box, eq_matrix, eq_vector,
            in_matrix, in_lower, in_upper, tol: float) -> QPResult | None:
    """Polished result for the active set read off `result` by the primal gaps (each gap scaled
    by its bound), or else by the multipliers' signs; None if neither verifies."""
    x = result.x
    gap_lower = _near(x, lower_box, tol)
    gap_upper = _near(x, upper_box, tol)
    cx = in_matrix @ x if in_matrix is not None and in_matrix.shape[0] else np.zeros(0)
    in_gap_lower = _near(cx, in_lower, tol) if cx.size else np.zeros(0, bool)
    in_gap_upper = _near(cx, in_upper, tol) if cx.size else np.zeros(0, bool)
    guesses = (
        (gap_lower, gap_upper & ~gap_lower, in_gap_lower, in_gap_upper & ~in_gap_lower),
        (result.z_box < -tol, result.z_box > tol, result.z < -tol, result.z > tol),
    )
    for at_lower, at_upper, in_lower_active, in_upper_active in guesses:
        polished = _solve_active_set(result, hessian, gradient, lower_box, upper_box, eq_matrix, eq_vector,
                                     in_matrix, in_lower, in_upper, tol, at_lower, at_upper,
                                     in_lower_active, in_upper_active)
        if polished is not None:
            return polished
    return None


def _solve_active_set(result: QPResult, hessian, gradient, lower_box, upper_box, eq_matrix, eq_vector,
                      in_matrix, in_lower, in_upper, tol: float, at_lower, at_upper,
                      in_active_lower, in_active_upper) -> QPResult | None:
    """Solve the KKT system with the given active set; None unless primal/dual feasible."""
    n = result.x.size
    fixed = at_lower | at_upper
    x_fixed = np.where(at_lower, lower_box, upper_box)
    rows, rhs = [], []
    if eq_matrix is not None and eq_matrix.shape[0]:
        rows.append(eq_matrix)
        rhs.append(eq_vector)
    if in_matrix is not None and in_matrix.shape[0]:
        active = in_active_lower | in_active_upper
        if np.any(active):
            rows.append(in_matrix[active])
            rhs.append(np.where(in_active_lower, in_lower, in_upper)[active])
    free = ~fixed
    nf = int(np.count_nonzero(free))
    e_mat = np.vstack(rows) if rows else np.zeros((0, n))
    e_vec = np.concatenate(rhs) if rhs else np.zeros(0)
    ne = e_mat.shape[0]
    if ne > nf:
        return None
    kkt = np.zeros((nf + ne, nf + ne))
    kkt[:nf, :nf] = hessian[np.ix_(free, free)]
    kkt[:nf, nf:] = e_mat[:, free].T
    kkt[nf:, :nf] = e_mat[:, free]
    xf_fixed = x_fixed[fixed]
    top = -gradient[free] - hessian[np.ix_(free, fixed)] @ xf_fixed
    bottom = e_vec - e_mat[:, fixed] @ xf_fixed
    try:
        sol = np.linalg.solve(kkt, np.concatenate((top, bottom)))
    except np.linalg.LinAlgError:
        return None
    xp = x_fixed.copy()
    xp[free] = sol[:nf]
    mult = sol[nf:]
    # multipliers: H x + g + E^T mult + z_box = 0 (proxsuite's sign convention)
    z_box = np.zeros(n)
    stationarity = hessian @ xp + gradient + e_mat.T @ mult
    z_box[fixed] = -stationarity[fixed]
    n_eq = 0 if eq_matrix is None else eq_matrix.shape[0]
    y = mult[:n_eq]
    z = np.zeros(0 if in_matrix is None else in_matrix.shape[0])
    if z.size:
        z[in_active_lower | in_active_upper] = mult[n_eq:]
    feas_tol = 1e-9 * max(1.0, float(np.max(np.abs(xp))))
    ok = bool(np.all(np.isfinite(xp))) and np.all(xp >= lower_box - feas_tol) and np.all(xp <= upper_box + feas_tol)
    pinned = _near(lower_box, upper_box, tol)  # lb == ub: the multiplier may take either sign
    ok = ok and np.all(z_box[at_lower & ~pinned] <= tol) and np.all(z_box[at_upper & ~pinned] >= -tol)
    if z.size:
        cx = in_matrix @ xp
        ok = ok and np.all(cx >= in_lower - feas_tol * max(1.0, float(np.max(np.abs(cx))))) and np.all(
            cx <= in_upper + feas_tol * max(1.0, float(np.max(np.abs(cx)))))
        ok = ok and np.all(z[in_active_lower] <= tol) and np.all(z[in_active_upper] >= -tol)
    if not ok:
        return None
    return QPResult(x=np.clip(xp, lower_box, upper_box), y=y, z=z, z_box=z_box, status=result.status,
                    iterations=result.iterations, solve_time=result.solve_time, polished=True)
