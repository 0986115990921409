"""`cdpr check-plant` (issue 7): passes for contract-conformant plants, fails naming the item
for deliberately broken ones (tests/helpers/broken_plant.py), and for the socket backend."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdpr_bringup.tools.check_plant import (
    Check, internal_force_hold, progress_towards, rate_check, skipped, stamp_check, static_holds,
)
from cdpr_model.kinematics import straight_wrench_matrix
from cdpr_model.scenario import load_scenario

from ros_harness import node_command, processes

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BROKEN = str(HERE / "helpers" / "broken_plant.py")
EMULATOR = REPO / "ros2_ws/src/cdpr_sim/cdpr_sim/drive_emulator.py"
LINE = re.compile(r"^(PASS|FAIL|SKIP)  (\S+)\s+(.*)$")
# This machine runs other engineers' stacks at the same time: allow 10 ms more scheduling delay
# than the default --reaction-margin (the checker's own default stays 10 ms).
SHARED_MACHINE = ["--reaction-margin", "0.02"]
FAST = ["--duration", "1.5", "--reaction-trials", "4", "--settle", "0.3", *SHARED_MACHINE]


def check_plant(namespace: str, *extra: str, timeout: float = 60.0) -> tuple[int, dict[str, str], str]:
    """Run the CLI; returns (exit code, {check: verdict}, stdout)."""
    res = subprocess.run([sys.executable, "-m", "cdpr_bringup", "check-plant", "--namespace", namespace, *extra],
                         capture_output=True, text=True, timeout=timeout)
    verdicts = {m.group(2): m.group(1) for m in map(LINE.match, res.stdout.splitlines()) if m}
    return res.returncode, verdicts, res.stdout + res.stderr


def failed(verdicts: dict[str, str]) -> set[str]:
    return {name for name, v in verdicts.items() if v == "FAIL"}


# ---- pure evaluation ---------------------------------------------------------------------------
def test_rate_and_stamp_evaluation():
    t = np.arange(301) * 0.01
    stamps = (np.arange(301) * 10_000_000 + 1_700_000_000_000_000_000).tolist()
    assert rate_check("rate.x", t.tolist(), stamps, 100.0, 0.1).passed
    assert not rate_check("rate.x", (t * 2).tolist(), stamps, 100.0, 0.1).passed  # 50 Hz arrivals
    received = [s + 1_000_000 for s in stamps]
    assert stamp_check("stamps.x", stamps, received, 0.05).passed
    swapped = stamps.copy()
    swapped[10], swapped[11] = swapped[11], swapped[10]
    assert not stamp_check("stamps.x", swapped, received, 0.05).passed
    sim_time = [k * 10_000_000 for k in range(301)]  # sim time from 0 in a realtime run: ancient stamps
    assert not stamp_check("stamps.x", sim_time, received, 0.05).passed
    assert skipped("rejection.nan", ["rejection"]) and not skipped("rate.state", ["rejection"])
    assert Check("a", None, "x").line().startswith("SKIP")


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


# ---- against running plants ----------------------------------------------------------------------
@pytest.mark.ros
def test_sim_plant_in_realtime_passes_every_check():
    params = {"mode": "realtime", "stop_at_end": False}
    with processes(node_command("cdpr_sim.plant_node", params)) as procs:
        code, verdicts, out = check_plant("/cdpr", "--duration", "2.0", "--sim", "require", *SHARED_MACHINE)
        assert procs[0].poll() is None, "the plant died during the check"
    print(out)
    assert code == 0, out
    expected = {"topics.state", "topics.cable_states", "topics.tension_cmd", "topics.sim/wrap", "topics.mode",
                "rate.state", "rate.cable_states", "rate.sim/wrap", "stamps.state", "frame.cable_states", "cables.names",
                "cables.sizes", "values.finite", "reaction", "rejection.wrong_size", "rejection.nan", "watchdog",
                "watchdog.recovery"}
    assert expected <= {k for k, v in verdicts.items() if v == "PASS"}, out


BROKEN_CASES = {
    "none": set(),
    "rate50": {"rate.state", "rate.cable_states"},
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
                [sys.executable, "-m", "cdpr_bringup", "check-plant", "--namespace", f"/broken_{fault}", *FAST,
                 "--watchdog-time", "0.3"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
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
    if fault == "rate50":  # a 50 Hz plant may also miss the reaction bound; nothing else
        got.discard("reaction")
    assert got == expected_failures, out
    assert (code == 0) == (not expected_failures), out
    if expected_failures:
        assert re.search(r"check-plant: FAIL \(.*" + re.escape(sorted(expected_failures)[0]), out)
    assert verdicts.get("topics.sim/wrap") == "SKIP"  # optional sim topics absent from a driver
    assert verdicts.get("watchdog") == "PASS" and verdicts.get("watchdog.recovery") == "PASS", out  # 1 Hz reporter


@pytest.mark.ros
def test_socket_backend_with_drive_emulator_passes():
    """plant backend:=socket + drive emulator: the plant's cycle follows the drive frames and a
    command is applied from the drive's next period, so a reaction takes up to two periods
    (within the 20 ms margin used here)."""
    assert EMULATOR.exists(), f"the drive emulator the socket backend is tested with is missing: {EMULATOR}"
    emulator = subprocess.Popen([sys.executable, "-m", "cdpr_sim.drive_emulator", "--port", "0", "--scenario", "reference"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        line = emulator.stdout.readline()
        match = re.search(r"listening on [\d.]+:(\d+)", line)
        assert match, f"drive emulator: {line!r}"
        plant = node_command("cdpr_sim.plant_node", {"mode": "realtime", "stop_at_end": False, "backend": "socket",
                                                     "socket.port": int(match.group(1))})
        with processes(plant) as procs:
            code, verdicts, out = check_plant("/cdpr", "--duration", "2.0", "--sim", "off", *SHARED_MACHINE)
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
    assert code == 0, out
    assert {"reaction", "rejection.nan", "watchdog", "rate.state"} <= {k for k, v in verdicts.items() if v == "PASS"}, out
