"""The tension distribution of the stack (allocator (1), static holds, safety hold, feasibility).

One function, `distribute_tensions`, turns a wrench into cable tensions inside a box
[lower, upper] with the straight-cable wrench matrix W (6, m). Every caller uses it: the
allocator (cdpr_control.allocator), the static hold of a pose (`static_hold_tensions`: the
plant's initial command, the safety layer's hold target, check-plant's commands), the safety
hold's pose PD (cdpr_sim.safety) and the feasibility supervisor's yes/no check
(cdpr_model.feasibility.can_produce). Every QP goes through cdpr_model.qp (proxsuite).

Stages (with tau_p the preferred tensions, 0 when not given):

1. exact ("exact=True"): minimise ||tau - tau_p||^2  s.t.  W tau = w,  lower <= tau <= upper
   (the minimum-norm distribution (1) when tau_p = 0). Accepted when the solver reports solved
   and ||W tau - w|| <= tolerance. Solved with W tau = w eliminated (solve_exact_stage: cables
   with lower == upper fixed, tau = t_p + N z over the null space of W, proxsuite on z: 2
   variables instead of 8 for 8 cables; the same optimum, W tau = w to rounding).
2. least squares (fallback, or the only stage with exact=False):
   minimise ||W tau - w||^2 + rho ||tau - tau_p||^2  s.t.  lower <= tau <= upper
   (the closest wrench the bounds allow; rho small, only to pick one solution).
3. last resort (both QPs failed): tau_p if given, else the least-squares solution pinv(W) w,
   clipped to the box.

The returned tensions are always finite and inside [lower, upper] (clipped after every solve).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from .description import RobotDescription
from .dynamics import total_wrench
from .kinematics import straight_wrench_matrix
from .qp import STATUS_INFEASIBLE, STATUS_SOLVED, QPResult, QPSettings, solve_box_qp

DISTRIBUTION_EXACT = 0  # W tau = w within tolerance
DISTRIBUTION_LEAST_SQUARES = 1  # closest wrench within the bounds (stage 2)
DISTRIBUTION_CLIPPED = 2  # both QPs failed: stage 3


@dataclass(frozen=True)
class TensionDistribution:
    """tensions (m,) [N]; feasible: ||W tau - w|| <= tolerance; status: DISTRIBUTION_*;
    qp_status: cdpr_model.qp status of the last QP; wrench_error ||W tau - w|| [N, N m] (mixed
    norm); solve_time [s] (wall clock, all QPs); iterations (all QPs)."""

    tensions: np.ndarray
    feasible: bool
    status: int
    qp_status: int
    wrench_error: float
    solve_time: float
    iterations: int


def distribute_tensions(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    preferred: np.ndarray | None = None,
    regularization: float = 1e-10,
    tolerance: float = 1e-6,
    settings: QPSettings = QPSettings(),
    exact: bool = True,
    fallback: bool = True,
) -> TensionDistribution:
    """Tensions producing `wrench` (6,) [N, N m] with W = `wrench_matrix` (6, m) in [lower, upper] (m,) [N].

    preferred (m,) [N]: tau_p of the stages above (None: 0, the minimum-norm solution);
    regularization rho [-] of stage 2; tolerance [N, N m] on ||W tau - w|| for `feasible`;
    settings: solver settings of both QPs; exact=False skips stage 1; fallback=False returns the
    result of stage 1 even when it failed (status DISTRIBUTION_CLIPPED, tensions clipped).
    """
    m = wrench_matrix.shape[1]
    solve_time, iterations = 0.0, 0
    if exact:
        solution, first = solve_exact_stage(wrench_matrix, wrench, lower, upper, preferred, settings)
        solve_time, iterations = first.solve_time, first.iterations
        finite = bool(np.isfinite(solution).all())
        tensions = np.clip(solution, lower, upper) if finite else np.clip(np.zeros(m), lower, upper)
        error = _norm(wrench_matrix @ tensions - wrench)
        if finite and first.status == STATUS_SOLVED and error <= tolerance:
            return TensionDistribution(tensions, True, DISTRIBUTION_EXACT, first.status, error, solve_time, iterations)
        if not fallback:
            return TensionDistribution(
                tensions, False, DISTRIBUTION_CLIPPED, first.status, error, solve_time, iterations
            )
    hessian = wrench_matrix.T @ wrench_matrix + regularization * _identity(m)
    if preferred is None:
        gradient = -wrench_matrix.T @ wrench
    else:
        gradient = -(wrench_matrix.T @ wrench + regularization * np.asarray(preferred, dtype=float))
    lsq = solve_box_qp(hessian, gradient, lower, upper, settings=settings)
    solve_time += lsq.solve_time
    iterations += lsq.iterations
    if lsq.solved:
        tensions, status, qp_status = np.clip(lsq.x, lower, upper), DISTRIBUTION_LEAST_SQUARES, lsq.status
    else:
        guess = np.linalg.pinv(wrench_matrix) @ wrench if preferred is None else np.asarray(preferred, dtype=float)
        tensions = np.clip(guess if np.isfinite(guess).all() else lower, lower, upper)
        status, qp_status = DISTRIBUTION_CLIPPED, STATUS_INFEASIBLE if lsq.status == STATUS_SOLVED else lsq.status
    error = _norm(wrench_matrix @ tensions - wrench)
    return TensionDistribution(tensions, error <= tolerance, status, qp_status, error, solve_time, iterations)


def solve_exact_stage(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    preferred: np.ndarray | None = None,
    settings: QPSettings = QPSettings(),
) -> tuple[np.ndarray, QPResult]:
    """Stage 1: (tensions (m,) [N], the QP's result). Solved in the null space of W
    (_null_space_stage) when the free cables leave redundancy and W has full row rank; else as
    the full QP: minimise 1/2 ||tau - tau_p||^2 s.t. W tau = w, lower <= tau <= upper."""
    reduced = _null_space_stage(wrench_matrix, wrench, lower, upper, preferred, settings)
    if reduced is not None:
        return reduced
    m = wrench_matrix.shape[1]
    gradient = _zeros(m) if preferred is None else -np.asarray(preferred, dtype=float)
    first = solve_box_qp(_identity(m), gradient, lower, upper, wrench_matrix, wrench, settings=settings)
    return first.x, first


def _null_space_stage(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    preferred: np.ndarray | None,
    settings: QPSettings,
) -> tuple[np.ndarray, QPResult] | None:
    """Stage 1 with W tau = w eliminated (the same optimum, fewer variables); None when it does not apply.

    A cable with lower == upper is fixed at that value and its column moves to the right-hand
    side (w_f = w - W_pinned tau_pinned). The free tensions are tau_f = t_p + N z with t_p the
    minimum-norm solution of W_f t = w_f and N (k, r) an orthonormal basis of the null space of
    W_f (k free cables, r = k - 6), both from one QR factorisation of W_f^T. As t_p is orthogonal
    to N, ||tau_f - tau_p||^2 = ||z||^2 + 2 z^T N^T (t_p - tau_p) + const, so proxsuite solves

        minimise 1/2 ||z||^2 + (N^T (t_p - tau_p))^T z  s.t.  lower_f - t_p <= N z <= upper_f - t_p

    (r variables, k two-sided rows; 8 cables: 2 variables and 8 rows instead of 8 variables, 6
    equality rows and a box). W tau = w then holds to rounding. None (the caller solves the full
    QP) when a lower bound exceeds its upper bound or is NaN, when no redundancy is left (k <= 6),
    or when W_f is rank deficient."""
    free = lower < upper
    all_free = bool(free.all())
    if all_free:
        free_matrix, free_wrench, free_lower, free_upper = wrench_matrix, wrench, lower, upper
    else:
        if not (lower <= upper).all():
            return None
        pinned = ~free
        free_matrix = wrench_matrix[:, free]
        free_wrench = wrench - wrench_matrix[:, pinned] @ lower[pinned]
        free_lower, free_upper = lower[free], upper[free]
    basis = _null_space_basis(free_matrix, free_wrench)
    if basis is None:
        return None
    particular, null_space = basis[:, 0], basis[:, 1:]
    offset = particular if preferred is None else particular - np.asarray(preferred, dtype=float)[free]
    result = solve_box_qp(
        _identity(null_space.shape[1]),
        null_space.T @ offset,
        None,
        None,
        in_matrix=null_space,
        in_lower=free_lower - particular,
        in_upper=free_upper - particular,
        settings=settings,
    )
    free_tensions = particular + null_space @ result.x
    if all_free:
        return free_tensions, result
    tensions = np.array(lower, dtype=float)
    tensions[free] = free_tensions
    return tensions, result


_RANK_TOLERANCE = 1e-10  # smallest |R_ii| / largest |R_ii| of W_f^T = Q R counted as full row rank


def _null_space_basis(wrench_matrix: np.ndarray, wrench: np.ndarray) -> np.ndarray | None:
    """[t_p, N] (k, 1 + r): t_p (k,) the minimum-norm solution of W t = w, N (k, r) an orthonormal
    basis of the null space of W (n, k), r = k - n >= 1, from the QR factorisation W^T = Q R
    (LAPACK dgeqrf; t_p = Q_1 R^-T w, N = Q_2, applied with dormqr). None when r < 1 or when W is
    rank deficient (min |R_ii| <= 1e-10 max |R_ii|). Non-finite W or w give a non-finite basis (and
    tensions), which distribute_tensions treats as a failed stage, as it does for the full QP."""
    rows, k = wrench_matrix.shape
    if k <= rows:
        return None
    factor, tau, _work, info = lapack.dgeqrf(wrench_matrix.T)
    diagonal = [abs(value) for value in factor.diagonal().tolist()]  # (n floats: Python beats numpy calls here)
    if info != 0 or not min(diagonal) > _RANK_TOLERANCE * max(diagonal):
        return None
    coefficients, info = lapack.dtrtrs(factor[:rows], wrench, lower=0, trans=1)  # R^T y = w
    if info != 0:
        return None
    columns = _basis_template(k, rows).copy(order="F")
    columns[:rows, 0] = coefficients
    basis: np.ndarray
    basis, _work, info = lapack.dormqr("L", "N", factor, tau, columns, 64 * columns.shape[1])  # Q [y 0; 0 I]
    return None if info != 0 else basis


@functools.cache
def _basis_template(k: int, rows: int) -> np.ndarray:
    """[0 0; 0 I] (k, 1 + k - rows), read-only: the columns Q maps to [t_p, N] (y goes in column 0)."""
    template = np.zeros((k, 1 + k - rows), order="F")
    template[rows:, 1:] = np.eye(k - rows)
    template.flags.writeable = False
    return template


@functools.cache
def _identity(m: int) -> np.ndarray:
    """I (m, m), read-only (built once per size: the Hessian of stage 1)."""
    eye = np.eye(m)
    eye.flags.writeable = False
    return eye


@functools.cache
def _zeros(m: int) -> np.ndarray:
    """0 (m,), read-only (the gradient of stage 1 without preferred tensions)."""
    zero = np.zeros(m)
    zero.flags.writeable = False
    return zero


def _norm(vector: np.ndarray) -> float:
    """||v||_2 as np.linalg.norm computes it for a real 1-D vector (sqrt(v . v)), without its overhead."""
    return math.sqrt(float(vector.dot(vector)))


def static_hold_wrench(gravity_wrench: np.ndarray, external_wrench: np.ndarray | None = None) -> np.ndarray:
    """Wrench the cables must produce to hold the platform at rest: -(w_g + w_e) [N, N m] (eq. (3)
    with zero velocity and acceleration: the Coriolis term vanishes)."""
    return -total_wrench(gravity_wrench, external_wrench)


def static_hold_tensions(
    description: RobotDescription,
    position: np.ndarray,
    orientation: np.ndarray,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    external_wrench: np.ndarray | None = None,
) -> np.ndarray:
    """Minimum-norm tensions [N] in [lower, upper] (default [tau_min, tau_max]) holding the
    platform at rest at position p (3,) [m], ZYX orientation theta (3,) [rad] against gravity
    (and external_wrench (6,) when given); the closest wrench when the hold is infeasible."""
    lower = description.tension_min if lower is None else lower
    upper = description.tension_max if upper is None else upper
    w_matrix = straight_wrench_matrix(description.exit_points, description.anchors, position, orientation)
    wrench = static_hold_wrench(description.gravity_wrench, external_wrench)
    return distribute_tensions(w_matrix, wrench, lower, upper).tensions


__all__ = [
    "DISTRIBUTION_CLIPPED",
    "DISTRIBUTION_EXACT",
    "DISTRIBUTION_LEAST_SQUARES",
    "TensionDistribution",
    "distribute_tensions",
    "solve_exact_stage",
    "static_hold_tensions",
    "static_hold_wrench",
]
