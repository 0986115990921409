"""The shared structure: message constants equal the cdpr_msgs definitions, the controller and
obstacle-shape registries, the time base and the typed state accessors."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from cdpr_common import topics
from cdpr_control.controllers import (
    CONTROLLER_NAMES,
    CONTROLLERS,
    ControlConfigError,
    load_control_config,
    make_controller,
)
from cdpr_model import types
from cdpr_model.description import DescriptionError
from cdpr_model.kinematics import straight_cables, straight_wrench_matrix
from cdpr_model.scenario import OBSTACLE_SHAPES, load_scenario, scenario_path
from cdpr_model.timebase import NS_PER_S, ns_to_seconds, seconds_to_ns

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros2_ws" / "src"
MSG_DIR = SRC / "cdpr_msgs" / "msg"
# imported module -> rosdep key (ROS packages: their own name); pip-only modules have no key (None) and
# must be pinned in requirements/runtime.txt under the distribution named here
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "rosbags": "python3-rosbags-pip",
    "mcap": "mcap-ros2-support",  # rosdep has no key for mcap itself; mcap-ros2-support (pip) depends on it
}
PIP_ONLY = {"foxglove": "foxglove-sdk", "distributed": "dask", "pyarrow": "pyarrow"}


def msg_constants(name: str) -> dict[str, int]:
    """uint8 NAME=value lines of a .msg file, read as text (independent of the Python module)."""
    return {k: int(v) for k, v in re.findall(r"^uint8 (\w+)=(\d+)", (MSG_DIR / f"{name}.msg").read_text(), re.M)}


def test_message_constants_equal_the_msg_definitions():
    """The collision kinds (KIND_ prefix in cdpr_common.topics) and bound phases the nodes use are
    defined in the .msg files with the same values; every ControllerStatus constant is in topics."""
    expected = {
        "CollisionEvent": {k: getattr(topics, f"KIND_{k}") for k in ("NONE", "CABLE", "PLATFORM", "PAYLOAD")},
        "TensionBounds": {k: getattr(topics, k) for k in ("NOMINAL", "REDUCING", "REDUCED", "RESTORING")},
    }
    for msg, used in expected.items():
        defined = msg_constants(msg)
        assert {k: defined.get(k) for k in used} == used, msg
    status = msg_constants("ControllerStatus")
    assert set(status) >= {"QP_SOLVED", "QP_STALE_INPUT"}  # the .msg file was read (an empty {} matches anything)
    assert {k: getattr(topics, k) for k in status} == status


def test_topic_names_resolve_in_the_namespace():
    assert topics.absolute(topics.STATE) == "/cdpr/state"
    assert topics.absolute(topics.SIM_WRAP) == "/cdpr/sim/wrap"
    assert topics.absolute(topics.CLOCK) == "/clock"
    assert set(topics.MESSAGE_TYPES) >= {topics.STATE, topics.TENSION_CMD, topics.COLLISION}


def test_contract_message_types_are_the_design_tables():
    """Every fixed type of topics.MESSAGE_TYPES is the type docs/design.md §3 gives the topic (the
    Foxglove bridge advertises those channels before any publisher exists, so a wrong one would
    never carry a message); the topics left to run time are the estimated-pose ones only."""
    table = {}
    for line in (REPO / "docs" / "design.md").read_text().splitlines():
        cells = [c.strip() for c in line.split("|")[1:3]] if line.startswith("| `") else []
        if cells:
            table[cells[0].strip("`")] = cells[1].split(",")[0].split(":")[0].split(" ")[0]
    fixed = {name: t for name, t in topics.MESSAGE_TYPES.items() if t is not None}
    assert {topics.MARKERS, topics.DIAGNOSTICS, topics.STATE, topics.CLOCK} <= set(fixed)
    for name, msgtype in fixed.items():
        assert msgtype.replace("/msg/", "/") == table[name], (name, msgtype, table.get(name))
    runtime = {name for name, t in topics.MESSAGE_TYPES.items() if t is None}
    assert runtime == {topics.SIM_STATE, topics.TRACKER_POSE, topics.STATE_ESTIMATE}


def test_the_recorder_subscribes_markers_and_diagnostics_when_they_are_published():
    """The recorder keeps subscribing topics.SUBSCRIBED_WHEN_PUBLISHED on discovery with their
    publishers' QoS (a transient-local subscription made at start-up would not match /diagnostics'
    volatile publishers), every other fixed type at start-up."""
    from cdpr_bringup.orchestration.recorder_node import CONTRACT_TOPICS

    assert {topics.MARKERS, topics.DIAGNOSTICS} == topics.SUBSCRIBED_WHEN_PUBLISHED
    assert set(CONTRACT_TOPICS) == set(topics.MESSAGE_TYPES)
    for name, msgtype in topics.MESSAGE_TYPES.items():
        expected = None if name in topics.SUBSCRIBED_WHEN_PUBLISHED else msgtype
        assert CONTRACT_TOPICS[name] == expected, name


def test_time_base_is_integer_and_exact():
    assert isinstance(NS_PER_S, int) and NS_PER_S == 10**9
    assert seconds_to_ns(0.01) == 10_000_000 and all(seconds_to_ns(k * 0.01) == k * 10_000_000 for k in range(2000))
    assert ns_to_seconds(912 * 10_000_000) == 9.12


def test_every_registered_controller_is_built_under_its_name():
    """The registry holds the paper's three controllers and the design's additions (docs/design.md
    §6, §16 item 6), the default first; each is built under its name."""
    robot = load_scenario("free").robot
    config = load_control_config(None)
    documented = ("res_iss_clf_qp", "clf_qp", "pid", "pid_matched", "clf_qp_matched", "res_iss_clf_qp_do")
    assert set(CONTROLLERS) == set(documented) and CONTROLLER_NAMES[0] == "res_iss_clf_qp"
    for name in CONTROLLER_NAMES:
        assert make_controller(name, robot, config).name == name
    with pytest.raises(ControlConfigError, match="must be one of res_iss_clf_qp"):
        make_controller("lqr", robot, config)


def test_obstacle_shape_is_looked_up_in_the_registry(tmp_path):
    assert load_scenario("reference").obstacle.shape == "cylinder" and "cylinder" in OBSTACLE_SHAPES
    data = yaml.safe_load(scenario_path("reference").read_text())
    data["obstacle"]["shape"] = "sphere"
    path = tmp_path / "sphere.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(DescriptionError, match=r"obstacle\.shape"):
        load_scenario(path)


def test_state_accessors_and_straight_geometry_match_the_kinematics():
    robot = load_scenario("reference").robot
    x = np.arange(12, dtype=float) * 0.1
    x[0:3] = (1.2, 1.7, 1.1)
    assert np.shares_memory(types.position(x), x)
    np.testing.assert_array_equal(np.concatenate((types.pose(x), types.twist(x))), x)
    np.testing.assert_array_equal(types.make_state(x[0:3], x[3:6], x[6:9], x[9:12]), x)
    geometry = types.straight_geometry(robot, x)
    expected = straight_wrench_matrix(robot.exit_points, robot.anchors, x[0:3], x[3:6])
    np.testing.assert_array_equal(geometry.wrench_matrix, expected)
    lengths, _ = straight_cables(robot.exit_points, x[0:3] + robot.anchors @ geometry.rotation.T)
    np.testing.assert_array_equal(geometry.lengths, lengths)
    # the lengths are the distances |A_i - (p + R b_i)| computed independently
    anchors = x[0:3] + (geometry.rotation @ robot.anchors.T).T
    np.testing.assert_allclose(geometry.lengths, np.linalg.norm(robot.exit_points - anchors, axis=1), rtol=1e-14)
    with pytest.raises(ValueError, match="lower <= upper"):
        types.StampedBounds(0, np.ones(2), np.zeros(2))


def imported_modules(package: str) -> dict[str, str]:
    """Top-level modules the package's code imports (stdlib and the package itself left out) ->
    one file importing it (parsed, not run; imports inside functions included)."""
    found: dict[str, str] = {}
    files = [*(SRC / package / package).rglob("*.py"), *(SRC / package / "launch").glob("*.py")]
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != package:
                    found.setdefault(top, str(path.relative_to(SRC)))
    return found


@pytest.mark.parametrize("package", sorted(p.name for p in SRC.iterdir() if (p / "setup.py").is_file()))
def test_package_xml_declares_every_import(package):
    """Every third-party module a package imports is an <exec_depend>/<depend> rosdep key of its
    package.xml (ROS packages under their own name), or a pip-only module pinned in
    requirements/runtime.txt."""
    xml = (SRC / package / "package.xml").read_text()
    declared = set(re.findall(r"<(?:exec_depend|depend)>([^<]+)</", xml))
    runtime = (REPO / "requirements" / "runtime.txt").read_text()
    imported = imported_modules(package)
    assert "numpy" in imported  # the scan found the imports
    missing = {
        module: where
        for module, where in imported.items()
        if module not in PIP_ONLY and ROSDEP_KEYS.get(module, module) not in declared
    }
    assert not missing, f"{package}/package.xml lacks the rosdep keys of {missing}"
    if package == "cdpr_bringup":  # where the pip-only modules are used: the check below runs
        assert set(imported) >= set(PIP_ONLY), set(PIP_ONLY) - set(imported)
    for module in set(imported) & set(PIP_ONLY):
        assert re.search(rf"^{re.escape(PIP_ONLY[module])}(\[[^]]*\])?==", runtime, re.M), module
