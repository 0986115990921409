#!/usr/bin/env python3
"""Micro-benchmarks behind the suggestions in bench/README.md (measured evidence for each).

- lowest_feasible_upper_bound: cdpr_model.feasibility's LP (scipy linprog, HiGHS) per call, on the
  reference run's states and managed bounds - the tension manager calls it for every managed
  cable on every 100 Hz step.
- np.cross vs the row-wise formula (cdpr_model.kinematics.cross_rows style) for omega x lever
  (3,) x (8, 3), as in PlantSimulator.length_rates and CollisionDetector.length_residual.
- cdpr_model.dynamics.body_frame_derivative (scalar floats, what the plant's RK4 stages call) vs
  the same equations as small numpy operations (checked equal to 1e-12).
- solve_box_qp on the allocator problems: polish on / polish off.
- raw proxsuite on the allocator problems split into QP construction, settings, init, solve.
All back-to-back (warm caches), so the absolute numbers are lower than inside a tick.
Usage: scripts/bench_micro.py [--repeat N] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import load_average, reference_ticks, stats, write_raw

from cdpr_control.controllers import load_control_config
from cdpr_model.dynamics import body_frame_derivative
from cdpr_model.feasibility import hold_wrench, lowest_feasible_upper_bound
from cdpr_model.kinematics import cross3, rotation_zyx, rotation_zyx_entries, straight_wrench_matrix
from cdpr_model.qp import solve_box_qp


def timed(fn, args_list, repeat: int) -> np.ndarray:
    out = []
    for _ in range(repeat):
        for args in args_list:
            t0 = time.perf_counter()
            fn(*args)
            out.append(time.perf_counter() - t0)
    return np.asarray(out)


def body_frame_derivative_numpy(description, state, rotation, wrench_body):
    """body_frame_derivative's equations as numpy operations (comparison only)."""
    out = np.empty(12)
    out[0:3] = state[6:9]
    cp, sp = np.cos(state[4]), np.sin(state[4])
    cy, sy = np.cos(state[5]), np.sin(state[5])
    t = np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * sp / cp, sy * sp / cp, 1.0]])
    out[3:6] = t @ state[9:12]
    out[6:9] = rotation @ wrench_body[:3] / description.mass
    out[8] -= description.gravity
    omega_body = state[9:12] @ rotation
    torque = wrench_body[3:] - cross3(omega_body, description.inertia @ omega_body)
    out[9:12] = rotation @ (description.inverse_inertia @ torque)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    load = load_average()
    scenario, _rec, ticks = reference_ticks("res_iss_clf_qp")
    robot = scenario.robot
    out: dict = {"load_average_before": load}
    # 1. the tension manager's LP
    managed = np.flatnonzero(ticks.upper[:, 1] < robot.tension_max[1] - 1e-9)
    lp_args = []
    for i in managed:
        x = ticks.states[i]
        W = straight_wrench_matrix(robot.exit_points, robot.anchors, x[0:3], x[3:6])
        trial = ticks.upper[i].copy()
        trial[1] = robot.tension_max[1]
        lp_args.append((W, hold_wrench(robot.gravity_wrench), robot.tension_min, trial, 1))
    out["lowest_feasible_upper_bound_s"] = stats(timed(lowest_feasible_upper_bound, lp_args, args.repeat))
    # 2. np.cross vs row-wise formula
    omega = ticks.states[len(ticks.states) // 2, 9:12]
    lever = robot.anchors @ rotation_zyx(ticks.states[len(ticks.states) // 2, 3:6]).T

    def rowwise(a, b):
        return np.stack(
            (a[1] * b[:, 2] - a[2] * b[:, 1], a[2] * b[:, 0] - a[0] * b[:, 2], a[0] * b[:, 1] - a[1] * b[:, 0]), axis=1
        )

    assert np.allclose(rowwise(omega, lever), np.cross(omega, lever), atol=1e-15)
    out["np_cross_s"] = stats(timed(np.cross, [(omega, lever)] * 2000, args.repeat))
    out["rowwise_cross_s"] = stats(timed(rowwise, [(omega, lever)] * 2000, args.repeat))
    # 3. the plant's rigid-body derivative: scalar floats vs numpy operations
    floats_args, numpy_args = [], []
    for x, W, tau in zip(ticks.states, ticks.wrench_matrices, ticks.tensions):
        rotation = rotation_zyx(x[3:6])
        wrench = W @ tau
        wrench_body = np.concatenate((wrench[:3] @ rotation, wrench[3:] @ rotation))
        floats_args.append((robot, x, rotation_zyx_entries(x[3:6]), wrench_body))
        numpy_args.append((robot, x, rotation, wrench_body))
    for a, b in zip(floats_args[:50], numpy_args[:50]):
        assert np.allclose(body_frame_derivative(*a), body_frame_derivative_numpy(*b), rtol=1e-12, atol=1e-12)
    out["body_frame_derivative_floats_s"] = stats(timed(body_frame_derivative, floats_args, args.repeat))
    out["body_frame_derivative_numpy_s"] = stats(timed(body_frame_derivative_numpy, numpy_args, args.repeat))
    # 4. polish cost on the allocator problems
    qp = load_control_config().allocator.qp
    m = robot.cable_count
    eye, zero = np.eye(m), np.zeros(m)
    problems = [
        (eye, zero, lo, up, W, w)
        for W, w, lo, up in zip(ticks.wrench_matrices, ticks.wrenches, ticks.lower, ticks.upper)
    ]
    polished = replace(qp, polish=True)  # the allocator itself runs without it (deterministic SSE build)
    out["solve_box_qp_polish_on_s"] = stats(
        timed(lambda *a: solve_box_qp(*a, settings=polished), problems, args.repeat)
    )
    nopolish = replace(qp, polish=False)
    out["solve_box_qp_polish_off_s"] = stats(
        timed(lambda *a: solve_box_qp(*a, settings=nopolish), problems, args.repeat)
    )
    # 5. where raw proxsuite's time goes (allocator problems): QP object, settings, init, solve
    from proxsuite import proxqp

    parts = {"construct": [], "settings": [], "init": [], "solve": []}
    for _ in range(args.repeat):
        for H, g, lo, up, W, w in problems:
            t0 = time.perf_counter()
            q = proxqp.dense.QP(m, 6, 0, True)
            t1 = time.perf_counter()
            q.settings.eps_abs = qp.eps_abs
            q.settings.eps_rel = qp.eps_rel
            q.settings.max_iter = qp.max_iter
            q.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            q.settings.verbose = False
            t2 = time.perf_counter()
            q.init(H, g, W, w, None, None, None, lo, up)
            t3 = time.perf_counter()
            q.solve()
            t4 = time.perf_counter()
            for k, v in zip(("construct", "settings", "init", "solve"), (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                parts[k].append(v)
    for k, v in parts.items():
        out[f"proxsuite_raw_{k}_s"] = stats(v)
    out["load_average_after"] = load_average()
    for k, v in out.items():
        if isinstance(v, dict):
            print(f"  {k:<34} median {v['median'] * 1e6:8.1f} µs  p99 {v['p99'] * 1e6:8.1f} µs  (n={v['n']})")
    write_raw("micro", {"micro": out}, args.json)
    return out


if __name__ == "__main__":
    main()
