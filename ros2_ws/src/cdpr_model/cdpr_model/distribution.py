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
   and ||W tau - w|| <= tolerance.
2. least squares (fallback, or the only stage with exact=False):
   minimise ||W tau - w||^2 + rho ||tau - tau_p||^2  s.t.  lower <= tau <= upper
   (the closest wrench the bounds allow; rho small, only to pick one solution).
2'. scaled (only when a hold wrench w_hold is given, tried before stage 2): keep the part of the
   wrench that holds the platform and scale the rest. With dw = w - w_hold,

       s* = max s  s.t.  W tau = w_hold + s dw,  lower <= tau <= upper,  0 <= s <= 1

   (an LP in (tau, s), solved by proxsuite as a QP with a tiny regularisation; the feasible s
   form an interval containing 0 when w_hold is producible, since the set of producible wrenches
   is convex). s* is a vertex on the boundary of that set, where stage 1 can miss the wrench by
   more than the tolerance, so s = s* - `scale_tolerance`; then stage 1 for the wrench
   w_hold + s dw, accepted only if exact (if the LP fails or stage 1 misses: bisection on s with
   the same criterion, to within `scale_tolerance`; `largest_producible_scale`, also the PID-QP's
   feedback saturation). Status DISTRIBUTION_SCALED, `scale` = s.
   If w_hold itself (s = 0) cannot be produced, stage 2 as without a hold wrench. Needs
   exact=True and fallback=True (ValueError otherwise).
3. last resort (both QPs failed): tau_p if given, else the least-squares solution pinv(W) w,
   clipped to the box.

The returned tensions are always finite and inside [lower, upper] (clipped after every solve).
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple

import numpy as np

from .description import RobotDescription
from .dynamics import total_wrench
from .kinematics import straight_wrench_matrix
from .qp import STATUS_INFEASIBLE, STATUS_SOLVED, QPSettings, solve_box_qp

DISTRIBUTION_EXACT = 0  # W tau = w within tolerance
DISTRIBUTION_LEAST_SQUARES = 1  # closest wrench within the bounds (stage 2)
DISTRIBUTION_CLIPPED = 2  # both QPs failed: stage 3
DISTRIBUTION_SCALED = 3  # w_hold + s dw, s < 1 the largest producible (stage 2')


class TensionDistribution(NamedTuple):
    """tensions (m,) [N]; feasible: ||W tau - w|| <= tolerance; status: DISTRIBUTION_*;
    qp_status: cdpr_model.qp status of the last QP; wrench_error ||W tau - w|| [N, N m] (mixed
    norm); solve_time [s] (wall clock, all QPs); iterations (all QPs; the can_produce checks of
    stage 2' are not counted); scale: s* of stage 2' (1.0 when W tau = w within the tolerance, NaN
    otherwise in stages 2 and 3: no scaling). Immutable (a NamedTuple: cheaper to build than a frozen dataclass, once
    per allocation)."""

    tensions: np.ndarray
    feasible: bool
    status: int
    qp_status: int
    wrench_error: float
    solve_time: float
    iterations: int
    scale: float = 1.0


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
    hold: np.ndarray | None = None,
    scale_tolerance: float = 1e-6,
) -> TensionDistribution:
    """Tensions producing `wrench` (6,) [N, N m] with W = `wrench_matrix` (6, m) in [lower, upper] (m,) [N].

    preferred (m,) [N]: tau_p of the stages above (None: 0, the minimum-norm solution);
    regularization rho [-] of stage 2; tolerance [N, N m] on ||W tau - w|| for `feasible`;
    settings: solver settings of both QPs; exact=False skips stage 1; fallback=False returns the
    result of stage 1 even when it failed (status DISTRIBUTION_CLIPPED, tensions clipped);
    hold (6,) [N, N m]: w_hold of stage 2' (None: no stage 2', the least-squares fallback);
    scale_tolerance [-]: width of the final interval of s of the bisection of stage 2'
    (used only when its LP solve fails).
    """
    if hold is not None and not (exact and fallback):
        raise ValueError("distribute_tensions: hold (stage 2') needs exact=True and fallback=True")
    m = wrench_matrix.shape[1]
    solve_time, iterations = 0.0, 0
    if exact:
        gradient = _zeros(m) if preferred is None else -np.asarray(preferred, dtype=float)
        first = solve_box_qp(_identity(m), gradient, lower, upper, wrench_matrix, wrench, settings=settings)
        tensions = _clip(first.x, lower, upper)
        error = _norm(wrench_matrix @ tensions - wrench)
        # (error <= tolerance only for finite tensions: a NaN or infinity in them makes the error NaN or inf)
        if first.status == STATUS_SOLVED and error <= tolerance:
            return TensionDistribution(
                tensions, True, DISTRIBUTION_EXACT, STATUS_SOLVED, error, first.solve_time, first.iterations
            )
        solve_time, iterations = first.solve_time, first.iterations
        if not np.isfinite(first.x).all():
            tensions = _clip(np.zeros(m), lower, upper)
            error = _norm(wrench_matrix @ tensions - wrench)
        if not fallback:
            return TensionDistribution(
                tensions, False, DISTRIBUTION_CLIPPED, first.status, error, solve_time, iterations, math.nan
            )
        if hold is not None:
            scaled = _scaled_distribution(
                wrench_matrix,
                wrench,
                np.asarray(hold, dtype=float),
                lower,
                upper,
                preferred,
                regularization,
                tolerance,
                settings,
                scale_tolerance,
            )
            if scaled is not None:
                return scaled._replace(
                    solve_time=solve_time + scaled.solve_time, iterations=iterations + scaled.iterations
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
    feasible = error <= tolerance
    return TensionDistribution(
        tensions, feasible, status, qp_status, error, solve_time, iterations, 1.0 if feasible else math.nan
    )


def _scaled_distribution(
    wrench_matrix: np.ndarray,
    wrench: np.ndarray,
    hold: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    preferred: np.ndarray | None,
    regularization: float,
    tolerance: float,
    settings: QPSettings,
    scale_tolerance: float,
) -> TensionDistribution | None:
    """Stage 2' (module docstring): the distribution of w_hold + s (w - w_hold), s and the
    tensions of `largest_producible_scale`; None when w_hold itself is not producible.
    solve_time: the whole stage's wall clock; iterations: those of its QPs (not of the
    can_produce check)."""
    start = time.perf_counter()
    delta = wrench - hold
    found = largest_producible_scale(
        wrench_matrix,
        hold,
        delta,
        lower,
        upper,
        preferred=preferred,
        regularization=regularization,
        tolerance=tolerance,
        settings=settings,
        scale_tolerance=scale_tolerance,
    )
    if found is None:
        return None
    scale, final, iterations = found
    error = _norm(wrench_matrix @ final.tensions - wrench)
    return TensionDistribution(
        final.tensions,
        error <= tolerance,
        DISTRIBUTION_SCALED,
        final.qp_status,
        error,
        time.perf_counter() - start,
        iterations,
        scale,
    )


class ProducibleScale(NamedTuple):
    """scale s [-] of `largest_producible_scale`; distribution: stage 1 (exact) for base + s delta;
    iterations: those of its QPs (LP and stage 1 solves)."""

    scale: float
    distribution: TensionDistribution
    iterations: int


def largest_producible_scale(
    wrench_matrix: np.ndarray,
    base: np.ndarray,
    delta: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    preferred: np.ndarray | None = None,
    regularization: float = 1e-10,
    tolerance: float = 1e-6,
    settings: QPSettings = QPSettings(),
    scale_tolerance: float = 1e-6,
) -> ProducibleScale | None:
    """The largest scale of `delta` beyond `base` that stage 1 produces exactly (the LP of stage 2').

        s* = max s  s.t.  W tau = base + s delta,  lower <= tau <= upper,  0 <= s <= 1

    with W = `wrench_matrix` (6, m), base and delta (6,) [N, N m], lower and upper (m,) [N]; the LP
    as a QP in x = (tau, s) with a tiny regularisation (_SCALE_REGULARIZATION),

        minimise -s + eps/2 ||x||^2  s.t.  [W, -delta] x = base,  (lower, 0) <= x <= (upper, 1),

    through cdpr_model.qp with `settings`. s* is a vertex on the boundary of the producible set,
    where stage 1 may miss the wrench by more than `tolerance` [N, N m], so s = s* -
    `scale_tolerance` [-], accepted only if stage 1 (with `preferred`, `settings`) is exact there;
    if the LP fails or stage 1 misses, bisection on the same criterion to within scale_tolerance.
    The producible wrenches form a convex set, so the producible s are an interval that contains 0
    whenever `base` is producible. Returns ProducibleScale(s, stage 1 at base + s delta,
    iterations), or None when `base` itself is not producible (can_produce, or stage 1 does not
    reach it). Users: stage 2' (the allocator's scaled fallback, docs/design.md §7) and the
    PID-QP's feedback saturation (cdpr_control.controllers.saturate_feedback, docs/design.md §6)."""
    from .feasibility import can_produce  # (feasibility imports this module)

    if not can_produce(wrench_matrix, base, lower, upper, tolerance):
        return None
    m = wrench_matrix.shape[1]
    iterations = 0

    def exact_at(scale: float) -> TensionDistribution | None:
        """Stage 1 for base + scale delta; None unless exact."""
        nonlocal iterations
        result = distribute_tensions(
            wrench_matrix,
            base + scale * delta,
            lower,
            upper,
            preferred=preferred,
            regularization=regularization,
            tolerance=tolerance,
            settings=settings,
            fallback=False,
        )
        iterations += result.iterations
        return result if result.status == DISTRIBUTION_EXACT else None

    gradient = np.zeros(m + 1)
    gradient[m] = -1.0
    lp = solve_box_qp(
        _SCALE_REGULARIZATION * np.eye(m + 1),
        gradient,
        np.append(lower, 0.0),
        np.append(upper, 1.0),
        np.hstack([wrench_matrix, -delta[:, None]]),
        base,
        settings=settings,
    )
    iterations += lp.iterations
    scale = max(min(float(lp.x[m]), 1.0) - scale_tolerance, 0.0) if lp.solved else math.nan
    final = exact_at(scale) if lp.solved else None
    if final is None:
        low, high = 0.0, scale if lp.solved else 1.0
        final = exact_at(low)
        if final is None:
            return None
        while high - low > scale_tolerance:
            middle = 0.5 * (low + high)
            candidate = exact_at(middle)
            if candidate is None:
                high = middle
            else:
                low, final = middle, candidate
        scale = low
    return ProducibleScale(scale, final, iterations)


# eps of the LP-as-QP of stage 2': tiny against the cost -s (|x| <= max tau_max), only to make it strictly convex
_SCALE_REGULARIZATION = 1e-12


# The two constants of stage 1 are built once per size and shared by every call. They are left
# writeable on purpose: proxsuite's `init` takes a slower argument conversion for read-only arrays
# (measured: ~3-4 us more per init for a read-only H or g, a fifth of an allocation). Nothing writes
# into them: solve_box_qp and proxsuite only read their inputs, and they are not returned.


@functools.cache
def _identity(m: int) -> np.ndarray:
    """I (m, m) (built once per size: the Hessian of stage 1; shared, never written)."""
    return np.eye(m)


@functools.cache
def _zeros(m: int) -> np.ndarray:
    """0 (m,) (the gradient of stage 1 without preferred tensions; shared, never written)."""
    return np.zeros(m)


def _clip(values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """np.clip(values, lower, upper) (m,) without np.clip's dispatch overhead (~1 us of a ~25 us
    allocation): min(max(v, lower), upper) elementwise, the bound where v equals it, NaN where
    any operand is NaN, as np.clip."""
    clipped: np.ndarray = np.minimum(upper, np.maximum(lower, values))
    return clipped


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
    "DISTRIBUTION_SCALED",
    "ProducibleScale",
    "TensionDistribution",
    "distribute_tensions",
    "largest_producible_scale",
    "static_hold_tensions",
    "static_hold_wrench",
]
