"""The PID after a 0.3 s controller stall in a realtime-like in-process loop (the loop of
tests/test_reference_clock.py: plant at 100 Hz behind its safety layer, the controller at 50 Hz on
a ReferenceClock advanced by the stamp differences, no tick from 4.0 s to 4.3 s, at 0.56 m/s on
`free`). A stall is seen by the controller as a jump of its time (the reference clock advances by
the 0.32 s since the last tick, then pauses on the large position error: the PID's time, the
reference time, then stands still) and as a jump of the error (115 mm, the platform stopped by the
safe hold while the reference moved on; the stop also turned it by 0.56 rad at 5 rad/s).

Anti-windup (cdpr_control.controllers.PidController, docs/design.md §6): before, the tick after the
stall integrated min(0.32, 0.1) s of that error and filled the integral to its clamp on the moving
axis (Ki z_max = 10 m/s^2), where it then stayed for as long as the clock was paused. Now that axis
is not integrated (Kp |e| > Ki z_max), the step is at most 0.04 s, and no axis integrates on a
tick whose wrench is saturated.

Feedback saturation (PID-QP, docs/design.md §6): Kp = 300 on a 115 mm jump asks for about 35 m/s^2,
a wrench the cables cannot produce. Unsaturated, the allocator's default least-squares fallback
(forces and torques unweighted) commands torques that tumble the platform (roll, pitch, yaw errors
reach pi) and the loop diverges; the allocator's scaled fallback (control.yaml
`allocator.infeasible_fallback: scaled`) lets it recover through a 435 mm excursion. With its
feedback saturation on (control.yaml `pid.feedback_saturation: true`; off by default, the paper's
baseline) the PID commands the compensation and feed-forward wrench plus s* times the feedback,
s* the largest scale the allocator can produce (the scaled fallback's LP), and every such wrench is
allocated exactly behind the least-squares fallback. The recovery is chaotic: over 11 phases of the
stall the saturated PID recovers in 8 behind the least squares (the unsaturated one in none, behind
the scaled fallback in 8); this file's 4.0 s phase is one of the three it does not
(docs/notes/s8-pid.md)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from stalled_loop import stalled_loop

from cdpr_control.allocator import ALLOCATION_EXACT, ALLOCATION_LEAST_SQUARES, ALLOCATION_SCALED, TensionAllocator
from cdpr_control.controllers import TickResult, load_control_config, make_controller
from cdpr_control.reference_clock import ReferenceClock
from cdpr_model.scenario import load_scenario

LIMIT = 0.008  # m, the controller node's default progress_error_limit
STALL = (4.0, 4.3)  # s, no controller tick in [4.0, 4.3)


def stalled_run(
    name: str, duration: float, scaled: bool = False, saturation: bool = True, stall: tuple[float, float] = STALL
) -> dict[str, np.ndarray]:
    """Per tick: time, error (6,) [m, rad], the PID's integral (6,), paused, the allocator's status and
    scale, the PID's fallback and feedback scale; and whether the plant's safe hold engaged. scaled:
    the allocator with the scaled fallback (TensionAllocator.holding, as `allocator.infeasible_fallback:
    scaled` gives), else the contract's least-squares one (the bundled default); saturation: the
    PID's feedback saturation (control.yaml pid.feedback_saturation: true; off in the bundled file), else off."""
    scenario = load_scenario("free")
    robot = scenario.robot
    config = load_control_config(None)
    controller = make_controller(name, robot, replace(config, pid_feedback_saturation=saturation))
    allocator = TensionAllocator.holding(robot, config.allocator) if scaled else TensionAllocator(config.allocator)
    clock = ReferenceClock(0.0)
    out: dict[str, list] = {
        "t": [],
        "error": [],
        "integral": [],
        "paused": [],
        "status": [],
        "scale": [],
        "fallback": [],
        "feedback_scale": [],
    }

    def record(t: float, tick: TickResult, paused: bool) -> None:
        for key, value in (
            ("t", t),
            ("error", tick.step.output.error[:6].copy()),
            ("integral", controller.integral.copy()),
            ("paused", paused),
            ("status", tick.allocation.status),
            ("scale", tick.allocation.scale),
            ("fallback", tick.step.output.fallback),
            ("feedback_scale", tick.step.output.feedback_scale),
        ):
            out[key].append(value)

    safe_hold = stalled_loop(scenario, controller, allocator, clock, duration, stall, record, LIMIT)
    run = {k: np.asarray(v) for k, v in out.items()}
    run["safe_hold"] = np.asarray(safe_hold)
    return run


@pytest.fixture(scope="module")
def pid_run() -> dict[str, np.ndarray]:
    """The PID with its feedback saturation on (`pid.feedback_saturation: true`) behind the bundled
    allocator (the contract's least-squares fallback)."""
    return stalled_run("pid", 10.0)


def after_stall(run: dict[str, np.ndarray]) -> int:
    """Index of the first tick after the stall."""
    return int(np.argmax(run["t"] >= STALL[1]))


def recovery(run: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """(peak position error [m], peak orientation error [rad] after the stall, the time [s] from which
    every error stays within 1 mm and 1 mrad; inf if never)."""
    after = after_stall(run)
    outside = np.nonzero(np.abs(run["error"][:, :6]).max(axis=1) >= 1e-3)[0]
    settled = outside[-1] + 1 if outside.size else 0
    time = float(run["t"][settled]) if settled < len(run["t"]) else float("inf")
    return (
        float(np.linalg.norm(run["error"][after:, :3], axis=1).max()),
        float(np.abs(run["error"][after:, 3:6]).max()),
        time,
    )


def test_the_stall_is_a_jump_of_time_and_error_for_the_pid(pid_run):
    run = pid_run
    after = after_stall(run)
    assert run["safe_hold"] and run["t"][after] - run["t"][after - 1] == pytest.approx(0.32)
    before_error = np.abs(run["error"][after - 1, :3]).max()
    jump = np.abs(run["error"][after, :3]).max()
    assert before_error < 1e-3 < 0.1 < jump  # sub-millimetre tracking, then a jump of > 100 mm
    assert run["paused"][after + 1 :].any()  # then the reference clock pauses: the PID's time stands still


def test_the_integral_does_not_wind_up_in_the_stall(pid_run):
    """Before the fix, the tick after the stall put |z| at its clamp (0.01 m s on the moving axis:
    10 m/s^2 of integral action) and it stayed there; now it stays below a tenth of it, and it is
    not advanced on any saturated tick."""
    config = load_control_config(None)
    limit = config.pid.integral_limit
    after = after_stall(pid_run)
    assert np.all(np.abs(pid_run["integral"][after - 1]) < 0.01 * limit)  # before the stall: tiny
    assert np.all(np.abs(pid_run["integral"][after:]) < 0.1 * limit), np.abs(pid_run["integral"][after:]).max(axis=0)
    saturated = np.nonzero(pid_run["fallback"] != "")[0]
    assert saturated.size > 50
    assert np.array_equal(pid_run["integral"][saturated], pid_run["integral"][saturated - 1])  # frozen


def test_the_saturated_wrench_is_allocated_exactly_after_the_stall(pid_run):
    """With its feedback saturated the PID-QP's wrench is scaled for many ticks after the stall
    (s* in (0, 1)) and the allocator (the contract's least-squares fallback) produces every scaled
    wrench exactly: the least squares is reached only where no base is producible."""
    run = pid_run
    after = after_stall(run)
    scaled = run["fallback"] == "feedback_scaled"
    assert not (run["fallback"][:after] != "").any()  # before the stall: nothing saturated
    assert scaled.sum() > 50 and np.all((run["feedback_scale"][scaled] > 0.0) & (run["feedback_scale"][scaled] < 1.0))
    assert np.all(run["status"][scaled | (run["fallback"] == "gravity_hold_scaled")] == ALLOCATION_EXACT)
    assert np.all(run["status"] != ALLOCATION_SCALED)  # the least-squares allocator: no scaled fallback
    unsaturated = run["fallback"] == "feedback_unsaturated"
    assert np.all(run["status"][unsaturated] == ALLOCATION_LEAST_SQUARES)


@pytest.mark.xfail(
    strict=True,
    reason="this stall phase (4.0-4.3 s) still tumbles the saturated PID-QP behind the least squares: the "
    "recovery after the stall is chaotic (it recovered, 421 mm, before the scaled LP's s was backed off by "
    "1e-6 on main); over 11 phases it recovers in 8 (test below; docs/notes/s8-pid.md)",
)
def test_the_pid_recovers_from_the_stall_with_the_least_squares_fallback(pid_run):
    assert np.abs(pid_run["error"][-25:, :6]).max() < 1e-3  # the last 0.5 s: within 1 mm and 1 mrad


PHASES = tuple(round(3.80 + 0.04 * i, 2) for i in range(11))  # s, stall starts 3.80 ... 4.20 (0.3 s each)


def recovered_phases(saturation: bool, scaled: bool) -> list[float]:
    """Stall starts (of PHASES) after which the PID is within 1 mm and 1 mrad by 12 s."""
    return [
        start
        for start in PHASES
        if np.isfinite(
            recovery(stalled_run("pid", 12.0, scaled=scaled, saturation=saturation, stall=(start, start + 0.3)))[2]
        )
    ]


def test_saturated_the_pid_recovers_from_most_stalls_with_the_least_squares_fallback():
    """Over 11 phases of the 0.3 s stall (3.80 ... 4.20 s) the saturated PID-QP recovers behind the
    contract's least-squares fallback in 8 (7 required), the unsaturated one in none: about as often
    as the unsaturated PID behind the allocator's scaled fallback (also 8; docs/notes/s8-pid.md)."""
    saturated = recovered_phases(saturation=True, scaled=False)
    assert len(saturated) >= 7, saturated
    assert recovered_phases(saturation=False, scaled=False) == []


def test_unsaturated_the_pid_diverges_with_the_least_squares_fallback():
    """The case the saturation fixes: without it (the bundled default, the paper's baseline) the
    least-squares fallback tumbles the platform."""
    run = stalled_run("pid", 10.0, saturation=False)
    assert np.all(run["fallback"] == "") and np.linalg.norm(run["error"][-1, :3]) > 0.1
    assert np.abs(run["error"][after_stall(run) :, 3:6]).max() > 3.0  # an orientation error near pi


def test_unsaturated_the_pid_recovers_with_the_scaled_fallback():
    """The allocator's scaled fallback alone (docs/notes/s7-fallback.md): the wrench is infeasible for
    many ticks after the stall; the allocator keeps the gravity hold and scales the rest (s* in (0, 1))
    and the loop recovers (within 1 mm well before 10 s; on the way the position error reaches
    ~0.43 m and the orientation error ~pi)."""
    run = stalled_run("pid", 10.0, scaled=True, saturation=False)
    after = after_stall(run)
    scaled = run["status"][after:] == ALLOCATION_SCALED
    assert scaled.sum() > 50 and np.all((run["scale"][after:][scaled] > 0.0) & (run["scale"][after:][scaled] < 1.0))
    assert np.all(run["status"][:after] != ALLOCATION_SCALED)  # before the stall: every wrench exact
    assert np.abs(run["error"][-25:, :6]).max() < 1e-3  # the last 0.5 s: within 1 mm and 1 mrad


def test_the_matched_pd_recovers_from_the_stall():
    """The same controller class at RES-ISS-CLF-QP's stiffness and damping (pid_matched, Ki = 0)
    recovers, behind either fallback, with or without the feedback saturation (the bundled default: without)."""
    for scaled in (False, True):
        for saturation in (False, True):
            run = stalled_run("pid_matched", 8.0, scaled=scaled, saturation=saturation)
            assert run["safe_hold"] and np.abs(run["error"][-10:, :3]).max() < 1e-3, (scaled, saturation)
