"""The PID after a 0.3 s controller stall in a realtime-like in-process loop (the loop of
tests/test_reference_clock.py: plant at 100 Hz behind its safety layer, the controller at 50 Hz on
a ReferenceClock advanced by the stamp differences, no tick from 4.0 s to 4.3 s, at 0.56 m/s on
`free`). A stall is seen by the controller as a jump of its time (the reference clock advances by
the 0.32 s since the last tick, then pauses on the large position error: the PID's time, the
reference time, then stands still) and as a jump of the error (115 mm, the platform stopped by the
safe hold while the reference moved on).

Anti-windup (cdpr_control.controllers.PidController, docs/design.md §6): before, the tick after the
stall integrated min(0.32, 0.1) s of that error and filled the integral to its clamp on the moving
axis (Ki z_max = 10 m/s^2), where it then stayed for as long as the clock was paused. Now that axis
is not integrated (Kp |e| > Ki z_max) and the step is at most 0.04 s.

Not fixed by it: with the allocator's least-squares fallback the PID-QP loop still diverges after
this stall with its own gains (strict xfail below). With Ki = 0 it diverges too; with the
translational Kp, Kd of pid_matched (21.4 1/s^2, 9.47 1/s instead of 300, 30) and its own
rotational gains it recovers (final error 0.46 mm): Kp = 300 on a 115 mm jump asks for about
35 m/s^2, a wrench the cables cannot produce, and the allocator's least-squares fallback (forces
and torques unweighted) then commands torques that tumble the platform (roll, pitch, yaw errors
reach pi). pid_matched and res_iss_clf_qp recover from the same stall (docs/notes/s7-small.md).
With the allocator's scaled fallback (w_hold + s* dw, s* the largest producible scale of the
wrench beyond the gravity hold; cdpr_control.allocator, control.yaml
`allocator.infeasible_fallback: scaled`) the PID-QP recovers (docs/notes/s7-fallback.md)."""

from __future__ import annotations

import numpy as np
import pytest
from stalled_loop import stalled_loop

from cdpr_control.allocator import ALLOCATION_SCALED, TensionAllocator
from cdpr_control.controllers import TickResult, load_control_config, make_controller
from cdpr_control.reference_clock import ReferenceClock
from cdpr_model.scenario import load_scenario

LIMIT = 0.008  # m, the controller node's default progress_error_limit
STALL = (4.0, 4.3)  # s, no controller tick in [4.0, 4.3)


def stalled_run(name: str, duration: float, scaled: bool = True) -> dict[str, np.ndarray]:
    """Per tick: time, error (6,) [m, rad], the PID's integral (6,), paused, the allocator's status and
    scale; and whether the plant's safe hold engaged. scaled: the allocator with the scaled fallback
    (TensionAllocator.holding, as `allocator.infeasible_fallback: scaled` gives), else the least-squares one."""
    scenario = load_scenario("free")
    robot = scenario.robot
    config = load_control_config(None)
    controller = make_controller(name, robot, config)
    allocator = TensionAllocator.holding(robot, config.allocator) if scaled else TensionAllocator(config.allocator)
    clock = ReferenceClock(0.0)
    out: dict[str, list] = {"t": [], "error": [], "integral": [], "paused": [], "status": [], "scale": []}

    def record(t: float, tick: TickResult, paused: bool) -> None:
        for key, value in (
            ("t", t),
            ("error", tick.step.output.error[:6].copy()),
            ("integral", controller.integral.copy()),
            ("paused", paused),
            ("status", tick.allocation.status),
            ("scale", tick.allocation.scale),
        ):
            out[key].append(value)

    safe_hold = stalled_loop(scenario, controller, allocator, clock, duration, STALL, record, LIMIT)
    run = {k: np.asarray(v) for k, v in out.items()}
    run["safe_hold"] = np.asarray(safe_hold)
    return run


@pytest.fixture(scope="module")
def pid_run() -> dict[str, np.ndarray]:
    return stalled_run("pid", 10.0)


def test_the_stall_is_a_jump_of_time_and_error_for_the_pid(pid_run):
    run = pid_run
    after = int(np.argmax(run["t"] >= STALL[1]))  # the first tick after the stall
    assert run["safe_hold"] and run["t"][after] - run["t"][after - 1] == pytest.approx(0.32)
    before_error = np.abs(run["error"][after - 1, :3]).max()
    jump = np.abs(run["error"][after, :3]).max()
    assert before_error < 1e-3 < 0.1 < jump  # sub-millimetre tracking, then a jump of > 100 mm
    assert run["paused"][after + 1 :].any()  # then the reference clock pauses: the PID's time stands still


def test_the_integral_does_not_wind_up_in_the_stall(pid_run):
    """Before the fix, the tick after the stall put |z| at its clamp (0.01 m s on the moving axis:
    10 m/s^2 of integral action) and it stayed there; now it stays below a tenth of it."""
    config = load_control_config(None)
    limit = config.pid.integral_limit
    after = int(np.argmax(pid_run["t"] >= STALL[1]))
    assert np.all(np.abs(pid_run["integral"][after - 1]) < 0.01 * limit)  # before the stall: tiny
    assert np.all(np.abs(pid_run["integral"][after:]) < 0.1 * limit), np.abs(pid_run["integral"][after:]).max(axis=0)


def test_the_pid_recovers_from_the_stall_with_the_scaled_fallback(pid_run):
    """The PID-QP's wrench is infeasible for many ticks after the stall; the allocator keeps the
    gravity hold and scales the rest (s* in (0, 1)), and the loop recovers (within 1 mm well before
    10 s; on the way the position error reaches ~0.43 m and the orientation error ~pi)."""
    run = pid_run
    after = int(np.argmax(run["t"] >= STALL[1]))
    scaled = run["status"][after:] == ALLOCATION_SCALED
    assert scaled.sum() > 50 and np.all((run["scale"][after:][scaled] > 0.0) & (run["scale"][after:][scaled] < 1.0))
    assert np.all(run["status"][:after] != ALLOCATION_SCALED)  # before the stall: every wrench exact
    assert np.abs(run["error"][-25:, :6]).max() < 1e-3  # the last 0.5 s: within 1 mm and 1 mrad


@pytest.mark.xfail(
    strict=True, reason="with the least-squares fallback PID-QP diverges after a 0.3 s stall (see module)"
)
def test_the_pid_recovers_from_the_stall_with_the_least_squares_fallback():
    run = stalled_run("pid", 10.0, scaled=False)
    assert np.linalg.norm(run["error"][-1, :3]) < 1e-3


def test_the_matched_pd_recovers_from_the_stall():
    """The same controller class at RES-ISS-CLF-QP's stiffness and damping (pid_matched, Ki = 0)
    recovers: the divergence of `pid` is its gains' under saturation, not the loop's."""
    run = stalled_run("pid_matched", 8.0)
    assert run["safe_hold"] and np.abs(run["error"][-10:, :3]).max() < 1e-3
