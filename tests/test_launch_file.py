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

from cdpr_bringup.orchestration.orchestrate import NODES, RunOptions, node_parameters
from cdpr_model.scenario import scenario_path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "ros2_ws" / "src"
INSTALL = REPO / "ros2_ws" / "install"
LAUNCH_FILE = SRC / "cdpr_bringup" / "launch" / "stack.launch.py"


def console_scripts(package: str) -> list[str]:
    """Names of the console_scripts entry points in the package's setup.py (parsed, not run)."""
    tree = ast.parse((SRC / package / "setup.py").read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and " = " in node.value and ":" in node.value:
            names.append(node.value.split(" = ")[0].strip())
    return names


@pytest.mark.parametrize("package", ["cdpr_bringup", "cdpr_collision", "cdpr_control", "cdpr_sim"])
def test_executables_are_where_ros2_run_looks(package):
    names = [n for n in console_scripts(package) if n != "cdpr"]  # the CLI stays on PATH (bin/)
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


def test_launch_file_starts_the_orchestrators_nodes_with_its_params(tmp_path, monkeypatch):
    for name, module in _stub_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("stack_launch", LAUNCH_FILE)
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)
    description = launch.generate_launch_description()
    declared = {
        a.args[0]: a.kwargs["default_value"] for a in description if type(a).__name__ == "DeclareLaunchArgument"
    }
    assert declared.keys() == {"scenario", "controller", "management", "out", "compose"}
    assert declared["compose"] == "none"  # a process per node unless asked
    opaque = next(a for a in description if type(a).__name__ == "OpaqueFunction")
    out = tmp_path / "launch_run"
    context = {**declared, "scenario": "withdraw", "controller": "pid", "management": "off", "out": str(out)}
    actions = opaque.kwargs["function"](context)
    nodes = [a for a in actions if type(a).__name__ == "Node"]

    # The orchestrator's node set, in its start order, each with the executable of its module.
    assert [n.kwargs["name"] for n in nodes] == [name for name, _ in NODES]
    for n, (_name, module) in zip(nodes, NODES):
        package = module.split(".")[0]
        assert n.kwargs["package"] == package
        assert n.kwargs["executable"] in console_scripts(package)
        entry = next(
            s
            for s in ast.walk(ast.parse((SRC / package / "setup.py").read_text()))
            if isinstance(s, ast.Constant)
            and isinstance(s.value, str)
            and s.value.startswith(n.kwargs["executable"] + " = ")
        )
        assert entry.value.split(" = ")[1] == f"{module}:main"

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
    for name, module in _stub_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("stack_launch", LAUNCH_FILE)
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)
    description = launch.generate_launch_description()
    opaque = next(a for a in description if type(a).__name__ == "OpaqueFunction")
    out = tmp_path / "composed"
    context = {**launch.ARGUMENTS, "out": str(out), "compose": "control_plant"}
    actions = opaque.kwargs["function"](context)
    nodes = [a for a in actions if type(a).__name__ == "Node"]
    assert [n.kwargs.get("name") for n in nodes] == ["recorder", None]
    container = nodes[1]
    assert (container.kwargs["package"], container.kwargs["executable"]) == ("cdpr_common", "container")
    args = container.kwargs["arguments"]
    composed = ["collision_detector", "tension_manager", "controller", "allocator", "plant"]
    assert [args[i + 1] for i, a in enumerate(args) if a == "--node"] == composed
    for name in composed:
        assert str(out / "params" / f"{name}.yaml") in args and (out / "params" / f"{name}.yaml").is_file()
    handlers = [a for a in actions if type(a).__name__ == "RegisterEventHandler"]
    assert len(handlers) == 1 and handlers[0].args[0].kwargs["target_action"] is container
