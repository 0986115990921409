"""Dense QPs with box constraints through proxsuite (every QP of the stack goes through here).

minimise 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub.

Each solve builds a fresh proxsuite problem (cold start). Warm starting was measured to move x
by up to 6.5e-4 at eps_abs 1e-6, so it is not used.

Determinism. proxsuite's Python package ships three builds of the same solver and loads the
widest one the CPU supports (AVX-512, AVX2, else SSE). Its dense LDLT factor lives in
`Ldlt::ld_storage`, allocated with `SimdAlignedSystemAlloc`, whose minimum alignment is
`alignof(max_align_t) > VEC/8 ? VEC/8 : alignof(max_align_t)` (proxsuite/linalg/dense/ldlt.hpp,
v0.7.2), i.e. min(16, vector bytes): 16 bytes even when the vectors are 32 (AVX2) or 64 (AVX-512)
bytes wide. The factor is then read and updated with vector kernels through unaligned Eigen maps,
whose split into a scalar head and full packets depends on the address mod 32/64, so the
summation order, and the last bits of x, depend on where malloc put the factor: identical calls
differed by ~1e-14 (measured: 2 distinct results in 300 identical cold solves with the AVX2 and
the AVX-512 builds; 1 with the SSE build, and 1 when one solver object is re-used). With 16-byte
(SSE) vectors every such allocation is vector aligned and the result is a pure function of the
data. This module therefore loads proxsuite's SSE build (:func:`_load_proxqp`); it was also the
fastest of the three on the stack's small problems (8 variables: no wide-vector work to gain).
If another module imported proxsuite first with a wider build, :data:`DETERMINISTIC_BUILD` is
False and only the *polish* gives determinism: it is then applied whatever settings.polish says.
The polish also makes the active constraints hold to rounding rather than to eps_abs (the CLF row
of the controllers' QP relies on that); the allocator does without it (cdpr_control.controllers).
The active set is read off proxsuite's primal/dual solution and the equality-constrained KKT
system of that active set is solved with numpy (a pure function of the problem data). The polished
point is accepted only if it is primal feasible and its multipliers have the right signs;
otherwise proxsuite's solution is returned (flag `polished` False).
"""

from __future__ import annotations

import sys
import time
import types
from dataclasses import dataclass

import numpy as np


def _load_proxqp() -> tuple[types.ModuleType, str]:
    """proxsuite.proxqp from proxsuite's SSE build (see the module docstring).

    proxsuite/__init__.py picks its build by asking its `instructionset` extension for AVX-512 and
    AVX2; a stand-in answering "no" to both, present only while the package initialises, makes it
    load `proxsuite_pywrap` (the same solver compiled for SSE). Returns (proxqp, build name)."""
    if "proxsuite" not in sys.modules:
        key = "proxsuite.instructionset"
        stand_in = types.ModuleType(key)
        stand_in.has_AVX512F = stand_in.has_AVX2 = lambda: False  # type: ignore[attr-defined]
        sys.modules[key] = stand_in
        try:
            import proxsuite
        finally:
            if sys.modules.get(key) is stand_in:
                del sys.modules[key]
    import proxsuite

    proxqp_module: types.ModuleType = proxsuite.proxqp
    return proxqp_module, proxqp_module.__name__.split(".")[1]


proxqp, PROXSUITE_BUILD = _load_proxqp()
DETERMINISTIC_BUILD = PROXSUITE_BUILD == "proxsuite_pywrap"  # SSE: 16-byte packets, bit-identical repeats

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
    """Solver tolerances: eps_abs (absolute residual), eps_rel, max_iter; polish (active-set KKT
    re-solve: constraints met to rounding instead of eps_abs; with the SSE build it is not needed
    for determinism, so callers that need only eps_abs accuracy turn it off) and the active-set
    tolerance it uses."""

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
    if (settings.polish or not DETERMINISTIC_BUILD) and status == STATUS_SOLVED:  # polish: see module docstring
        polished = _polish(
            result,
            hessian,
            gradient,
            lower_box,
            upper_box,
            eq_matrix,
            eq_vector,
            in_matrix,
            in_lower,
            in_upper,
            settings.active_tolerance,
        )
        if polished is not None:
            return polished
    return result


def _polish(
    result: QPResult,
    hessian: np.ndarray,
    gradient: np.ndarray,
    lower_box: np.ndarray,
    upper_box: np.ndarray,
    eq_matrix: np.ndarray | None,
    eq_vector: np.ndarray | None,
    in_matrix: np.ndarray | None,
    in_lower: np.ndarray | None,
    in_upper: np.ndarray | None,
    tol: float,
) -> QPResult | None:
    """Polished result for the active set read off `result` by the primal gaps
    (|x - bound| <= tol (1 + |x|)), or else by the multipliers' signs; None if neither verifies."""
    x = result.x
    band = tol * (1.0 + np.abs(x))
    at_lower = (x - lower_box) <= band  # infinite bounds give +inf gaps: never active
    at_upper = ((upper_box - x) <= band) & ~at_lower
    has_in = in_matrix is not None and in_matrix.shape[0] > 0
    if has_in:
        cx = in_matrix @ x
        in_band = tol * (1.0 + np.abs(cx))
        in_lo = (cx - in_lower) <= in_band
        in_up = ((in_upper - cx) <= in_band) & ~in_lo
    else:
        in_lo = in_up = None
    polished = _solve_active_set(
        result,
        hessian,
        gradient,
        lower_box,
        upper_box,
        eq_matrix,
        eq_vector,
        in_matrix,
        in_lower,
        in_upper,
        tol,
        at_lower,
        at_upper,
        in_lo,
        in_up,
    )
    if polished is None:
        polished = _solve_active_set(
            result,
            hessian,
            gradient,
            lower_box,
            upper_box,
            eq_matrix,
            eq_vector,
            in_matrix,
            in_lower,
            in_upper,
            tol,
            result.z_box < -tol,
            result.z_box > tol,
            result.z < -tol if has_in else None,
            result.z > tol if has_in else None,
        )
    return polished


def _solve_active_set(
    result: QPResult,
    hessian: np.ndarray,
    gradient: np.ndarray,
    lower_box: np.ndarray,
    upper_box: np.ndarray,
    eq_matrix: np.ndarray | None,
    eq_vector: np.ndarray | None,
    in_matrix: np.ndarray | None,
    in_lower: np.ndarray | None,
    in_upper: np.ndarray | None,
    tol: float,
    at_lower: np.ndarray,
    at_upper: np.ndarray,
    in_lo: np.ndarray | None,
    in_up: np.ndarray | None,
) -> QPResult | None:
    """Solve the KKT system with the given active set; None unless primal/dual feasible.

    Multipliers follow proxsuite's convention H x + g + A^T y + C^T z + z_box = 0."""
    n = result.x.size
    fixed = at_lower | at_upper
    free = ~fixed
    x_new = np.where(at_lower, lower_box, upper_box)
    x_new[free] = 0.0
    n_eq = 0 if eq_matrix is None else eq_matrix.shape[0]
    blocks: list[np.ndarray] = []
    rhs: list[np.ndarray] = []
    if n_eq:
        assert eq_matrix is not None and eq_vector is not None  # (narrowing: given together)
        blocks.append(eq_matrix)
        rhs.append(eq_vector)
    in_active = None
    if in_lo is not None:
        # (narrowing: the active-set masks exist only with the inequality rows)
        assert in_up is not None and in_matrix is not None and in_lower is not None and in_upper is not None
        in_active = in_lo | in_up
        if in_active.any():
            blocks.append(in_matrix[in_active])
            rhs.append(np.where(in_lo, in_lower, in_upper)[in_active])
    e_mat = np.vstack(blocks) if len(blocks) > 1 else (blocks[0] if blocks else np.zeros((0, n)))
    e_vec = np.concatenate(rhs) if len(rhs) > 1 else (rhs[0] if rhs else np.zeros(0))
    nf, ne = n - int(fixed.sum()), e_mat.shape[0]
    if ne > nf:
        return None
    e_free = e_mat[:, free]
    kkt = np.zeros((nf + ne, nf + ne))
    kkt[:nf, :nf] = hessian[free][:, free]
    kkt[:nf, nf:] = e_free.T
    kkt[nf:, :nf] = e_free
    rhs_vec = np.empty(nf + ne)
    rhs_vec[:nf] = -gradient[free] - hessian[free] @ x_new
    rhs_vec[nf:] = e_vec - e_mat @ x_new
    try:
        sol = np.linalg.solve(kkt, rhs_vec)
    except np.linalg.LinAlgError:
        return None
    x_new[free] = sol[:nf]
    mult = sol[nf:]
    stationarity = hessian @ x_new + gradient + e_mat.T @ mult
    z_box = np.where(fixed, -stationarity, 0.0)
    feas = 1e-9 * (1.0 + np.abs(x_new))
    pinned = (upper_box - lower_box) <= tol * (1.0 + np.abs(upper_box))  # lb == ub: either sign
    # (ndarray methods: np.any/np.all cost more than the checks on 9-vectors)
    bad = (x_new < lower_box - feas) | (x_new > upper_box + feas)
    bad |= ~pinned & ((at_lower & (z_box > tol)) | (at_upper & (z_box < -tol)))
    if bad.any() or not np.isfinite(x_new).all():
        return None
    z = np.zeros(0)
    if in_matrix is not None and in_matrix.shape[0]:
        assert in_lower is not None and in_upper is not None and in_lo is not None and in_up is not None
        z = np.zeros(in_matrix.shape[0])
        z[in_active] = mult[n_eq:]
        cx = in_matrix @ x_new
        cfeas = 1e-9 * (1.0 + np.abs(cx))
        bad_in = (cx < in_lower - cfeas) | (cx > in_upper + cfeas) | (in_lo & (z > tol)) | (in_up & (z < -tol))
        if bad_in.any():
            return None
    return QPResult(
        x=np.clip(x_new, lower_box, upper_box),
        y=mult[:n_eq],
        z=z,
        z_box=z_box,
        status=result.status,
        iterations=result.iterations,
        solve_time=result.solve_time,
        polished=True,
    )
