"""Dense QPs with box constraints through proxsuite (every QP of the stack goes through here).

minimise 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  lb <= x <= ub.

Each solve is a cold start: the proxsuite problem object is created once per thread, problem
shape and settings and re-initialised (`init`: equilibration, results and workspace reset) on
every call, which gives the same bits as a new object (tests/test_qp_determinism.py) without its
allocation and set-up. Warm starting was measured to move x by up to 6.5e-4 at eps_abs 1e-6, so
it is not used.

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

import math
import sys
import threading
import time
import types
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.linalg import _umath_linalg  # the gufunc behind numpy.linalg.solve (_polish)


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


class QPResult(NamedTuple):
    """Solution x, dual variables (y equality, z inequality, z_box box), status and timing.

    Immutable (a NamedTuple: ~1 us cheaper to build than a frozen dataclass, on solves of ~20 us;
    a changed copy is `result._replace(field=...)`)."""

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
        return self.status == STATUS_SOLVED and bool(np.isfinite(self.x).all())


@dataclass(frozen=True)
class QPSettings:
    """Solver tolerances: eps_abs (absolute residual), eps_rel, max_iter; polish (active-set KKT
    re-solve: constraints met to rounding instead of eps_abs; with the SSE build it is not needed
    for determinism, so callers that need only eps_abs accuracy turn it off) and the active-set
    tolerance it uses; ruiz_iterations: the most Ruiz equilibration iterations of proxsuite's `init`
    (settings.preconditioner_max_iter; the equilibration restarts from the identity on every
    `init`, so any value keeps the solve cold); mu_eq: proxsuite's initial proximal parameter of the
    equality rows (settings.default_mu_eq; proxsuite's default 1e-3), set on every `init`."""

    eps_abs: float = 1e-9
    eps_rel: float = 0.0
    max_iter: int = 1000
    polish: bool = True
    active_tolerance: float = 1e-7
    ruiz_iterations: int = 5
    mu_eq: float = 1e-5


class _BoxQP(NamedTuple):
    """The problem data of one solve_box_qp call (shapes as there; in_* None without inequality rows)."""

    hessian: np.ndarray
    gradient: np.ndarray
    lower_box: np.ndarray
    upper_box: np.ndarray
    eq_matrix: np.ndarray | None
    eq_vector: np.ndarray | None
    in_matrix: np.ndarray | None
    in_lower: np.ndarray | None
    in_upper: np.ndarray | None


_CACHE_LIMIT = 64  # solver objects per thread (the stack uses a handful of shapes)


class _SolverCache(threading.local):
    """One proxsuite dense QP object per thread and per shape and settings (_cache_key).

    Re-initialising an object (`init`, which re-runs the Ruiz equilibration and resets results and
    workspace for the equality-constrained initial guess) solves the problem cold, as a new object
    would: bit-identical results (tests/test_qp_determinism.py), without allocating the workspace
    and setting the options on every call."""

    def __init__(self) -> None:
        self.solvers: dict[tuple[int, int, int, float, float, int, int, float], Any] = {}

    def solver(self, n: int, n_eq: int, n_in: int, settings: QPSettings) -> Any:
        key = _cache_key(n, n_eq, n_in, settings)
        qp = self.solvers.get(key)
        if qp is None:
            if len(self.solvers) >= _CACHE_LIMIT:
                self.solvers.clear()
            qp = proxqp.dense.QP(n, n_eq, n_in, True)
            qp.settings.eps_abs = settings.eps_abs
            qp.settings.eps_rel = settings.eps_rel
            qp.settings.max_iter = settings.max_iter
            qp.settings.preconditioner_max_iter = settings.ruiz_iterations
            qp.settings.default_mu_eq = settings.mu_eq
            qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.settings.verbose = False
            self.solvers[key] = qp
        return qp

    def drop(self, n: int, n_eq: int, n_in: int, settings: QPSettings) -> None:
        self.solvers.pop(_cache_key(n, n_eq, n_in, settings), None)


def _cache_key(
    n: int, n_eq: int, n_in: int, settings: QPSettings
) -> tuple[int, int, int, float, float, int, int, float]:
    """The solver object's identity: shape and every setting written into the object."""
    return (
        n,
        n_eq,
        n_in,
        settings.eps_abs,
        settings.eps_rel,
        settings.max_iter,
        settings.ruiz_iterations,
        settings.mu_eq,
    )


_SOLVERS = _SolverCache()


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
    """Solve the dense box-constrained QP above with proxsuite (cold start).

    hessian (n, n), gradient (n,), lower_box/upper_box (n,); eq_matrix (n_eq, n) with eq_vector
    (n_eq,); in_matrix (n_in, n) with in_lower/in_upper (n_in,). The solution does not depend on
    earlier calls (the solver object re-used per shape and settings is re-initialised cold)."""
    n = gradient.shape[0]
    n_eq = 0 if eq_matrix is None else eq_matrix.shape[0]
    n_in = 0 if in_matrix is None else in_matrix.shape[0]
    qp = _SOLVERS.solver(n, n_eq, n_in, settings)
    start = time.perf_counter()
    try:
        qp.init(hessian, gradient, eq_matrix, eq_vector, in_matrix, in_lower, in_upper, lower_box, upper_box)
        qp.solve()
    except BaseException:
        _SOLVERS.drop(n, n_eq, n_in, settings)  # a failed call leaves no half-set-up object behind
        raise
    elapsed = time.perf_counter() - start
    res = qp.results
    info = res.info
    status = _STATUS.get(info.status, STATUS_INFEASIBLE)
    z_all = res.z.copy()  # copies: the object's next solve overwrites its results
    result = QPResult(res.x.copy(), res.y.copy(), z_all[:n_in], z_all[n_in:], status, info.iter, elapsed)
    if (settings.polish or not DETERMINISTIC_BUILD) and status == STATUS_SOLVED:  # polish: see module docstring
        problem = _BoxQP(hessian, gradient, lower_box, upper_box, eq_matrix, eq_vector, in_matrix, in_lower, in_upper)
        polished = _polish(result, problem, settings.active_tolerance)
        if polished is not None:
            return polished
    return result


_Stacked = tuple[list[float], list[float], list[bool], "np.ndarray | None"]
"""The stacked rows of _polish: bounds lower, upper (n + n_in,), movable (not pinned), C (None without rows)."""


def _polish(result: QPResult, problem: _BoxQP, tol: float) -> QPResult | None:
    """Polished result for the first active set that verifies; None if none does.

    The box rows and the inequality rows are handled as one stacked row vector r(x) = [x; C x]
    (n + n_in,) with bounds [lb; l], [ub; u]. Active sets tried, in order: read off the primal gaps
    (|r - bound| <= tol (1 + |r|)), then off the multipliers' signs (|multiplier| > tol); infinite
    bounds give infinite gaps (never active). A variable with lb == ub within tol (1 + |ub|) is
    pinned: its multiplier may have either sign.

    The masks, gaps and checks are plain-float Python (the same IEEE operations on the same values
    as elementwise numpy, without ~0.5 us of dispatch per operation on 9-vectors); every product,
    the KKT assembly and its solve stay numpy, so the result is bit for bit that of the array form."""
    lower_box, upper_box = problem.lower_box, problem.upper_box
    lb, ub = lower_box.tolist(), upper_box.tolist()
    in_matrix = problem.in_matrix
    if in_matrix is not None and in_matrix.shape[0] == 0:
        in_matrix = None
    movable = [not (u - lo <= tol * (1.0 + abs(u))) for lo, u in zip(lb, ub)]  # (NaN gaps: movable)
    values = result.x.tolist()
    if in_matrix is None:
        lower, upper = lb, ub
    else:
        assert problem.in_lower is not None and problem.in_upper is not None  # (narrowing: given with in_matrix)
        lower, upper = lb + problem.in_lower.tolist(), ub + problem.in_upper.tolist()
        movable += [True] * in_matrix.shape[0]
        values += (in_matrix @ result.x).tolist()
    rows = (lower, upper, movable, in_matrix)
    at_lower, at_upper = [], []
    for v, lo, up in zip(values, lower, upper):
        band = tol * (1.0 + abs(v))
        low = v - lo <= band
        at_lower.append(low)
        at_upper.append(not low and up - v <= band)
    polished = _solve_active_set(result, problem, rows, tol, at_lower, at_upper)
    if polished is not None:
        return polished
    multipliers = result.z_box.tolist() + ([] if in_matrix is None else result.z.tolist())
    return _solve_active_set(
        result, problem, rows, tol, [v < -tol for v in multipliers], [v > tol for v in multipliers]
    )


def _solve_active_set(
    result: QPResult, problem: _BoxQP, rows: _Stacked, tol: float, at_lower: list[bool], at_upper: list[bool]
) -> QPResult | None:
    """Solve the KKT system with the active set (at_lower, at_upper: disjoint, per stacked row);
    None unless primal/dual feasible.

    Multipliers follow proxsuite's convention H x + g + A^T y + C^T z + z_box = 0."""
    hessian, gradient, lower_box, upper_box = problem.hessian, problem.gradient, problem.lower_box, problem.upper_box
    lower, upper, movable, in_matrix = rows
    n = lower_box.size
    lb, ub = lower[:n], upper[:n]
    fixed_list = [a or b for a, b in zip(at_lower[:n], at_upper[:n])]
    free = np.array([j for j, fixed in enumerate(fixed_list) if not fixed], dtype=np.intp)
    x_new = np.array([lo if a else (u if b else 0.0) for lo, u, a, b in zip(lb, ub, at_lower, at_upper)])
    # the equality rows and the active inequality rows held at their active bound, E x = e
    blocks: list[np.ndarray] = []
    rhs: list[np.ndarray] = []
    if problem.eq_matrix is not None and problem.eq_matrix.shape[0]:
        assert problem.eq_vector is not None  # (narrowing: given together)
        blocks.append(problem.eq_matrix)
        rhs.append(problem.eq_vector)
    in_active: list[int] = []
    if in_matrix is not None:
        in_active = [k for k, (a, b) in enumerate(zip(at_lower[n:], at_upper[n:])) if a or b]
        if in_active:
            blocks.append(in_matrix[in_active])
            rhs.append(np.array([lower[n + k] if at_lower[n + k] else upper[n + k] for k in in_active]))
    e_mat = np.vstack(blocks) if len(blocks) > 1 else (blocks[0] if blocks else np.zeros((0, n)))
    e_vec = np.concatenate(rhs) if len(rhs) > 1 else (rhs[0] if rhs else np.zeros(0))
    nf, ne = free.size, e_mat.shape[0]
    if ne > nf:
        return None
    e_free = e_mat[:, free]
    hessian_free = hessian[free]  # rows of the free variables (n_f, n)
    kkt = np.zeros((nf + ne, nf + ne))
    kkt[:nf, :nf] = hessian_free[:, free]
    kkt[:nf, nf:] = e_free.T
    kkt[nf:, :nf] = e_free
    rhs_vec = np.concatenate((-gradient[free] - hessian_free @ x_new, e_vec - e_mat @ x_new))
    try:  # numpy.linalg.solve's own gufunc and floating-point modes, without its ~3 us of wrapper
        with np.errstate(invalid="raise", over="ignore", divide="ignore", under="ignore"):
            sol = _umath_linalg.solve1(kkt, rhs_vec, signature="dd->d")
    except FloatingPointError:  # singular (where numpy.linalg.solve raises LinAlgError)
        return None
    x_new[free] = sol[:nf]
    mult = sol[nf:]
    stationarity = hessian @ x_new + gradient + e_mat.T @ mult
    z_box = np.where(fixed_list, -stationarity, 0.0)
    n_eq = 0 if problem.eq_matrix is None else problem.eq_matrix.shape[0]
    z = np.zeros(0 if in_matrix is None else in_matrix.shape[0])
    if in_active:
        z[in_active] = mult[n_eq:]
    # primal feasibility of r(x) to 1e-9 (1 + |r|), and the active multipliers' signs
    x_list = x_new.tolist()
    values = x_list if in_matrix is None else x_list + (in_matrix @ x_new).tolist()
    multipliers = z_box.tolist() + z.tolist()
    for v, lo, up, mov, a, b, mu in zip(values, lower, upper, movable, at_lower, at_upper, multipliers):
        feas = 1e-9 * (1.0 + abs(v))
        if v < lo - feas or v > up + feas or (mov and ((a and mu > tol) or (b and mu < -tol))):
            return None
    if not all(map(math.isfinite, x_list)):
        return None
    return QPResult(
        x=x_new.clip(lower_box, upper_box),  # (np.clip's ufunc without the np.clip layer)
        y=mult[:n_eq],
        z=z,
        z_box=z_box,
        status=result.status,
        iterations=result.iterations,
        solve_time=result.solve_time,
        polished=True,
    )
