"""Issue 15: ros2 conventions without a system ROS. Every console script of every package is
installed where `ros2 run` looks (install/<pkg>/lib/<pkg>/), and cdpr_bringup/launch/
stack.launch.py starts the nodes of `cdpr run --mode realtime` with the same params files.

`launch`/`launch_ros` are not on PyPI: the launch file is executed with minimal stand-ins for the
launch classes it uses, injected into sys.modules for this test only (they record their
arguments; nothing of the stack is stubbed)."""

from __future__ import annotations

import ast
import importlib.util
import os
import sys
import types
from pathlib import Path

import pytest
import yaml

from cdpr_bringup.orchestration.orchestrate import NODES, STACK_NODES, RunOptions, node_parameters
from cdpr_model.scenario import scenario_path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros2_ws" / "src"
INSTALL = REPO / "ros2_ws" / "install"
LAUNCH_FILE = SRC / "cdpr_bringup" / "launch" / "stack.launch.py"


def entry_points(package: str) -> dict[str, str]:
    """console_scripts entry points of the package's setup.py (parsed, not run): name -> "module:function"."""
    tree = ast.parse((SRC / package / "setup.py").read_text())
    points = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and " = " in node.value and ":" in node.value:
            name, target = node.value.split(" = ")
            points[name.strip()] = target.strip()
    return points


@pytest.mark.parametrize("package", ["cdpr_bringup", "cdpr_collision", "cdpr_control", "cdpr_sim"])
def test_executables_are_where_ros2_run_looks(package):
    names = [n for n in entry_points(package) if n != "cdpr"]  # the CLI stays on PATH (bin/)
    assert names, f"{package} declares no executables"
    for name in names:
        path = INSTALL / package / "lib" / package / name
        assert path.exists() and os.access(path, os.X_OK), f"ros2 run {package} {name}: {path} missing"


class _Recorder:
    """Stand-in for a launch class: keeps its positional and keyword arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


def _stub_modules() -> dict[str, types.ModuleType]:
    mods = {
        name: types.ModuleType(name)
        for name in (
            "launch",
            "launch.actions",
            "launch.event_handlers",
            "launch.events",
            "launch.substitutions",
            "launch_ros",
            "launch_ros.actions",
        )
    }
    mods["launch"].LaunchDescription = lambda actions: list(actions)
    for cls in ("DeclareLaunchArgument", "EmitEvent", "OpaqueFunction", "RegisterEventHandler"):
        setattr(mods["launch.actions"], cls, type(cls, (_Recorder,), {}))
    mods["launch.event_handlers"].OnProcessExit = type("OnProcessExit", (_Recorder,), {})
    mods["launch.events"].Shutdown = type("Shutdown", (_Recorder,), {})
    mods["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    mods["launch_ros.actions"].Node = type("Node", (_Recorder,), {})
    return mods


def test_the_node_table_names_each_nodes_entry_point_and_class():
    """orchestrate.STACK_NODES, the one node table: each executable is its package's entry point
    `executable = module:main`, and the module defines the node class the container loads."""
    assert {name for name, _ in NODES} < set(STACK_NODES)
    for name, entry in STACK_NODES.items():
        assert entry_points(entry.package).get(entry.executable) == f"{entry.module}:main", name
        node_class = getattr(importlib.import_module(entry.module), entry.node_class)
        assert isinstance(node_class, type) and node_class.__module__ == entry.module, name


def launch_actions(monkeypatch, **arguments: str) -> tuple[dict[str, str], list, list]:
    """Runs stack.launch.py with the launch stand-ins: (declared arguments and their defaults, the
    actions of its OpaqueFunction for the defaults overridden by `arguments`, the Node actions)."""
    for name, module in _stub_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("stack_launch", LAUNCH_FILE)
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)
    description = launch.generate_launch_description()
    declared = {
        a.args[0]: a.kwargs["default_value"] for a in description if type(a).__name__ == "DeclareLaunchArgument"
    }
    opaque = next(a for a in description if type(a).__name__ == "OpaqueFunction")
    actions = opaque.kwargs["function"]({**declared, **arguments})
    return declared, actions, [a for a in actions if type(a).__name__ == "Node"]


def test_launch_file_starts_the_orchestrators_nodes_with_its_params(tmp_path, monkeypatch):
    out = tmp_path / "launch_run"
    declared, actions, nodes = launch_actions(
        monkeypatch, scenario="withdraw", controller="pid", management="off", out=str(out)
    )
    assert declared.keys() == {"scenario", "controller", "management", "out", "compose"}
    assert declared["compose"] == "none"  # a process per node unless asked

    # The orchestrator's node set, in its start order, each with the executable of its module.
    assert [n.kwargs["name"] for n in nodes] == [name for name, _ in NODES]
    for n, (_name, module) in zip(nodes, NODES):
        package = module.split(".")[0]
        assert n.kwargs["package"] == package
        assert entry_points(package)[n.kwargs["executable"]] == f"{module}:main"

    # The same parameters as `cdpr run withdraw --controller pid --management off --mode realtime --out OUT`.
    options = RunOptions(scenario="withdraw", controller="pid", management=False, mode="realtime", out=out)
    expected = node_parameters(options, str(scenario_path("withdraw").resolve()))
    for n in nodes:
        (pfile,) = n.kwargs["parameters"]
        written = yaml.safe_load(Path(pfile).read_text())
        assert written == {"/**": {"ros__parameters": expected[n.kwargs["name"]]}}
        assert written["/**"]["ros__parameters"]["mode"] == "realtime"
    assert expected["controller"]["controller"] == "pid" and expected["tension_manager"]["management"] is False
    # The plant's exit ends the launch, as the plant's end ends `cdpr run`.
    handlers = [a for a in actions if type(a).__name__ == "RegisterEventHandler"]
    assert len(handlers) == 1 and handlers[0].args[0].kwargs["target_action"] is nodes[-1]


def test_the_launch_file_composes_as_cdpr_run_compose(tmp_path, monkeypatch):
    """compose:=control_plant: one `cdpr_common container` process with the orchestrator's
    container command line (its nodes, their params files) and no node name (a name would rename
    every node in it); the recorder its own node; the container's exit (it holds the plant) ends
    the launch."""
    out = tmp_path / "composed"
    _, actions, nodes = launch_actions(monkeypatch, out=str(out), compose="control_plant")
    assert [n.kwargs.get("name") for n in nodes] == ["recorder", None]
    container = nodes[1]
    assert (container.kwargs["package"], container.kwargs["executable"]) == ("cdpr_common", "container")
    args = container.kwargs["arguments"]
    composed = ["collision_detector", "tension_manager", "controller", "allocator", "plant"]
    assert [args[i + 1] for i, a in enumerate(args) if a == "--node"] == composed
    assert [args[i + 2] for i, a in enumerate(args) if a == "--node"] == [STACK_NODES[n].plugin for n in composed]
    for name in composed:
        assert str(out / "params" / f"{name}.yaml") in args and (out / "params" / f"{name}.yaml").is_file()
    handlers = [a for a in actions if type(a).__name__ == "RegisterEventHandler"]
    assert len(handlers) == 1 and handlers[0].args[0].kwargs["target_action"] is container
