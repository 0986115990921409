"""Static wrench feasibility: can the cables, within their bounds, produce a given wrench?

Used by the tension manager (before and while releasing a cable) and by tests. The wrench to
produce for a static hold is w = -(w_g + w_e) (at rest the Coriolis term vanishes).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from .qp import QPSettings, solve_box_qp


@dataclass(frozen=True)
class FeasibilityResult:
    """feasible: ||W tau - w|| <= tolerance with bounds respected; tensions [N]; residual [N, N m]."""

    feasible: bool
    tensions: np.ndarray
    residual: float


def hold_wrench(gravity_wrench: np.ndarray, external_wrench: np.ndarray | None = None) -> np.ndarray:
    """Wrench the cables must produce to hold the platform at rest: -(w_g + w_e) [N, N m]."""
    total = np.array(gravity_wrench, dtype=float)
    if external_wrench is not None:
        total = total + external_wrench
    return -total


def wrench_feasibility(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tolerance: float = 1e-6,
) -> FeasibilityResult:
    """Minimum-norm tensions with W tau = w inside [lower, upper], or the closest wrench if none.

    Stage 1: bounded least squares min ||W tau - w||^2 (+ 1e-10 ||tau||^2) over the box decides
    feasibility; stage 2 (if feasible): min ||tau||^2 s.t. W tau = w inside the box.
    """
    m = wrench_matrix.shape[1]
    hessian = wrench_matrix.T @ wrench_matrix + 1e-10 * np.eye(m)
    lsq = solve_box_qp(hessian, -wrench_matrix.T @ wrench, lower, upper, settings=QPSettings(eps_abs=1e-12))
    tensions = np.clip(lsq.x, lower, upper)
    residual = float(np.linalg.norm(wrench_matrix @ tensions - wrench))
    if residual > tolerance:
        return FeasibilityResult(False, tensions, residual)
    exact = solve_box_qp(np.eye(m), np.zeros(m), lower, upper, wrench_matrix, wrench)
    if exact.solved:
        tensions = np.clip(exact.x, lower, upper)
        residual = float(np.linalg.norm(wrench_matrix @ tensions - wrench))
    return FeasibilityResult(residual <= tolerance, tensions, residual)


def can_produce(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tolerance: float = 1e-6,
) -> bool:
    """Fast yes/no: is there tau in the box with ||W tau - w|| <= tolerance? One minimum-norm QP
    with W tau = w as equality (well conditioned, a few iterations; not polished: only the
    residual's comparison with the tolerance is used). A solver failure counts as no."""
    m = wrench_matrix.shape[1]
    exact = solve_box_qp(np.eye(m), np.zeros(m), lower, upper, wrench_matrix, wrench,
                         settings=QPSettings(eps_abs=1e-9, max_iter=200, polish=False))
    if not exact.solved:
        return False
    tensions = np.clip(exact.x, lower, upper)
    return bool(np.linalg.norm(wrench_matrix @ tensions - wrench) <= tolerance)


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
