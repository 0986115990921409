"""`cdpr check-plant` (issue 7): passes for contract-conformant plants, fails naming the item
for deliberately broken ones (tests/helpers/broken_plant.py), and for the socket backend.

Some verdicts are wall-clock measurements of this machine (TIMING: rates and ages of the stamps
of a realtime plant, the reaction time, the watchdog's engage delay); a loaded machine can fail
them for a conformant plant (issue 16: no wall-clock thresholds in tests). Their verdict logic is
tested here on synthetic timestamps through the checker's own functions; against running plants
the tests assert that they ran and report their measurements, and that every other check passes.
A fault that breaks a timing check (a 50 Hz plant) is far beyond its tolerance and still fails."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_graph import graph_ready
from ros_harness import node_command, processes, ros_peer, spin_until

from cdpr_bringup.tools.check_plant import (
    Check,
    checker_delays,
    estimate_error_check,
    estimate_stamp_check,
    failed_checks,
    fk_pose,
    internal_force_hold,
    progress_towards,
    rate_check,
    reaction_check,
    skipped,
    stamp_check,
    static_holds,
    watchdog_delay_check,
    watchdog_window,
)
from cdpr_model.cables import length_jacobian
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.scenario import load_scenario

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BROKEN = str(HERE / "helpers" / "broken_plant.py")
EMULATOR = REPO / "ros2_ws/src/cdpr_sim/cdpr_sim/drive_emulator.py"
LINE = re.compile(r"^(PASS|FAIL|SKIP)  (\S+)\s+(.*)$")
TRIALS = 4  # --reaction-trials of every run here
REACTION = ["--reaction-trials", str(TRIALS)]
FAST = ["--duration", "1.5", *REACTION, "--settle", "0.3"]
# what a timing check reports when it ran: rate.* the stamp rate; stamps.* strictly increasing stamps
# (not a timing matter: asserted) and the ages; reaction a time for every trial (each trial's effort
# moved to the command); watchdog the delay of the safe hold it engaged, or the checker's longest command
# gap when a busy machine made the plant report its safe hold while commanded (watchdog.recovery then not run)
MEASURED = {
    "rate.": r"(\d+\.\d|inf) Hz by stamps",
    "stamps.": r"^increasing; age at arrival median -?\d+\.\d ms, p1 -?\d+\.\d ms, p99 -?\d+\.\d ms",
    "reaction": rf"max -?\d+\.\d ms, median -?\d+\.\d ms over {TRIALS} trials",
    "watchdog": r"'SAFE_HOLD' in safety.state \d+\.\d{3} s after the last command"
    r"|safe hold reported while commanded at 50 Hz, longest gap between the checker's commands \d+ ms",
}


def check_plant(namespace: str, *extra: str, timeout: float = 60.0) -> tuple[int, dict[str, str], str]:
    """Run the CLI; returns (exit code, {check: verdict}, stdout)."""
    res = subprocess.run(
        [sys.executable, "-m", "cdpr_bringup", "check-plant", "--namespace", namespace, *extra],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    verdicts = {m.group(2): m.group(1) for m in map(LINE.match, res.stdout.splitlines()) if m}
    return res.returncode, verdicts, res.stdout + res.stderr


def failed(verdicts: dict[str, str]) -> set[str]:
    return {name for name, v in verdicts.items() if v == "FAIL"}


def passed(verdicts: dict[str, str]) -> set[str]:
    return {name for name, v in verdicts.items() if v == "PASS"}


def timing(name: str) -> bool:
    """A check whose verdict is a wall-clock measurement of this machine (see the module docstring)."""
    return name.startswith(("rate.", "stamps.")) or name in ("reaction", "watchdog")


def assert_measured(names: set[str], out: str) -> None:
    """Each timing check in `names` ran (PASS or FAIL, not SKIP) and reported its measured values."""
    values = {m.group(2): (m.group(1), m.group(3)) for m in map(LINE.match, out.splitlines()) if m}
    for name in sorted(names):
        assert name in values and values[name][0] != "SKIP", f"{name} did not run\n{out}"
        pattern = next(p for prefix, p in MEASURED.items() if name.startswith(prefix))
        assert re.search(pattern, values[name][1]), f"{name}: no measurement in {values[name][1]!r}\n{out}"


def assert_conformant(code: int, verdicts: dict[str, str], out: str, expected: set[str]) -> None:
    """A correct plant: every expected check that is not a timing check passes and no such check
    fails; the timing checks ran and reported their measurements (their verdicts not asserted); the
    exit code is the checker's verdict (0 iff nothing failed)."""
    if not re.search(r"^(PASS|FAIL)  watchdog +'SAFE_HOLD' in", out, re.M):
        expected = expected - {"watchdog.recovery"}
    assert {n for n in expected if not timing(n)} <= passed(verdicts), out
    assert {n for n in failed(verdicts) if not timing(n)} == set(), out
    assert_measured({n for n in expected if timing(n)}, out)
    assert code == (1 if failed(verdicts) else 0) and "check-plant: " in out, out


# ---- pure evaluation ---------------------------------------------------------------------------
@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_rate_and_stamp_evaluation():
    t = np.arange(301) * 0.01
    stamps = (np.arange(301) * 10_000_000 + 1_700_000_000_000_000_000).tolist()
    assert rate_check("rate.x", t.tolist(), stamps, 100.0, 0.1).passed
    slow = (np.arange(301) * 20_000_000 + 1_700_000_000_000_000_000).tolist()
    assert not rate_check("rate.x", (t * 2).tolist(), slow, 100.0, 0.1).passed  # a 50 Hz publisher
    # judged by stamps: a checker that received them in bursts (busy machine), or lost every 7th,
    # does not fail a 100 Hz publisher; the losses are reported
    bursty = np.repeat(t[::10], 10)[:301]
    assert rate_check("rate.x", bursty.tolist(), stamps, 100.0, 0.1).passed
    lossy = [s for k, s in enumerate(stamps) if k % 7 != 3]
    check = rate_check("rate.x", t[: len(lossy)].tolist(), lossy, 100.0, 0.1)
    assert check.passed and f"{301 - len(lossy)} missing" in check.value, check.value
    received = [s + 1_000_000 for s in stamps]
    assert stamp_check("stamps.x", stamps, received, 0.05).passed
    swapped = stamps.copy()
    swapped[10], swapped[11] = swapped[11], swapped[10]
    assert not stamp_check("stamps.x", swapped, received, 0.05).passed
    sim_time = [k * 10_000_000 for k in range(301)]  # sim time from 0 in a realtime run: ancient stamps
    assert not stamp_check("stamps.x", sim_time, received, 0.05).passed
    # ages bounded relative to the checker's own lag: 80 ms late arrivals fail alone, pass when the
    # checker's own loop-back probe was 40 ms late over the same window
    late = [s + 80_000_000 for s in stamps]
    assert not stamp_check("stamps.x", stamps, late, 0.05).passed
    assert stamp_check("stamps.x", stamps, late, 0.05, own_lag=0.04).passed
    assert not stamp_check("stamps.x", stamps, late, 0.05, own_lag=0.02).passed
    # a checker stalled 300 ms (no probe tick from 1.00 s to 1.30 s): the samples stamped in the stall
    # arrive up to 300 ms old; that part of their age is the checker's
    ticks = [s for s in stamps if not stamps[100] < s < stamps[130]]
    stalled = [s + 1_000_000 if not stamps[100] < s < stamps[130] else stamps[130] + 1_000_000 for s in stamps]
    delays = checker_delays(stamps, ticks, 0.01)
    assert delays[115] == pytest.approx(0.14) and delays[50] == 0.0
    assert not stamp_check("stamps.x", stamps, stalled, 0.05).passed
    assert stamp_check("stamps.x", stamps, stalled, 0.05, 0.0, delays).passed
    assert skipped("rejection.nan", ["rejection"]) and not skipped("rate.state", ["rejection"])
    assert Check("a", None, "x").line().startswith("SKIP")
    # a failed stamp check fails the run (its verdict is computed with numpy)
    results = [stamp_check("stamps.x", stamps, late, 0.05), Check("b", True, ""), Check("c", None, "")]
    assert failed_checks(results) == ["stamps.x"]


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_verdicts_are_python_bools():
    """A Check built from a numpy verdict holds a Python bool (None stays None), so every reader
    (`is False`, `is True`, failed_checks, JSON) sees the verdict; the numpy-computed checks give
    both outcomes as bools."""
    stamps = (np.arange(301) * 10_000_000 + 1_700_000_000_000_000_000).tolist()
    received = [s + 1_000_000 for s in stamps]
    late = [s + 80_000_000 for s in stamps]
    t = (np.arange(301) * 0.01).tolist()
    slow = stamps[::2]
    verdicts = {
        "stamp pass": (stamp_check("stamps.x", stamps, received, 0.05), True),
        "stamp fail": (stamp_check("stamps.x", stamps, late, 0.05), False),
        "rate pass": (rate_check("rate.x", t, stamps, 100.0, 0.1), True),
        "rate fail": (rate_check("rate.x", t[::2], slow, 100.0, 0.1), False),
        "numpy true": (Check("a", np.bool_(True), ""), True),
        "numpy false": (Check("a", np.float64(1.0) > 2.0, ""), False),
    }
    for what, (check, expected) in verdicts.items():
        assert type(check.passed) is bool and check.passed is expected, (what, check)
    assert Check("c", None, "").passed is None
    assert failed_checks([c for c, _ in verdicts.values()]) == ["stamps.x", "rate.x", "a"]


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_reaction_verdict():
    """period 10 ms + margin 10 ms: a reaction within the bound passes; one of bound + 1 ms on the
    3rd sample stamped after the command fails naming the trial; a late one reached by the 2nd
    sample (a plant step delayed by its timer, judged by rate/stamps) passes."""
    bound = 0.01 + 0.01
    fast = reaction_check([0.004, 0.012, bound], [1, 2, 3], [0.005, 0.014, 0.021], bound, 2.0)
    assert fast.passed and "over 3 trials" in fast.value and "max 20.0 ms" in fast.value, fast.value
    assert reaction_check([0.004, 0.035], [1, 2], [0.005, 0.036], bound, 2.0).passed
    late = reaction_check([0.004, bound + 0.001, 0.006], [1, 3, 1], [0.005, 0.022, 0.007], bound, 2.0)
    assert not late.passed and "trial 2 21.0 ms on sample 3" in late.value, late.value
    assert re.search(MEASURED["reaction"].replace(str(TRIALS), "3"), late.value), late.value  # still measured
    assert "trial 1" not in late.value and "trial 3" not in late.value, late.value
    assert not reaction_check([], [], [], bound, 2.0).passed


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_watchdog_verdict():
    """watchdog 0.1 s, plant period 10 ms: the first safe-hold report may arrive from 85 ms (one
    step + 5 ms early) to 1.6 s (a 1 Hz reporter) after the last command."""
    assert watchdog_window(0.1, 0.01) == pytest.approx((0.085, 1.6))
    for after, ok in ((0.1, True), (0.086, True), (1.59, True), (0.084, False), (0.0, False), (1.61, False)):
        check = watchdog_delay_check(after, 0.1, 0.01, "safety.state", "SAFE_HOLD")
        assert check.passed is ok, (after, check.value)
        assert re.search(MEASURED["watchdog"], check.value), check.value


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_reaction_commands_are_static_holds_of_the_measured_pose():
    scenario = load_scenario("reference")
    robot = scenario.robot
    state = np.concatenate((scenario.start_position, scenario.start_orientation, np.zeros(6)))
    a, b = static_holds(robot, state, 2.0)
    w = straight_wrench_matrix(robot.exit_points, robot.anchors, state[0:3], state[3:6])
    gravity_hold = -robot.gravity_wrench
    np.testing.assert_allclose(w @ a, gravity_hold, atol=1e-6)
    np.testing.assert_allclose(w @ b, gravity_hold, atol=1e-6)  # same wrench: the platform stays put
    assert np.max(np.abs(b - a)) == pytest.approx(2.0)
    assert np.all(b >= robot.tension_min) and np.all(b <= robot.tension_max)
    # near the lower bound the internal force is shrunk to stay feasible
    lower = a - 0.5
    c = internal_force_hold(w, a, lower, robot.tension_max, 2.0)
    assert np.all(c >= lower) and np.max(np.abs(c - a)) > 0
    assert progress_towards(b, a, b) == pytest.approx(1.0) and progress_towards(a, a, b) == pytest.approx(0.0)


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_estimate_checks():
    cables = [1_000 + 10 * k for k in range(100)]
    assert estimate_stamp_check(cables[5:], cables).passed
    assert estimate_stamp_check([cables[0] - 10, *cables[5:], cables[-1] + 10], cables).passed  # outside: not judged
    shifted = [s + 3 for s in cables[5:]]  # an estimator restamping with its own clock
    assert not estimate_stamp_check(shifted, cables).passed
    truth = {s: np.zeros(12) for s in cables}
    est = {s: np.zeros(12) for s in cables}
    for k, s in enumerate(cables):  # 0.3 mm along x and 0.03 deg of yaw, alternating sign
        est[s][0], est[s][5] = (-1) ** k * 0.3e-3, (-1) ** k * np.radians(0.03)
    check = estimate_error_check(est, truth, 0.5e-3, np.radians(0.05))
    assert check.passed and "0.300 mm" in check.value and "0.0300 deg" in check.value, check.value
    assert not estimate_error_check(est, truth, 0.2e-3, np.radians(0.05)).passed
    assert not estimate_error_check(est, truth, 0.5e-3, np.radians(0.02)).passed
    wrapped = {s: v.copy() for s, v in truth.items()}  # +pi vs -pi is no error
    for s in cables:
        wrapped[s][5], truth[s][5] = np.pi - 1e-9, -np.pi + 1e-9
    assert estimate_error_check(wrapped, truth, 1e-6, 1e-6).passed
    assert not estimate_error_check(est, {}, 1.0, 1.0).passed


@pytest.mark.workers  # pure: first stage (tests/conftest.py)
def test_checker_fk_recovers_the_pose_from_stretched_encoder_lengths():
    """The checker's own FK (no state published): encoder lengths L0 = L EA / (EA + tau) of a
    known pose, the FK of them (stretch compensated) returns that pose from 2 cm / 2 deg away."""
    scenario = load_scenario("reference")
    robot = scenario.robot
    offset = np.array([0.05, -0.03, 0.02, 0.01, 0.0, 0.02])
    pose = np.concatenate((scenario.start_position, scenario.start_orientation)) + offset
    lengths, _ = length_jacobian(robot.exit_points, robot.anchors, pose)
    tensions = np.linspace(20.0, 60.0, robot.cable_count)
    encoder = lengths * robot.cable_stiffness_ea / (robot.cable_stiffness_ea + tensions)
    assert np.max(lengths - encoder) > 1e-4  # the stretch matters (> 0.1 mm)
    start = pose[:6] + np.array([0.02, -0.02, 0.01, np.radians(2), -np.radians(1), np.radians(2)])
    np.testing.assert_allclose(fk_pose(robot, encoder, tensions, start), pose, atol=1e-9)


# ---- against running plants ----------------------------------------------------------------------
@pytest.mark.ros
def test_sim_plant_in_realtime_passes_every_check():
    params = {"mode": "realtime", "stop_at_end": False}
    with processes(node_command("cdpr_sim.plant_node", params)) as procs:
        code, verdicts, out = check_plant("/cdpr", "--duration", "1.5", "--sim", "require", *REACTION)
        assert procs[0].poll() is None, "the plant died during the check"
    print(out)
    expected = {
        "topics.state",
        "topics.cable_states",
        "topics.tension_cmd",
        "topics.sim/wrap",
        "topics.mode",
        "rate.state",
        "rate.cable_states",
        "rate.sim/wrap",
        "stamps.state",
        "frame.cable_states",
        "cables.names",
        "cables.sizes",
        "values.finite",
        "reaction",
        "rejection.wrong_size",
        "rejection.nan",
        "watchdog",
        "watchdog.recovery",
    }
    assert_conformant(code, verdicts, out, expected)


@pytest.mark.ros
@pytest.mark.parametrize("sensing", ["realistic", "realistic_tracker"])
def test_realistic_sensing_plant_with_the_estimator_passes(sensing):
    """The realistic contract: the sim plant publishes cable_states (+ tracker/pose) and its truth
    on sim/state, not state; the state_estimator node publishes state. check-plant (--pose auto
    decides 'estimated') validates the driver's topics, that every estimated state carries a
    cable_states stamp, and the estimate against sim/state (RMS <= 0.5 mm / 0.05 deg)."""
    tracker = sensing == "realistic_tracker"
    plant = node_command("cdpr_sim.plant_node", {"mode": "realtime", "stop_at_end": False, "sensing": sensing})
    estimator = node_command("cdpr_collision.estimator_node", {"mode": "realtime", "tracker": tracker})
    with processes(plant, estimator) as procs:
        # readiness: the estimator's state and the plant's cable_states are in the graph before the
        # checker looks (it decides 'estimated' from who publishes state; a busy machine once started
        # the estimator after the checker had looked: "no state estimator running")
        with ros_peer("check_plant_ready") as (node, ex):
            topics = ["/cdpr/state", "/cdpr/cable_states", *(["/cdpr/tracker/pose"] if tracker else [])]
            ready = graph_ready(node, publishers=dict.fromkeys(topics, 1))
            assert spin_until(ex, ready, 60.0, procs), "plant or estimator did not come up"
        code, verdicts, out = check_plant(
            "/cdpr", "--duration", "2.0", *(["--tracker", "require"] if tracker else []), *REACTION
        )
        alive = [p.poll() is None for p in procs]
    print(out)
    assert all(alive), out
    assert "pose estimated" in out, out
    expected = {
        "topics.cable_states",
        "topics.state",
        "topics.tension_cmd",
        "rate.cable_states",
        "stamps.cable_states",
        "rate.state",
        "stamps.state",
        "estimate.stamps",
        "estimate.error",
        "cables.names",
        "reaction",
        "rejection.nan",
        "watchdog",
    }
    if tracker:
        expected |= {"topics.tracker/pose", "rate.tracker/pose", "stamps.tracker/pose", "frame.tracker/pose"}
    assert_conformant(code, verdicts, out, expected)


@pytest.mark.ros
def test_driver_without_estimator_is_checked_on_cable_states_alone():
    """A driver that publishes only cable_states (no state anywhere): the checker holds the pose of
    its own FK, skips estimate.* and passes; demanding a tracker that is absent fails naming it."""
    plant = node_command("cdpr_sim.plant_node", {"mode": "realtime", "stop_at_end": False, "sensing": "realistic"})
    with processes(plant) as procs:
        code, verdicts, out = check_plant(
            "/cdpr",
            "--duration",
            "1.5",
            "--pose",
            "estimated",
            "--sim",
            "off",
            "--skip",
            "watchdog",
            "rejection",
            *REACTION,
        )
        code_trk, verdicts_trk, out_trk = check_plant(
            "/cdpr",
            "--pose",
            "estimated",
            "--tracker",
            "require",
            "--timeout",
            "3",
            "--duration",
            "0.5",
            "--skip",
            "watchdog",
            "rejection",
            "reaction",
        )
        alive = procs[0].poll() is None
    print(out, out_trk)
    assert alive, out
    assert verdicts.get("topics.state") == "SKIP" and verdicts.get("estimate.stamps") == "SKIP", out
    assert_conformant(code, verdicts, out, {"rate.cable_states", "stamps.cable_states", "cables.names", "reaction"})
    assert code_trk == 1 and verdicts_trk.get("topics.tracker/pose") == "FAIL", out_trk


BROKEN_CASES = {
    "none": set(),
    "rate50": {"rate.state", "rate.cable_states"},  # stamps 20 ms apart: 50 % below 100 Hz, tolerance 10 %
    "frame": {"frame.state", "frame.cable_states"},
    "nan": {"rejection.wrong_size", "rejection.nan"},
    "sensordata": set(),  # best-effort measurements (sensor-data profile): conformant (issue 15)
}


@pytest.fixture(scope="module")
def broken_results() -> dict[str, tuple[int, dict[str, str], str, bool]]:
    """Every fault variant (own namespace each), one plant + checker pair at a time: check-plant
    measures rates and latencies on the wall clock, and four pairs at once on two busy cores made
    the checkers lag seconds behind (false rate/stamp failures):
    fault -> (exit code, verdicts, output, plant alive at the end)."""
    results = {}
    for fault in BROKEN_CASES:
        cmd = [sys.executable, BROKEN, fault, "--ros-args", "-r", f"__ns:=/broken_{fault}", "-p", "watchdog_time:=0.3"]
        with processes(cmd) as (plant,):
            checker = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "cdpr_bringup",
                    "check-plant",
                    "--namespace",
                    f"/broken_{fault}",
                    *FAST,
                    "--watchdog-time",
                    "0.3",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                timeout=120,
            )
            out = checker.stdout
            verdicts = {m.group(2): m.group(1) for m in map(LINE.match, out.splitlines()) if m}
            results[fault] = (checker.returncode, verdicts, out, plant.poll() is None)
    return results


@pytest.mark.ros
@pytest.mark.parametrize("fault", list(BROKEN_CASES))
def test_broken_plant_fails_naming_the_item(fault, broken_results):
    code, verdicts, out, alive = broken_results[fault]
    expected_failures = BROKEN_CASES[fault]
    print(out)
    assert alive, out
    got = failed(verdicts)
    # the fault fails the checks it breaks, and no other check but (on a busy machine) a timing one
    assert expected_failures <= got, out
    assert {n for n in got - expected_failures if not timing(n)} == set(), out
    assert_measured({"rate.state", "rate.cable_states", "stamps.state", "stamps.cable_states", "reaction"}, out)
    assert code == (1 if got else 0), out
    if expected_failures:
        assert re.search(r"check-plant: FAIL \(.*" + re.escape(sorted(expected_failures)[0]), out)
    assert verdicts.get("topics.sim/wrap") == "SKIP"  # optional sim topics absent from a driver
    assert_measured({"watchdog"}, out)  # the 1 Hz reporter engaged the safe hold, and left it again:
    if re.search(r"^(PASS|FAIL)  watchdog +'SAFE_HOLD' in", out, re.M):  # recovery runs after a measured engage
        assert verdicts.get("watchdog.recovery") == "PASS", out


@pytest.mark.ros
def test_socket_backend_with_drive_emulator_passes():
    """plant backend:=socket + drive emulator: the plant's cycle follows the drive frames and a
    command is applied from the drive's next period, so a reaction takes up to two periods
    (reported, a timing verdict not asserted here)."""
    assert EMULATOR.exists(), f"the drive emulator the socket backend is tested with is missing: {EMULATOR}"
    emulator = subprocess.Popen(
        [sys.executable, "-m", "cdpr_sim.drive_emulator", "--port", "0", "--scenario", "reference"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    try:
        line = emulator.stdout.readline()
        match = re.search(r"listening on [\d.]+:(\d+)", line)
        assert match, f"drive emulator: {line!r}"
        plant = node_command(
            "cdpr_sim.plant_node",
            {"mode": "realtime", "stop_at_end": False, "backend": "socket", "socket.port": int(match.group(1))},
        )
        with processes(plant) as procs:
            code, verdicts, out = check_plant("/cdpr", "--duration", "1.5", "--sim", "off", *REACTION)
            alive = procs[0].poll() is None and emulator.poll() is None
    finally:
        if emulator.poll() is None:
            os.killpg(emulator.pid, signal.SIGINT)
        try:
            emulator.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(emulator.pid, signal.SIGKILL)
            emulator.wait()
    print(out)
    assert alive, out
    assert_conformant(code, verdicts, out, {"reaction", "rejection.nan", "watchdog", "rate.state"})
