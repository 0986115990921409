"""Tension distribution (1): the cable tensions that produce a commanded wrench.

    minimise ||tau||^2  s.t.  W tau = w_cmd,  lower <= tau <= upper

with W (6, m) the straight-cable wrench matrix at the measured pose and [lower, upper] the managed
tension bounds (upper = (I - S(t)) tau_max, docs/design.md §7). When the wrench cannot be produced
inside the bounds (solver status not solved, or ||W tau - w|| above the tolerance) the allocator
falls back to bounded least squares on the wrench

    minimise ||W tau - w_cmd||^2 + rho ||tau||^2  s.t.  lower <= tau <= upper

(rho tiny, only to pick one solution), and flags the result infeasible. If that solve fails too,
the last resort is the unconstrained least-squares solution clipped to the bounds. The returned
tensions are always finite and inside [lower, upper] (clipped after every solve).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdpr_model.description import RobotDescription
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.qp import STATUS_INFEASIBLE, STATUS_SOLVED, QPSettings, solve_box_qp

ALLOCATION_EXACT = 0  # W tau = w within tolerance
ALLOCATION_LEAST_SQUARES = 1  # infeasible wrench: closest wrench within the bounds
ALLOCATION_CLIPPED = 2  # both QPs failed: clipped least-squares tensions


@dataclass(frozen=True)
class AllocationResult:
    """tensions (m,) [N]; feasible: W tau = w within tolerance; status: ALLOCATION_*;
    qp_status: cdpr_model.qp status of the last QP; wrench_error ||W tau - w|| [N, N m] (mixed
    norm); solve_time [s] (wall clock, all QPs); iterations (all QPs)."""

    tensions: np.ndarray
    feasible: bool
    status: int
    qp_status: int
    wrench_error: float
    solve_time: float
    iterations: int


@dataclass(frozen=True)
class AllocatorSettings:
    """wrench_tolerance [N, N m]: largest ||W tau - w|| counted as feasible;
    least_squares_regularization rho [-] of the infeasible fallback; qp: solver tolerances."""

    wrench_tolerance: float = 1e-6
    least_squares_regularization: float = 1e-10
    qp: QPSettings = QPSettings()


class TensionAllocator:
    """Minimum-norm tension distribution (1) with the least-squares fallback."""

    def __init__(self, settings: AllocatorSettings = AllocatorSettings()) -> None:
        self.settings = settings

    def allocate(self, wrench_matrix: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> AllocationResult:
        """Tensions for the wrench `wrench` (6,) with W = `wrench_matrix` (6, m), bounds (m,)."""
        m = wrench_matrix.shape[1]
        exact = solve_box_qp(np.eye(m), np.zeros(m), lower, upper, wrench_matrix, wrench, settings=self.settings.qp)
        tensions = np.clip(exact.x, lower, upper) if np.all(np.isfinite(exact.x)) else None
        solve_time, iterations = exact.solve_time, exact.iterations
        if tensions is not None:
            error = float(np.linalg.norm(wrench_matrix @ tensions - wrench))
            if exact.status == STATUS_SOLVED and error <= self.settings.wrench_tolerance:
                return AllocationResult(tensions, True, ALLOCATION_EXACT, exact.status, error, solve_time, iterations)
        rho = self.settings.least_squares_regularization
        lsq = solve_box_qp(
            wrench_matrix.T @ wrench_matrix + rho * np.eye(m), -wrench_matrix.T @ wrench, lower, upper, settings=self.settings.qp
        )
        solve_time += lsq.solve_time
        iterations += lsq.iterations
        if lsq.solved:
            tensions, status, qp_status = np.clip(lsq.x, lower, upper), ALLOCATION_LEAST_SQUARES, lsq.status
        else:
            guess = np.linalg.pinv(wrench_matrix) @ wrench
            tensions = np.clip(guess if np.all(np.isfinite(guess)) else lower, lower, upper)
            status, qp_status = ALLOCATION_CLIPPED, STATUS_INFEASIBLE if lsq.status == STATUS_SOLVED else lsq.status
        error = float(np.linalg.norm(wrench_matrix @ tensions - wrench))
        feasible = error <= self.settings.wrench_tolerance
        return AllocationResult(tensions, feasible, status, qp_status, error, solve_time, iterations)

    def allocate_at(self, description: RobotDescription, state: np.ndarray, wrench: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray) -> AllocationResult:
        """allocate() with W = straight_wrench_matrix at the measured pose of `state` (12,)."""
        wrench_matrix = straight_wrench_matrix(description.exit_points, description.anchors, state[0:3], state[3:6])
        return self.allocate(wrench_matrix, wrench, lower, upper)
