"""The processes of a run for the ROS 2 launch file (launch/stack.launch.py), from `cdpr run`'s tables.

:func:`stack_processes` gives, for the same :class:`~cdpr_bringup.orchestration.orchestrate.RunOptions`,
the processes `cdpr run` starts (orchestrate.run_processes, in its start order; `--compose`): a node
of its own, with the package and executable `ros2 run` finds it under (orchestrate.STACK_NODES), or
the node container (`ros2 run cdpr_common container`) with its command-line arguments; and the
params file each node gets (orchestrate.node_parameters, written by the same function), so the
launch file cannot drift from the orchestrator.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cdpr_model.scenario import scenario_path

from .orchestrate import STACK_NODES, RunOptions, _params_file, node_parameters, process_command, run_processes


@dataclass(frozen=True)
class NodeSpec:
    """One node of the stack: name, Python module, package/executable for ros2 run, parameters."""

    name: str
    module: str
    package: str
    executable: str
    parameters: dict[str, Any]
    params_file: Path | None = None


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
    written to params_dir (DIR/<node>.yaml, the format `cdpr run` writes to DIR/params/)."""
    scenario_file = str(scenario_path(options.scenario).resolve())
    params = node_parameters(options, scenario_file)
    params_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for process, members in run_processes(options, scenario_file):
        nodes = tuple(
            NodeSpec(
                name,
                module,
                STACK_NODES[name].package,
                STACK_NODES[name].executable,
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
