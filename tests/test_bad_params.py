"""Bad parameters / YAML at start-up (issue 7): every node exits with status 2 and an error
message naming the field, before it publishes anything.

Each case runs `python -m <module> --ros-args -p ...` as a subprocess (all cases of a test
concurrently, each with a timeout).
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import yaml
from procs import describe_process
from ros_harness import node_command

from cdpr_bringup.orchestration.orchestrate import STACK_NODES
from cdpr_control.controllers import bundled_control_config
from cdpr_model.description import bundled_config
from cdpr_model.scenario import scenario_path

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

TIMEOUT = 120.0  # s per case: all cases start at once on a shared 2-core machine
# node -> module: the stack's nodes from the orchestrator's node table, and the fault relay
NODES = {
    **{
        name: STACK_NODES[name].module
        for name in ("plant", "collision_detector", "tension_manager", "controller", "allocator", "recorder")
    },
    "fault_relay": "cdpr_bringup.orchestration.fault_relay",
}
RELAY = {"in_topic": "tension_cmd_raw", "out_topic": "tension_cmd", "type": "cdpr_msgs/msg/CableTensions"}
SCENARIO_NODES = ("plant", "collision_detector", "tension_manager", "controller", "allocator")


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    """Invalid YAML files: scenario with a bad field, 7-anchor robot, collision/control configs."""
    d = tmp_path_factory.mktemp("bad_yaml")
    robot = yaml.safe_load(Path(bundled_config("craft.yaml")).read_text())
    robot["anchors"] = robot["anchors"][:7]
    (d / "robot7.yaml").write_text(yaml.safe_dump(robot))
    scenario = yaml.safe_load(scenario_path("free").read_text())
    scenario["robot"] = str(bundled_config("craft.yaml"))
    scenario["rates"] = {"plant_hz": 100.0, "control_hz": 30.0}  # not an integer divisor
    (d / "bad_rates.yaml").write_text(yaml.safe_dump(scenario))
    scenario7 = dict(scenario, rates={"plant_hz": 100.0, "control_hz": 50.0}, robot=str(d / "robot7.yaml"))
    (d / "scenario7.yaml").write_text(yaml.safe_dump(scenario7))
    (d / "collision_unknown.yaml").write_text("detector:\n  onset_threshold_typo: 1.0\n")
    (d / "collision_negative.yaml").write_text("manager:\n  ramp_time: -1.0\n")
    (d / "collision_broken.yaml").write_text("detector: [unclosed\n")
    control = yaml.safe_load(Path(bundled_control_config()).read_text())
    control["clf"]["q"] = -5.0
    (d / "control_bad.yaml").write_text(yaml.safe_dump(control))
    (d / "existing_bag").mkdir()
    return {p.stem: str(p) for p in d.iterdir()}


def run_cases(cases: list[tuple[str, dict, tuple[str, ...]]]) -> list[str]:
    """Start every case at once; returns failure descriptions (empty = all as expected)."""
    procs = [
        (
            node,
            params,
            needles,
            subprocess.Popen(
                node_command(NODES[node], params), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            ),
        )
        for node, params, needles in cases
    ]
    failures = []
    for node, params, needles, proc in procs:
        try:
            out, err = proc.communicate(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            state = describe_process(proc.pid)  # starved, stuck in a wait, or busy: before the kill
            proc.kill()
            out, err = proc.communicate()
            failures.append(
                f"{node} {params}: still running after {TIMEOUT:g} s (did not reject the parameter); "
                f"stderr: {err.strip()[-300:]}\n{state}"
            )
            continue
        text = out + err
        if STALLED in err:  # exit 2 all the same (bound_config_error_exit): surface the stall's stacks
            warnings.warn(f"{node} {params}: {err[err.index(STALLED) :]}", stacklevel=1)
        if proc.returncode != 2:
            failures.append(f"{node} {params}: exit {proc.returncode} (expected 2): {text.strip()[-300:]}")
        elif not all(n in err for n in needles):
            failures.append(f"{node} {params}: stderr does not name {needles}: {err.strip()[-300:]}")
    return failures


STALLED = "the exit after the config error did not finish"


def test_a_stalled_exit_after_a_config_error_still_exits_with_status_2_naming_the_stall():
    """A stall after the config error (here an atexit handler that busy-loops, as a stall in
    interpreter finalisation would) must not keep the process alive: it exits with status 2
    after printing the error and the stalled thread's stack (cdpr_common.node.bound_config_error_exit)."""
    helper = Path(__file__).parent / "helpers" / "stalling_exit.py"
    proc = subprocess.run([sys.executable, str(helper)], capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "parameter 'robot_description'" in proc.stderr
    assert STALLED in proc.stderr, proc.stderr[-2000:]
    assert "in spin_forever" in proc.stderr.split(STALLED, 1)[1], proc.stderr[-2000:]


def test_mode_and_missing_scenario_are_rejected_by_every_node(files):
    cases = [(node, {"mode": "fast"}, ("mode", "fast")) for node in NODES if node != "fault_relay"]
    cases += [(node, {"scenario": "/nonexistent.yaml"}, ("/nonexistent.yaml",)) for node in SCENARIO_NODES]
    cases += [(node, {"scenario": files["bad_rates"]}, ("rates.control_hz",)) for node in SCENARIO_NODES]
    cases += [(node, {"robot_description": files["robot7"]}, ("anchors",)) for node in SCENARIO_NODES]
    cases += [("plant", {"scenario": files["scenario7"]}, ("anchors",))]
    failures = run_cases(cases)
    assert not failures, "\n".join(failures)


def test_node_specific_fields_are_named(files):
    cases = [
        ("plant", {"substeps": 0}, ("substeps",)),
        ("plant", {"start_timeout": -1.0}, ("start_timeout",)),
        ("controller", {"controller": "foo"}, ("controller", "foo")),
        ("controller", {"config": files["control_bad"]}, ("config", "clf.q")),
        ("controller", {"max_state_age": 0.0}, ("max_state_age",)),
        ("allocator", {"config": "/nonexistent_control.yaml"}, ("config", "/nonexistent_control.yaml")),
        ("allocator", {"max_command_age": -0.1}, ("max_command_age",)),
        ("collision_detector", {"config_file": files["collision_unknown"]}, ("detector.onset_threshold_typo",)),
        ("collision_detector", {"config_file": files["collision_broken"]}, ("collision_broken.yaml",)),
        ("collision_detector", {"onset_samples": -3}, ("onset_samples",)),
        ("tension_manager", {"config_file": files["collision_negative"]}, ("ramp_time",)),
        ("tension_manager", {"feasibility_margin": "lots"}, ("feasibility_margin",)),
        ("recorder", {"output": files["existing_bag"]}, ("output",)),
        ("recorder", {"flush_period": -1.0}, ("flush_period",)),
        ("fault_relay", {**RELAY, "drop": 150.0}, ("drop",)),
        ("fault_relay", {**RELAY, "type": "cdpr_msgs/msg/NoSuchType"}, ("type", "NoSuchType")),
        ("fault_relay", {"in_topic": "tension_cmd_raw", "type": RELAY["type"]}, ("out_topic",)),
    ]
    failures = run_cases(cases)
    assert not failures, "\n".join(failures)


def test_undeclared_parameter_overrides_stop_every_node_naming_the_closest_declared_one(tmp_path):
    """Issue 17: `-p tension_typo:=3.0` must not run with the default silently."""
    cases = [
        (
            node,
            {"tension_typo": 3.0, **({"output": str(tmp_path / "bag")} if node == "recorder" else {})},
            ("tension_typo", "not a parameter"),
        )
        for node in NODES
        if node != "fault_relay"
    ]
    cases += [
        ("plant", {"max_tension_rat": 100.0}, ("max_tension_rat", "did you mean 'max_tension_rate'")),
        ("fault_relay", {**RELAY, "dorp": 1.0}, ("dorp", "did you mean 'drop'")),
    ]
    failures = run_cases(cases)
    assert not failures, "\n".join(failures)
    # the same through a params file (what `cdpr run` writes)
    params = tmp_path / "plant.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"scenario": "free", "watchdog_timout": 0.5}}}))
    res = subprocess.run(
        [*node_command(NODES["plant"]), "--params-file", str(params)], capture_output=True, text=True, timeout=TIMEOUT
    )
    assert res.returncode == 2 and "did you mean 'watchdog_timeout'" in res.stderr, res.stderr[-400:]
