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

Scaled fallback (an allocator built with a hold wrench, `TensionAllocator(settings, hold_wrench)`,
e.g. cdpr_model.feasibility.hold_wrench(robot.gravity_wrench) = -(w_g + w_e) with the known
external wrench w_e): before the least squares, the wrench is split into the part that holds the
platform and the rest, dw = w_cmd - w_hold, and the rest is scaled as far as the bounds allow:

    s* = max s  s.t.  W tau = w_hold + s dw,  lower <= tau <= upper,  0 <= s <= 1,

then (1) is solved for w_hold + s dw with s = s* - 1e-6 (result status ALLOCATION_SCALED,
`scale` = s; the LP as a proxsuite QP with a tiny regularisation, bisection on s if (1) is not
exact there: cdpr_model.distribution stage 2'). The direction of the commanded acceleration is
kept, and torques are never traded for forces as the unweighted least
squares does. If w_hold itself is infeasible, the least-squares fallback as above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdpr_model.description import RobotDescription
from cdpr_model.distribution import DISTRIBUTION_CLIPPED as ALLOCATION_CLIPPED
from cdpr_model.distribution import DISTRIBUTION_EXACT as ALLOCATION_EXACT
from cdpr_model.distribution import DISTRIBUTION_LEAST_SQUARES as ALLOCATION_LEAST_SQUARES
from cdpr_model.distribution import DISTRIBUTION_SCALED as ALLOCATION_SCALED
from cdpr_model.distribution import TensionDistribution as AllocationResult
from cdpr_model.distribution import distribute_tensions
from cdpr_model.feasibility import hold_wrench
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.qp import QPSettings
from cdpr_model.types import orientation, position

INFEASIBLE_FALLBACKS = ("least_squares", "scaled")  # AllocatorSettings.infeasible_fallback


@dataclass(frozen=True)
class AllocatorSettings:
    """wrench_tolerance [N, N m]: largest ||W tau - w|| counted as feasible;
    least_squares_regularization rho [-] of the infeasible fallback; qp: solver tolerances;
    infeasible_fallback: "least_squares" (docs/design.md §7, the contract's default) or "scaled"
    (keep the hold wrench, scale the rest: module docstring)."""

    wrench_tolerance: float = 1e-6
    least_squares_regularization: float = 1e-10
    qp: QPSettings = QPSettings()
    infeasible_fallback: str = "least_squares"

    def __post_init__(self) -> None:
        if self.infeasible_fallback not in INFEASIBLE_FALLBACKS:
            raise ValueError(
                f"infeasible_fallback: must be one of {', '.join(INFEASIBLE_FALLBACKS)}, "
                f"got {self.infeasible_fallback!r}"
            )


class TensionAllocator:
    """Minimum-norm tension distribution (1) with the scaled fallback when `hold_wrench` (6,)
    [N, N m] is given (module docstring), else (None, the default) the least-squares fallback
    (cdpr_model.distribution.distribute_tensions with the allocator's settings)."""

    def __init__(
        self, settings: AllocatorSettings = AllocatorSettings(), hold_wrench: np.ndarray | None = None
    ) -> None:
        self.settings = settings
        if hold_wrench is not None:
            hold_wrench = np.array(hold_wrench, dtype=float)
            if hold_wrench.shape != (6,) or not np.isfinite(hold_wrench).all():
                raise ValueError(f"hold_wrench: must be 6 finite numbers [N, N m], got {hold_wrench!r}")
        self.hold_wrench = hold_wrench

    @classmethod
    def for_robot(
        cls, description: RobotDescription, settings: AllocatorSettings = AllocatorSettings()
    ) -> TensionAllocator:
        """The allocator that `settings.infeasible_fallback` asks for: least squares, or (``"scaled"``)
        the scaled fallback with `description`'s hold wrench (``holding``)."""
        if settings.infeasible_fallback == "scaled":
            return cls.holding(description, settings)
        return cls(settings)

    @classmethod
    def holding(
        cls, description: RobotDescription, settings: AllocatorSettings = AllocatorSettings()
    ) -> TensionAllocator:
        """The allocator with the scaled fallback for `description`'s platform at rest against gravity:
        w_hold = hold_wrench(w_g) = -w_g (the allocator knows no external wrench)."""
        return cls(settings, hold_wrench(description.gravity_wrench))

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
            hold=self.hold_wrench,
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
    "ALLOCATION_SCALED",
    "INFEASIBLE_FALLBACKS",
    "AllocationResult",
    "AllocatorSettings",
    "TensionAllocator",
]
