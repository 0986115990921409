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
from cdpr_model.distribution import DISTRIBUTION_CLIPPED as ALLOCATION_CLIPPED
from cdpr_model.distribution import DISTRIBUTION_EXACT as ALLOCATION_EXACT
from cdpr_model.distribution import DISTRIBUTION_LEAST_SQUARES as ALLOCATION_LEAST_SQUARES
from cdpr_model.distribution import TensionDistribution as AllocationResult
from cdpr_model.distribution import distribute_tensions
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.qp import QPSettings
from cdpr_model.types import orientation, position


@dataclass(frozen=True)
class AllocatorSettings:
    """wrench_tolerance [N, N m]: largest ||W tau - w|| counted as feasible;
    least_squares_regularization rho [-] of the infeasible fallback; qp: solver tolerances."""

    wrench_tolerance: float = 1e-6
    least_squares_regularization: float = 1e-10
    qp: QPSettings = QPSettings()


class TensionAllocator:
    """Minimum-norm tension distribution (1) with the least-squares fallback
    (cdpr_model.distribution.distribute_tensions with the allocator's settings)."""

    def __init__(self, settings: AllocatorSettings = AllocatorSettings()) -> None:
        self.settings = settings

    def allocate(
        self, wrench_matrix: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> AllocationResult:
        """Tensions for the wrench `wrench` (6,) with W = `wrench_matrix` (6, m), bounds (m,)."""
        s = self.settings
        return distribute_tensions(
            wrench_matrix,
            wrench,
            lower,
            upper,
            regularization=s.least_squares_regularization,
            tolerance=s.wrench_tolerance,
            settings=s.qp,
        )

    def allocate_at(
        self, description: RobotDescription, state: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> AllocationResult:
        """allocate() with W = straight_wrench_matrix at the measured pose of `state` (12,)."""
        wrench_matrix = straight_wrench_matrix(
            description.exit_points, description.anchors, position(state), orientation(state)
        )
        return self.allocate(wrench_matrix, wrench, lower, upper)


__all__ = [
    "ALLOCATION_CLIPPED",
    "ALLOCATION_EXACT",
    "ALLOCATION_LEAST_SQUARES",
    "AllocationResult",
    "AllocatorSettings",
    "TensionAllocator",
]
