"""Static wrench feasibility: can the cables, within their bounds, produce a given wrench?

Used by the tension manager (before and while releasing a cable) and by tests. The wrench to
produce for a static hold is w = -(w_g + w_e) (at rest the Coriolis term vanishes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.linalg import _umath_linalg  # the gufunc behind numpy.linalg.solve (line_certificate)

from .distribution import distribute_tensions, static_hold_wrench
from .qp import QPSettings


@dataclass(frozen=True)
class FeasibilityResult:
    """feasible: ||W tau - w|| <= tolerance with bounds respected; tensions [N]; residual [N, N m]."""

    feasible: bool
    tensions: np.ndarray
    residual: float


hold_wrench = static_hold_wrench  # -(w_g + w_e) [N, N m]


def wrench_feasibility(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tolerance: float = 1e-6,
) -> FeasibilityResult:
    """Minimum-norm tensions with W tau = w inside [lower, upper], or the closest wrench if none
    (cdpr_model.distribution.distribute_tensions), as a FeasibilityResult."""
    result = distribute_tensions(wrench_matrix, wrench, lower, upper, tolerance=tolerance)
    return FeasibilityResult(result.feasible, result.tensions, result.wrench_error)


# The supervisor's yes/no check: stage 1 of the distribution only, a few iterations, unpolished
# (only the residual's comparison with the tolerance is used).
_CHECK_SETTINGS = QPSettings(eps_abs=1e-9, max_iter=200, polish=False)


def can_produce(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tolerance: float = 1e-6,
) -> bool:
    """Fast yes/no: is there tau in the box with ||W tau - w|| <= tolerance? First a one-line
    certificate (`line_certificate`: a box point with an explicit residual <= tolerance, when the
    free tensions leave one free direction), else stage 1 (minimum norm with W tau = w) of
    distribute_tensions without fallback; a solver failure counts as no."""
    if line_certificate(wrench_matrix, wrench, lower, upper, tolerance):
        return True
    return distribute_tensions(
        wrench_matrix, wrench, lower, upper, tolerance=tolerance, settings=_CHECK_SETTINGS, fallback=False
    ).feasible


# Minimum slack [N per N of the largest bound] of the certificate's point to every bound of a free
# tension: far inside the box, where stage 1's QP converges to a point with a residual far below the
# tolerance as well (the certificate then gives the answer the QP gives).
_CERTIFICATE_SLACK = 1e-6


def line_certificate(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tolerance: float = 1e-6,
) -> bool:
    """True when a tension vector inside [lower, upper] (m,) [N] with ||W tau - w|| <= tolerance
    [N, N m] is found on the solution line of W tau = w; False: not decided (ask the QP).

    Applies when the free tensions (lower < upper; the others are fixed at lower == upper) number
    n + 1 for W (n, m) of rank n: then the solutions of W tau = w form one line tau_p + s v. With
    k the last free tension and A the n other free columns (nonsingular, else not decided), one
    solve A [y z] = [w - W_fixed tau_fixed, W_k] gives tau_p = (y, 0) and v = (-z, 1). The box
    cuts the line to an interval of s; its midpoint, if it keeps a slack of _CERTIFICATE_SLACK x
    max|bound| to every free bound, is clipped to the box and accepted only if its residual,
    computed as stage 1 computes it, is <= tolerance (so a True is always a valid answer, whatever
    the rounding of the line). The feasibility supervisor's checks (one cable fixed at tau_min,
    m = 8, n = 6) are of this kind: one 6 x 6 solve instead of a QP.
    """
    n = wrench_matrix.shape[0]
    low, high = lower.tolist(), upper.tolist()
    free = [j for j, (lo_j, up_j) in enumerate(zip(low, high)) if lo_j < up_j]
    if len(free) != n + 1 or not all(lo_j <= up_j for lo_j, up_j in zip(low, high)):
        return False  # (another shape, or an empty box (NaN bounds included): not decided)
    if not all(math.isfinite(v) for v in low) or not all(math.isfinite(v) for v in high):
        return False
    k = free[-1]
    rest = free[:-1]
    free_columns = wrench_matrix[:, free]  # (n, n + 1): A then W_k
    columns = np.empty((n, 2))
    columns[:, 1] = free_columns[:, n]
    columns[:, 0] = wrench
    for j, lo_j in enumerate(low):
        if j not in free:
            columns[:, 0] -= wrench_matrix[:, j] * lo_j
    with np.errstate(all="ignore"):  # singular A: non-finite values, rejected below
        solved = _umath_linalg.solve(free_columns[:, :n], columns, signature="dd->d")
    base, direction = solved[:, 0].tolist(), solved[:, 1].tolist()
    if not all(math.isfinite(v) for v in base) or not all(math.isfinite(v) for v in direction):
        return False
    # tau_j = base_j - s direction_j (j in rest), tau_k = s
    s_low, s_high = low[k], high[k]
    for j, b_j, d_j in zip(rest, base, direction):
        if d_j > 0.0:
            s_low, s_high = max(s_low, (b_j - high[j]) / d_j), min(s_high, (b_j - low[j]) / d_j)
        elif d_j < 0.0:
            s_low, s_high = max(s_low, (b_j - low[j]) / d_j), min(s_high, (b_j - high[j]) / d_j)
        elif not low[j] < b_j < high[j]:
            return False
    if not s_low < s_high:  # (NaN: False)
        return False
    s = 0.5 * (s_low + s_high)
    slack = _CERTIFICATE_SLACK * max(1.0, max(abs(v) for v in low), max(abs(v) for v in high))
    tensions = list(low)  # the fixed tensions at their bound
    tensions[k] = s
    for j, b_j, d_j in zip(rest, base, direction):
        tensions[j] = b_j - s * d_j
    if not all(low[j] + slack <= tensions[j] <= high[j] - slack for j in free):
        return False
    clipped = np.minimum(upper, np.maximum(lower, np.array(tensions)))
    residual = wrench_matrix @ clipped - wrench
    return bool(math.sqrt(float(residual.dot(residual))) <= tolerance)


def lowest_feasible_upper_bound(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    cable_index: int,
) -> float | None:
    """Smallest tension of cable `cable_index` (0-based) with which W tau = w stays feasible.

    Linear programme min tau_j s.t. W tau = w, lower <= tau <= upper (HiGHS). Returns None when
    the wrench is infeasible even with the current bounds. When the cable can be released to its
    lower bound (one fast least-squares check) the linear programme is skipped.
    """
    at_lower = upper.copy()
    at_lower[cable_index] = lower[cable_index]
    if can_produce(wrench_matrix, wrench, lower, at_lower):
        return float(lower[cable_index])
    from scipy.optimize import linprog  # here: every process that loads a scenario imports this module

    cost = np.zeros(wrench_matrix.shape[1])
    cost[cable_index] = 1.0
    res = linprog(cost, A_eq=wrench_matrix, b_eq=wrench, bounds=list(zip(lower, upper)), method="highs")
    if res.status != 0:
        return None
    return float(res.x[cable_index])
