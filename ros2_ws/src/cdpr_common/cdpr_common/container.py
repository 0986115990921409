"""Node container: several of the stack's nodes in one process, spun by one executor (like a
ROS 2 component container; rclpy has no component loader, so the nodes are named by their class).

    python -m cdpr_common.container --name control \\
        --node collision_detector cdpr_collision.detector_node:CollisionDetectorNode params/collision_detector.yaml \\
        --node controller cdpr_control.controller_node:ControllerNode params/controller.yaml \\
        --ros-args -r __ns:=/robot1

(or `ros2 run cdpr_common container ...`). Every node is its own rclpy Node, with its own name,
namespace, parameters (its params files, as `--ros-args --params-file` of that node only) and
remappings; the ROS arguments after the container's `--ros-args` are global: they apply to every
node, as they would to each node process of `cdpr run`. The nodes share one context (one DDS
participant) and one executor (cdpr_common.node.make_executor), so a message between two of them
is a delivery inside the process, and their callbacks run one after the other in one thread.

Start-up, shutdown and exit status are those of cdpr_common.node.run_nodes: a bad parameter (or
an unknown plugin) in any node stops the container with exit status 2, the message naming the
node and the field; SIGINT/SIGTERM stop every node cleanly (final /diagnostics, close()); the
container exits when one of its nodes finishes (the plant at the end of its run), with its status.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .node import EXIT_CONFIG_ERROR, ConfigError, run_nodes


@dataclass(frozen=True)
class Component:
    """One node of a container: label (its node name, for messages), plugin "module:Class" and
    its params files."""

    name: str
    plugin: str
    params_files: tuple[str, ...] = ()

    def arguments(self) -> list[str]:
        """The container's command-line words for this node (``--node NAME PLUGIN FILES...``)."""
        return ["--node", self.name, self.plugin, *self.params_files]

    def node_class(self) -> type:
        """The node class named by the plugin; ConfigError naming the node when it cannot be imported."""
        module_name, _, class_name = self.plugin.partition(":")
        if not module_name or not class_name:
            raise ConfigError(f"node '{self.name}': plugin must be 'package.module:Class', got '{self.plugin}'")
        try:
            return getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError) as exc:
            raise ConfigError(f"node '{self.name}': cannot load plugin '{self.plugin}': {exc}") from None

    def factory(self) -> Callable[[], object]:
        """Builds the node with its own params files (node-local arguments; the global ones apply too)."""
        node_class = self.node_class()
        cli_args = ["--ros-args", *(w for f in self.params_files for w in ("--params-file", f))]
        return lambda: node_class(cli_args=cli_args)


def parse_components(argv: Sequence[str]) -> tuple[str, list[Component]]:
    """(container name, components) from the command line without its ROS arguments."""
    parser = argparse.ArgumentParser(prog="container", description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="container", help="name of the container (in messages)")
    parser.add_argument(
        "--node",
        nargs="+",
        action="append",
        required=True,
        metavar="NAME PLUGIN [PARAMS_FILE ...]",
        help="a node: its name, its class as package.module:Class, its params files (repeat per node)",
    )
    args = parser.parse_args(list(argv))
    components = []
    for words in args.node:
        if len(words) < 2:
            parser.error(f"--node {' '.join(words)}: needs NAME PLUGIN [PARAMS_FILE ...]")
        components.append(Component(words[0], words[1], tuple(words[2:])))
    names = [c.name for c in components]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        parser.error(f"--node: node '{duplicates[0]}' given twice")
    return args.name, components


def main(args: Sequence[str] | None = None) -> None:
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    name, components = parse_components(remove_ros_args(argv)[1:])
    try:
        factories = [(c.name, c.factory()) for c in components]
    except ConfigError as exc:
        print(f"[ERROR] container '{name}': {exc}", file=sys.stderr, flush=True)
        sys.exit(EXIT_CONFIG_ERROR)
    sys.exit(run_nodes(factories, argv))


if __name__ == "__main__":
    main()
