#!/usr/bin/env python3
"""allocator_solve_s: the same tension-distribution problems solved by proxsuite, quadprog, OSQP and
Pott's closed-form method, in one run, with their agreement.

Problems: every control tick of a cdpr_bringup.evaluation.closed_loop.ClosedLoop run of the reference
scenario (RES-ISS-CLF-QP, management on): W (6, 8) straight-cable wrench matrix at the measured
pose, w the commanded wrench, bounds [lower, upper] as managed (cable 2's upper bound reduced
after the arm is detected). The stack's allocator problem (1) is

    minimise 1/2 ||tau||^2  s.t.  W tau = w,  lower <= tau <= upper.

Solvers (each called cold, one problem at a time, as the allocator node does; problem-dependent
matrix assembly is inside the timed call, constant matrices are built once outside):
- proxsuite_distribute_tensions: TensionAllocator.allocate, the allocator's whole call as it runs
  (cdpr_model.distribution.distribute_tensions with the allocator's settings: stage 1 below plus
  clipping, the residual check, the result). THE GOAL ROW, against quadprog_distribute_tensions.
- proxsuite_solve_box_qp: the allocator's QP alone (8 variables, 6 equality rows, box) through
  cdpr_model.qp.solve_box_qp with the allocator's settings (eps_abs 1e-9, eps_rel 0, polish off:
  proxsuite's SSE build is deterministic without it).
- proxsuite_solve_box_qp_polished: the same with the active-set KKT polish on (the controllers' QPs
  still polish for constraint accuracy).
- proxsuite_raw: proxsuite.proxqp.dense.QP directly, a new object per problem, same settings
  (Ruiz iterations and mu_eq included) and initial guess, no polish, no result copies.
- quadprog: Goldfarb-Idnani dual active set (quadprog.solve_qp; G = I, C = [W^T, I, -I], meq = 6;
  pinned cables as equality rows).
- quadprog_distribute_tensions: quadprog inside the same bookkeeping as
  distribute_tensions' stage 1 (clip, ||W tau - w||, a TensionDistribution): the allocator as it
  would run with quadprog; the yardstick of the goal row.
- osqp_cold: OSQP setup + solve per problem (eps_abs 1e-9, eps_rel 0, polishing on, max_iter 1e5).
- osqp_update: one OSQP object, per problem update(Ax, l, u) + solve (same sparsity) - the way
  OSQP is meant to be used in a loop (warm-started from the previous problem).
- pott_closed_form / pott_improved: REFERENCE IMPLEMENTATIONS FOR COMPARISON ONLY of A. Pott,
  "An improved force distribution algorithm for over-constrained cable-driven parallel robots"
  (2014), written here from the paper's description (not the stack's method). With the stack's
  sign convention W tau = w (Pott writes A^T f + w_ext = 0, i.e. w_ext = -w):
      tau = tau_m + W^+ (w - W tau_m),   tau_m = (lower + upper) / 2,   W^+ = W^T (W W^T)^-1,
  the minimiser of ||tau - tau_m|| on W tau = w (bounds ignored). The improved variant, while a
  cable violates its limits and more than n = 6 cables are free: fix the cable with the largest
  violation at the violated limit, move its force to the right-hand side and re-solve the
  reduced problem with the remaining cables (the paper's iteration). It fails when the reduced
  problem still violates a limit with no redundancy left.

Pott's method minimises ||tau - tau_m||, not ||tau||, so its tensions differ from the QPs' by
design; it is judged against its own objective: the exact bounded optimum of
min ||tau - tau_m||^2 s.t. W tau = w, bounds (solve_box_qp with g = -tau_m), plus feasibility
(||W tau - w||_inf, bound violation) and success rate.

Timing: interleaved (per problem, every solver once, in a seeded random order per problem and
pass, so that no solver always follows the same one: with a fixed rotation a solver that follows
another proxsuite call finds proxsuite's code and data in cache; closest to the stack, where the
allocator runs once per tick between other code) and back-to-back (each solver over all problems
in a row, warm caches).
Targets: the allocator with proxsuite at least as fast (median) as the allocator with quadprog;
every proxsuite QP row at least as fast as every other QP solver row (quadprog, OSQP) in the same run.
Usage: scripts/bench_allocators.py [--repeat N] [--json PATH]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import figure, load_average, print_table, reference_ticks, stats, this_command, write_raw

from cdpr_control.allocator import ALLOCATION_EXACT, TensionAllocator
from cdpr_control.controllers import load_control_config
from cdpr_model.distribution import DISTRIBUTION_EXACT, TensionDistribution
from cdpr_model.qp import STATUS_SOLVED, solve_box_qp

Solver = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], "np.ndarray | None"]
FEAS_TOL = 1e-6  # [N, N m] wrench residual / bound violation counted as feasible


# ---- QP solvers ----------------------------------------------------------------------------
def make_proxsuite_box_qp(m: int, settings) -> Solver:
    eye, zero = np.eye(m), np.zeros(m)

    def solve(W, w, lo, up):
        r = solve_box_qp(eye, zero, lo, up, W, w, settings=settings)
        return r.x if r.status == STATUS_SOLVED else None

    return solve


def make_distribute_tensions(allocator: TensionAllocator) -> Solver:
    def solve(W, w, lo, up):
        r = allocator.allocate(W, w, lo, up)
        return r.tensions if r.status == ALLOCATION_EXACT else None

    return solve


def make_proxsuite_raw(m: int, settings) -> Solver:
    from proxsuite import proxqp

    eye, zero = np.eye(m), np.zeros(m)
    solved = proxqp.QPSolverOutput.PROXQP_SOLVED

    def solve(W, w, lo, up):
        qp = proxqp.dense.QP(m, W.shape[0], 0, True)
        qp.settings.eps_abs = settings.eps_abs
        qp.settings.eps_rel = settings.eps_rel
        qp.settings.max_iter = settings.max_iter
        qp.settings.preconditioner_max_iter = getattr(settings, "ruiz_iterations", 10)  # (proxsuite's defaults:
        qp.settings.default_mu_eq = getattr(settings, "mu_eq", 1e-3)  # code before these fields)
        qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        qp.settings.verbose = False
        qp.init(eye, zero, W, w, None, None, None, lo, up)
        qp.solve()
        return qp.results.x if qp.results.info.status == solved else None

    return solve


def make_quadprog(m: int, pinned_as_equalities: bool = True) -> Solver:
    """quadprog.solve_qp. A cable with lower == upper (cable 2 pinned at 1 N after the arm is
    detected) makes the pair of box rows degenerate and quadprog reports "constraints are
    inconsistent"; with pinned_as_equalities those cables become equality rows instead."""
    import quadprog

    eye, zero, n_eq = np.eye(m), np.zeros(m), 6
    box = np.hstack((np.eye(m), -np.eye(m)))

    def solve(W, w, lo, up):
        pinned = (up - lo) <= 1e-12 * np.maximum(1.0, np.abs(up)) if pinned_as_equalities else np.zeros(m, bool)
        if np.any(pinned):
            keep = ~pinned
            C = np.hstack((W.T, eye[:, pinned], eye[:, keep], -eye[:, keep]))
            b = np.concatenate((w, lo[pinned], lo[keep], -up[keep]))
            meq = n_eq + int(np.count_nonzero(pinned))
        else:
            C = np.hstack((W.T, box))
            b = np.concatenate((w, lo, -up))
            meq = n_eq
        try:
            return quadprog.solve_qp(eye, zero, C, b, meq)[0]
        except ValueError:  # "constraints are inconsistent, no solution"
            return None

    return solve


def make_quadprog_distribute_tensions(m: int, tolerance: float) -> Solver:
    """quadprog inside distribute_tensions' stage-1 bookkeeping: clip, the
    residual ||W tau - w||, a TensionDistribution (the allocator as it would run with quadprog)."""
    qp = make_quadprog(m)

    def solve(W, w, lo, up):
        x = qp(W, w, lo, up)
        if x is None:
            return None
        tensions = np.minimum(up, np.maximum(lo, x))  # as distribute_tensions (its _clip and _norm)
        residual = W @ tensions - w
        error = math.sqrt(float(residual.dot(residual)))
        r = TensionDistribution(tensions, error <= tolerance, DISTRIBUTION_EXACT, STATUS_SOLVED, error, 0.0, 0)
        return r.tensions if r.feasible else None

    return solve


OSQP_SETTINGS = dict(
    eps_abs=1e-9, eps_rel=0.0, eps_prim_inf=1e-12, eps_dual_inf=1e-12, max_iter=100_000, polishing=True, verbose=False
)


def _osqp_matrices(W: np.ndarray):
    """P = I and A = [W; I] in CSC with a fixed structure (explicit zeros kept): column j holds
    W[:, j] (rows 0..n-1) then the identity entry (row n + j), so update(Ax=...) can refill it."""
    from scipy import sparse

    n, m = W.shape
    indices = np.concatenate([np.r_[np.arange(n), n + j] for j in range(m)])
    indptr = np.arange(0, (n + 1) * m + 1, n + 1)
    A = sparse.csc_matrix((_osqp_values(W), indices, indptr), shape=(n + m, m))
    return sparse.eye(m, format="csc"), A


def _osqp_values(W: np.ndarray) -> np.ndarray:
    return np.vstack((W, np.ones((1, W.shape[1])))).T.ravel()


def _osqp_ok(res) -> bool:
    import osqp

    return res.info.status_val == osqp.SolverStatus.OSQP_SOLVED.value


def make_osqp_cold(m: int) -> Solver:
    import osqp

    zero = np.zeros(m)

    def solve(W, w, lo, up):
        P, A = _osqp_matrices(W)
        prob = osqp.OSQP()
        prob.setup(P, zero, A, np.concatenate((w, lo)), np.concatenate((w, up)), **OSQP_SETTINGS)
        res = prob.solve()
        return res.x.copy() if _osqp_ok(res) else None

    return solve


def make_osqp_update(m: int, W0: np.ndarray) -> Solver:
    import osqp

    P, A = _osqp_matrices(W0)
    n_eq = W0.shape[0]
    prob = osqp.OSQP()
    prob.setup(
        P,
        np.zeros(m),
        A,
        np.concatenate((np.zeros(n_eq), np.zeros(m))),
        np.concatenate((np.zeros(n_eq), np.full(m, 1e6))),
        **OSQP_SETTINGS,
    )

    def solve(W, w, lo, up):
        prob.update(Ax=_osqp_values(W), l=np.concatenate((w, lo)), u=np.concatenate((w, up)))
        res = prob.solve()
        return res.x.copy() if _osqp_ok(res) else None

    return solve


# ---- Pott's method (reference implementation for comparison) -------------------------------
def pott_closed_form(W: np.ndarray, w: np.ndarray, lo: np.ndarray, up: np.ndarray) -> np.ndarray:
    """tau = tau_m + W^+ (w - W tau_m) (Pott 2014, closed form; bounds not enforced)."""
    tau_m = 0.5 * (lo + up)
    return tau_m + W.T @ np.linalg.solve(W @ W.T, w - W @ tau_m)


def pott_improved(W: np.ndarray, w: np.ndarray, lo: np.ndarray, up: np.ndarray, tol: float = 1e-9) -> np.ndarray | None:
    """Pott's improved closed-form method: fix the most violating cable at its violated limit and
    re-solve the reduced problem while redundancy remains; None when it fails."""
    n, m = W.shape
    free = np.ones(m, bool)
    tau = np.empty(m)
    while True:
        Wf = W[:, free]
        rhs = w - W[:, ~free] @ tau[~free]
        tau_m = 0.5 * (lo[free] + up[free])
        if Wf.shape[1] == n:
            try:
                tf = np.linalg.solve(Wf, rhs)
            except np.linalg.LinAlgError:
                return None
        else:
            tf = tau_m + Wf.T @ np.linalg.solve(Wf @ Wf.T, rhs - Wf @ tau_m)
        below, above = lo[free] - tf, tf - up[free]
        violation = np.maximum(below, above)
        tau[free] = tf
        j = int(np.argmax(violation))
        if violation[j] <= tol * max(1.0, float(np.max(np.abs(tf)))):
            return tau
        if Wf.shape[1] == n:
            return None  # no redundancy left: the method has no solution for this wrench
        idx = np.flatnonzero(free)[j]
        tau[idx] = lo[idx] if below[j] > above[j] else up[idx]
        free[idx] = False


# ---- evaluation ------------------------------------------------------------------------------
OTHER_QP_SOLVERS = ("quadprog", "osqp_cold", "osqp_update")


def _yardstick(variant: str, medians: dict[str, float]) -> str | None:
    """The row a proxsuite variant is checked against: the allocator's whole call against the same
    call with quadprog; a proxsuite QP against the fastest other QP solver."""
    if variant == "proxsuite_distribute_tensions":
        return "quadprog_distribute_tensions"
    if variant.startswith("proxsuite"):
        return min(OTHER_QP_SOLVERS, key=medians.__getitem__)
    return None


def feasibility(W, w, lo, up, tau) -> tuple[float, float]:
    """(||W tau - w||_inf, max bound violation)."""
    return float(np.max(np.abs(W @ tau - w))), float(max(np.max(lo - tau), np.max(tau - up), 0.0))


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="passes over the problems")
    parser.add_argument("--json", default=None, help="raw output file (default bench/raw/allocators.json)")
    args = parser.parse_args(argv)
    command = this_command(argv)
    load = load_average()
    scenario, _rec, ticks = reference_ticks("res_iss_clf_qp", "reference")
    robot = scenario.robot
    m = robot.cable_count
    allocator_settings = load_control_config().allocator
    qp_settings = allocator_settings.qp
    problems = list(zip(ticks.wrench_matrices, ticks.wrenches, ticks.lower, ticks.upper))
    reduced = int(np.count_nonzero(ticks.upper[:, 1] < robot.tension_max[1] - 1e-9))
    solvers: dict[str, Solver] = {
        "proxsuite_distribute_tensions": make_distribute_tensions(TensionAllocator(allocator_settings)),
        "proxsuite_solve_box_qp": make_proxsuite_box_qp(m, qp_settings),
        "proxsuite_solve_box_qp_polished": make_proxsuite_box_qp(m, replace(qp_settings, polish=True)),
        "proxsuite_raw": make_proxsuite_raw(m, qp_settings),
        "quadprog": make_quadprog(m),
        "quadprog_distribute_tensions": make_quadprog_distribute_tensions(m, allocator_settings.wrench_tolerance),
        "osqp_cold": make_osqp_cold(m),
        "osqp_update": make_osqp_update(m, problems[0][0]),
        "pott_closed_form": pott_closed_form,
        "pott_improved": pott_improved,
    }
    names = list(solvers)
    n = len(problems)
    wall = {k: np.empty((args.repeat, n)) for k in names}
    cpu = {k: np.empty((args.repeat, n)) for k in names}
    solutions: dict[str, list] = {k: [None] * n for k in names}
    print(
        f"allocator solvers: {n} problems x {args.repeat} passes ({reduced} with cable 2's upper bound reduced); "
        f"load average {load}"
    )
    shuffle = np.random.default_rng(20261215)
    for p in range(args.repeat):
        for i, (W, w, lo, up) in enumerate(problems):
            order = [names[j] for j in shuffle.permutation(len(names))]  # no fixed predecessor (see above)
            for k in order:
                fn = solvers[k]
                c0 = time.thread_time()
                t0 = time.perf_counter()
                x = fn(W, w, lo, up)
                wall[k][p, i] = time.perf_counter() - t0
                cpu[k][p, i] = time.thread_time() - c0
                if p == 0:
                    solutions[k][i] = None if x is None else np.array(x, dtype=float)
    naive = make_quadprog(m, pinned_as_equalities=False)
    naive_failures = sum(naive(*pr) is None for pr in problems)
    # back-to-back: each solver over all problems in a row (warm caches; the interleaved figures
    # above are closer to the stack, where the allocator runs once per tick between other code)
    warm = {k: np.empty((args.repeat, n)) for k in names}
    for p in range(args.repeat):
        for k in names:
            fn = solvers[k]
            for i, (W, w, lo, up) in enumerate(problems):
                t0 = time.perf_counter()
                fn(W, w, lo, up)
                warm[k][p, i] = time.perf_counter() - t0
    # reference objective of Pott's method: min ||tau - tau_m||^2 on the same constraints
    pott_ref = []
    for W, w, lo, up in problems:
        r = solve_box_qp(np.eye(m), -0.5 * (lo + up), lo, up, W, w, settings=qp_settings)
        pott_ref.append(r.x if r.status == STATUS_SOLVED else None)
    qp_names = [
        "proxsuite_distribute_tensions",
        "proxsuite_solve_box_qp",
        "proxsuite_solve_box_qp_polished",
        "proxsuite_raw",
        "quadprog",
        "quadprog_distribute_tensions",
        "osqp_cold",
        "osqp_update",
    ]
    reference = "proxsuite_distribute_tensions"  # the stack's solutions (the allocator as it runs)
    # agreement: max |dtau| over the problems all compared solvers solved
    agreement = {}
    for a in names:
        for b in qp_names:
            if a == b or f"{b} vs {a}" in agreement:
                continue
            both = [i for i in range(n) if solutions[a][i] is not None and solutions[b][i] is not None]
            d = [float(np.max(np.abs(solutions[a][i] - solutions[b][i]))) for i in both]
            agreement[f"{a} vs {b}"] = {
                "problems": len(both),
                "max_abs_dtau_N": max(d) if d else None,
                "median_abs_dtau_N": float(np.median(d)) if d else None,
            }
    quality = {}
    for k in names:
        sol = solutions[k]
        ok = [i for i in range(n) if sol[i] is not None]
        feas = [feasibility(*problems[i], sol[i]) for i in ok]
        norms = [float(sol[i] @ sol[i]) for i in ok]
        q = {
            "returned": len(ok),
            "failed": n - len(ok),
            "max_wrench_residual": max((f[0] for f in feas), default=None),
            "max_bound_violation_N": max((f[1] for f in feas), default=None),
            "feasible": int(sum(f[0] <= FEAS_TOL and f[1] <= FEAS_TOL for f in feas)),
        }
        ref = [i for i in ok if solutions[reference][i] is not None]
        if ref:
            gaps = [norms[ok.index(i)] - float(solutions[reference][i] @ solutions[reference][i]) for i in ref]
            q["max_norm2_excess_vs_proxsuite_N2"] = float(max(gaps))
        if k.startswith("pott"):
            both = [i for i in ok if pott_ref[i] is not None]
            q["vs_own_objective_optimum"] = {
                "problems": len(both),
                "max_abs_dtau_N": max((float(np.max(np.abs(sol[i] - pott_ref[i]))) for i in both), default=None),
                "max_objective_excess_N2": max(
                    (
                        float(
                            np.sum((sol[i] - 0.5 * (problems[i][2] + problems[i][3])) ** 2)
                            - np.sum((pott_ref[i] - 0.5 * (problems[i][2] + problems[i][3])) ** 2)
                        )
                        for i in both
                    ),
                    default=None,
                ),
                "optimum_exists": int(sum(r is not None for r in pott_ref)),
            }
        quality[k] = q
    quality["quadprog"]["failures_with_pinned_cables_as_box_rows"] = int(naive_failures)
    # figures
    med = {k: float(np.median(wall[k])) for k in names}
    rows = []
    for k in names:
        yardstick = _yardstick(k, med)
        check = None if yardstick is None else ("median", "<=", med[yardstick])
        target = None if yardstick is None else f"median <= {yardstick} ({med[yardstick] * 1e6:.1f} µs)"
        note = ""
        if k == "quadprog":
            note = (
                f"cables pinned at lower == upper passed as equality rows (as box rows quadprog reports "
                f"inconsistent constraints on {naive_failures}/{n} problems)"
            )
        if k.startswith("pott"):
            note = "reference implementation of Pott (2014) for comparison; minimises ||tau - tau_m||, not ||tau||"
        rows.append(
            figure(
                "allocator_solve_s",
                k,
                "s",
                wall[k],
                target=target,
                check=check,
                command=command,
                load=load,
                notes=note,
                extra={"cpu_time": stats(cpu[k]), "quality": quality[k]},
            )
        )
    warm_med = {k: float(np.median(warm[k])) for k in names}
    for k in names:
        yardstick = _yardstick(k, warm_med)
        rows.append(
            figure(
                "allocator_solve_s",
                f"{k} (back-to-back)",
                "s",
                warm[k],
                target=None if yardstick is None else f"median <= {yardstick} ({warm_med[yardstick] * 1e6:.1f} µs)",
                check=None if yardstick is None else ("median", "<=", warm_med[yardstick]),
                command=command,
                load=load,
                notes="each solver over all problems in a row (warm caches)",
            )
        )
    cpu_med = {k: float(np.median(cpu[k])) for k in names}
    for row in rows:  # the same comparison on CPU time (each row against its yardstick on CPU time)
        yardstick = _yardstick(row["variant"], cpu_med) if row["variant"] in cpu_med else None
        if row["check"] is not None and yardstick is not None:
            row["met_cpu_time"] = cpu_med[row["variant"]] <= cpu_med[yardstick]
    print_table(rows)
    for k in names:
        q = quality[k]
        print(
            f"    {k:<24} returned {q['returned']}/{n} feasible {q['feasible']} max |W tau - w| "
            f"{q['max_wrench_residual']:.2e} max bound viol {q['max_bound_violation_N']:.2e}"
            + (
                f" | vs own-objective optimum: max |dtau| {q['vs_own_objective_optimum']['max_abs_dtau_N']:.3g} N"
                if "vs_own_objective_optimum" in q and q["vs_own_objective_optimum"]["max_abs_dtau_N"] is not None
                else ""
            )
        )
    for key, v in agreement.items():
        if v["max_abs_dtau_N"] is not None and not key.startswith("pott"):
            print(f"    agree {key:<50} max |dtau| {v['max_abs_dtau_N']:.2e} N over {v['problems']}")
    payload = {
        "figures": rows,
        "agreement": agreement,
        "quality": quality,
        "problems": n,
        "reduced_cable2_problems": reduced,
        "infeasible_problems": int(sum(s is None for s in solutions[reference])),
    }
    write_raw("allocators", payload, args.json)
    return rows


if __name__ == "__main__":
    main()
