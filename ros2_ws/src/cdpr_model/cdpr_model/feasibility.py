"""Static wrench feasibility: can the cables, within their bounds, produce a given wrench?

Used by the tension manager (before and while releasing a cable) and by tests. The wrench to
produce for a static hold is w = -(w_g + w_e) (at rest the Coriolis term vanishes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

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
    """Fast yes/no: is there tau in the box with ||W tau - w|| <= tolerance? Stage 1 (minimum
    norm with W tau = w) of distribute_tensions without fallback; a solver failure counts as no."""
    return distribute_tensions(
        wrench_matrix, wrench, lower, upper, tolerance=tolerance, settings=_CHECK_SETTINGS, fallback=False
    ).feasible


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
    cost = np.zeros(wrench_matrix.shape[1])
    cost[cable_index] = 1.0
    res = linprog(cost, A_eq=wrench_matrix, b_eq=wrench, bounds=list(zip(lower, upper)), method="highs")
    if res.status != 0:
        return None
    return float(res.x[cable_index])
