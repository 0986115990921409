"""One node-spec table for `cdpr run` and the ROS 2 launch file (launch/stack.launch.py).

:func:`stack_nodes` gives, for the same :class:`~cdpr_bringup.orchestration.orchestrate.RunOptions`, the
nodes `cdpr run` starts (orchestrate.NODES, in its start order) with the package and executable
`ros2 run` finds them under and the params file each one gets (orchestrate.node_parameters,
written by the same function), so the launch file cannot drift from the orchestrator.
:func:`stack_processes` gives the processes of a run (`cdpr run --compose`): a node of its own, or
the node container (`ros2 run cdpr_common container`) with its command-line arguments.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cdpr_model.scenario import scenario_path

from .orchestrate import NODES, RunOptions, _params_file, node_parameters, process_command, run_processes

# module (orchestrate.NODES) -> (package, console-script name installed in lib/<package>)
EXECUTABLES: dict[str, tuple[str, str]] = {
    "cdpr_bringup.orchestration.recorder_node": ("cdpr_bringup", "recorder"),
    "cdpr_collision.detector_node": ("cdpr_collision", "collision_detector"),
    "cdpr_collision.manager_node": ("cdpr_collision", "tension_manager"),
    "cdpr_control.controller_node": ("cdpr_control", "controller"),
    "cdpr_control.allocator_node": ("cdpr_control", "allocator"),
    "cdpr_sim.plant_node": ("cdpr_sim", "plant"),
    "cdpr_collision.estimator_node": ("cdpr_collision", "state_estimator"),
}


@dataclass(frozen=True)
class NodeSpec:
    """One node of the stack: name, Python module, package/executable for ros2 run, parameters."""

    name: str
    module: str
    package: str
    executable: str
    parameters: dict[str, Any]
    params_file: Path | None = None


def stack_nodes(options: RunOptions, params_dir: Path | None = None) -> list[NodeSpec]:
    """Nodes of a run with ``options``; with ``params_dir`` their params files are written there
    (DIR/<node>.yaml, the format `cdpr run` writes to DIR/params/)."""
    scenario_file = str(scenario_path(options.scenario).resolve())
    params = node_parameters(options, scenario_file)
    if params_dir is not None:
        params_dir.mkdir(parents=True, exist_ok=True)
    specs = []
    for name, module in NODES:
        package, executable = EXECUTABLES[module]
        pfile = _params_file(params_dir / f"{name}.yaml", params[name]) if params_dir is not None else None
        specs.append(NodeSpec(name, module, package, executable, params[name], pfile))
    return specs


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the stack: a node of its own (arguments empty) or the node container
    (package cdpr_common, executable container, its --name/--node arguments); its nodes."""

    name: str
    package: str
    executable: str
    arguments: tuple[str, ...]
    nodes: tuple[NodeSpec, ...]


def stack_processes(options: RunOptions, params_dir: Path) -> list[ProcessSpec]:
    """Processes of a run with ``options`` (options.compose), in start order, their params files
    written to params_dir (as stack_nodes)."""
    scenario_file = str(scenario_path(options.scenario).resolve())
    params = node_parameters(options, scenario_file)
    params_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for process, members in run_processes(options, scenario_file):
        nodes = tuple(
            NodeSpec(
                name,
                module,
                *EXECUTABLES[module],
                params[name],
                _params_file(params_dir / f"{name}.yaml", params[name]),
            )
            for name, module in members
        )
        if len(members) == 1 and members[0][0] == process:
            out.append(ProcessSpec(process, nodes[0].package, nodes[0].executable, (), nodes))
        else:
            arguments = tuple(process_command(process, members, params_dir, options)[3:])
            out.append(ProcessSpec(process, "cdpr_common", "container", arguments, nodes))
    return out
