"""``cdpr move``, ``cdpr node list``, ``cdpr param list|get|set``: the ROS verbs
a user reaches for, without ros2cli.

- ``cdpr move X Y Z [--roll R] [--pitch P] [--yaw Y] [--duration S] [--namespace /cdpr]``: sends a
  cdpr_msgs/action/MoveTo goal to ``<ns>/move_to`` (served by a realtime controller), prints the
  feedback and the result; exit 0 when the target is reached, 1 when rejected/aborted/cancelled
  (Ctrl-C cancels the goal).
- ``cdpr estop on|off`` is in cdpr_bringup.tools.estop (the release needs the operator token).
- ``cdpr node list``: fully qualified names of the nodes in the graph, once discovery has settled
  (unchanged for 1 s, every discovered endpoint's node known; at least --spin-time, at most --timeout).
- ``cdpr param list|get|set NODE [NAME] [VALUE]``: rcl_interfaces parameter services of NODE
  (fully qualified, e.g. /cdpr/controller); VALUE is parsed as YAML. A refused set prints the
  node's reason and exits 1.
Relative names and ``--ros-args`` work as in topic_tools.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import yaml

from .topic_tools import DISCOVERY_TIMEOUT, cli_node, spin_until

SERVICE_TIMEOUT = 10.0


def _join(namespace: str, name: str) -> str:
    return namespace.rstrip("/") + "/" + name


def _wait_future(node: Any, future: Any, timeout: float | None) -> bool:
    spin_until(node, future.done, timeout)
    return future.done()


# ---- move ------------------------------------------------------------------------------------
def _cmd_move(args: argparse.Namespace) -> int:
    from rclpy.action import ActionClient

    from cdpr_msgs.action import MoveTo

    goal = MoveTo.Goal(duration=float(args.duration))
    goal.position.x, goal.position.y, goal.position.z = (float(v) for v in (args.x, args.y, args.z))
    goal.euler_zyx.x, goal.euler_zyx.y, goal.euler_zyx.z = (math.radians(v) for v in (args.roll, args.pitch, args.yaw))
    with cli_node("move", args.ros_args) as node:
        client = ActionClient(node, MoveTo, _join(args.namespace, "move_to"))
        deadline = time.monotonic() + args.timeout
        while not client.server_is_ready() and time.monotonic() < deadline:
            node.executor.spin_once(timeout_sec=0.05)
        if not client.server_is_ready():
            server = _join(args.namespace, "move_to")
            print(f"cdpr move: no MoveTo server at {server} (a realtime controller serves it)", file=sys.stderr)
            return 2

        def on_feedback(msg: Any) -> None:
            f = msg.feedback
            print(
                f"progress {100 * f.progress:5.1f} %  position error {1000 * f.position_error:7.2f} mm  "
                f"orientation error {math.degrees(f.orientation_error):6.2f} deg",
                flush=True,
            )

        sent = client.send_goal_async(goal, feedback_callback=on_feedback if not args.quiet else None)
        if not _wait_future(node, sent, SERVICE_TIMEOUT):
            print("cdpr move: the server did not answer the goal", file=sys.stderr)
            return 1
        handle = sent.result()
        if not handle.accepted:
            print(
                "cdpr move: goal rejected (the controller's log and /diagnostics goal.last_rejection give the reason)",
                file=sys.stderr,
            )
            return 1
        result = handle.get_result_async()
        try:
            _wait_future(node, result, None)
        except KeyboardInterrupt:
            cancel = handle.cancel_goal_async()
            _wait_future(node, cancel, SERVICE_TIMEOUT)
            _wait_future(node, result, SERVICE_TIMEOUT)
        if not result.done():
            return 1
        res = result.result().result
        print(
            f"{'reached' if res.reached else 'not reached'}: {res.message}; final position error "
            f"{1000 * res.final_error:.2f} mm"
        )
        return 0 if res.reached else 1


# ---- services ----------------------------------------------------------------------------------
def call_service(node: Any, srv_type: Any, name: str, request: Any, timeout: float = SERVICE_TIMEOUT) -> Any:
    """Call a service and return its response; RuntimeError naming it when absent or silent."""
    client = node.create_client(srv_type, name)
    if not client.wait_for_service(timeout_sec=timeout):
        raise RuntimeError(f"service {name} is not available")
    future = client.call_async(request)
    if not _wait_future(node, future, timeout):
        raise RuntimeError(f"service {name} did not answer within {timeout:g} s")
    return future.result()


# ---- node list -------------------------------------------------------------------------------
def graph_nodes(node: Any) -> list[str]:
    """Fully qualified names of the other nodes of the graph (hidden CLI nodes left out)."""
    names = []
    for name, namespace in node.get_node_names_and_namespaces():
        if name.startswith("_"):
            continue
        names.append(namespace.rstrip("/") + "/" + name)
    return sorted(set(names))


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw_dds_common: an endpoint whose participant's node info has not arrived
SETTLE_S = 1.0  # the listing must stay the same this long [s]


def endpoints_of_unknown_nodes(node: Any) -> list[str]:
    """Topics with a publisher or subscription whose node is not known yet: DDS discovery has
    found the endpoint, but not its participant's ParticipantEntitiesInfo (ros_discovery_info,
    the only source of node names), so a node of that participant would be missing from the list."""
    late = []
    for topic, _types in node.get_topic_names_and_types():
        infos = [*node.get_publishers_info_by_topic(topic), *node.get_subscriptions_info_by_topic(topic)]
        if any(info.node_name == UNKNOWN_NODE for info in infos):
            late.append(topic)
    return late


def discover_nodes(node: Any, spin_time: float, timeout: float) -> tuple[list[str], list[str]]:
    """(node names, topics of endpoints of unknown nodes) once the graph is complete: after at
    least ``spin_time`` of discovery, the listing has not changed for SETTLE_S and every
    discovered endpoint belongs to a known node; at most ``timeout`` [s] in all (then the last
    listing, and the topics whose nodes are still unknown). A fresh participant learns the nodes of
    another one only after SPDP, SEDP and the transient-local ros_discovery_info sample (one
    heartbeat period, 3 s, when the first is missed), so a fixed short spin can miss a node."""
    from .topic_tools import spin_once

    start = time.monotonic()
    names = graph_nodes(node)
    changed = start
    while True:
        spin_once(node, 0.05)
        now = time.monotonic()
        current = graph_nodes(node)
        if current != names:
            names, changed = current, now
        if now - start >= spin_time and now - changed >= SETTLE_S:
            late = endpoints_of_unknown_nodes(node)
            if not late or now - start >= timeout:
                return names, late
        elif now - start >= timeout:
            return names, endpoints_of_unknown_nodes(node)


def _cmd_node_list(args: argparse.Namespace) -> int:
    import os

    from cdpr_common.isolation import wide_localhost_environment

    # before the participant exists: Fast DDS reads its profile when the first one is created
    os.environ.update(wide_localhost_environment(dict(os.environ)))
    with cli_node("node_list", args.ros_args) as node:
        timeout = max(args.timeout, args.spin_time)
        names, late = discover_nodes(node, args.spin_time, timeout)
        for name in names:
            print(name)
        if late:
            print(
                f"cdpr node list: after {timeout:g} s, endpoints of nodes not yet known on {', '.join(late[:5])}"
                f"{' ...' if len(late) > 5 else ''} (their participants' node info has not arrived)",
                file=sys.stderr,
            )
    return 0


# ---- param -----------------------------------------------------------------------------------
def parameter_value_to_python(value: Any) -> Any:
    """rcl_interfaces/ParameterValue -> Python value (None when not set)."""
    from rclpy.parameter import parameter_value_to_python as convert

    return convert(value)


def _like(current: Any, value: Any) -> Any:
    """Integers given for a float (or float-array) parameter become floats, as `ros2 param set`
    users expect ('2' for a double parameter)."""
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (
        isinstance(current, (list, tuple))
        and current
        and all(isinstance(c, float) for c in current)
        and isinstance(value, list)
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        return [float(v) for v in value]
    return value


def _cmd_param(args: argparse.Namespace) -> int:
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
    from rclpy.parameter import Parameter

    with cli_node("param", args.ros_args) as node:
        target = args.node
        try:
            if args.action == "list":
                response = call_service(
                    node, ListParameters, f"{target}/list_parameters", ListParameters.Request(), args.timeout
                )
                names = sorted(response.result.names)
                descriptions = call_service(
                    node,
                    DescribeParameters,
                    f"{target}/describe_parameters",
                    DescribeParameters.Request(names=names),
                    args.timeout,
                ).descriptors
                for name, d in zip(names, descriptions):
                    print(f"  {name}{'' if d.read_only else '  (dynamic)'}")
                return 0
            if not args.name:
                print(f"cdpr param {args.action}: NAME is required", file=sys.stderr)
                return 2
            if args.action == "get":
                response = call_service(
                    node,
                    GetParameters,
                    f"{target}/get_parameters",
                    GetParameters.Request(names=[args.name]),
                    args.timeout,
                )
                value = parameter_value_to_python(response.values[0]) if response.values else None
                if value is None:
                    print(f"cdpr param get: {target} has no parameter '{args.name}'", file=sys.stderr)
                    return 1
                print(yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip())
                return 0
            if args.value is None:
                print("cdpr param set: VALUE is required", file=sys.stderr)
                return 2
            value = yaml.safe_load(args.value)
            current = call_service(
                node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=[args.name]), args.timeout
            ).values
            value = _like(parameter_value_to_python(current[0]) if current else None, value)
            request = SetParameters.Request(parameters=[Parameter(args.name, value=value).to_parameter_msg()])
            result = call_service(node, SetParameters, f"{target}/set_parameters", request, args.timeout).results[0]
        except RuntimeError as exc:
            print(f"cdpr param: {exc} (is the node name fully qualified, e.g. /cdpr/controller?)", file=sys.stderr)
            return 2
    if result.successful:
        print(f"set {args.name} = {value!r}")
        return 0
    print(f"cdpr param set: refused: {result.reason}", file=sys.stderr)
    return 1


def add_ros_verb_parsers(sub: Any) -> None:
    """Add move, estop, node and param to the `cdpr` sub-command parser."""
    move = sub.add_parser("move", help="send a MoveTo goal to the realtime controller")
    for axis in ("x", "y", "z"):
        move.add_argument(axis, type=float, help=f"target {axis} [m] (world frame)")
    move.add_argument("--roll", type=float, default=0.0, help="target roll [deg] (default 0)")
    move.add_argument("--pitch", type=float, default=0.0, help="target pitch [deg] (default 0)")
    move.add_argument("--yaw", type=float, default=0.0, help="target yaw [deg] (default 0)")
    move.add_argument("--duration", type=float, default=3.0, help="segment duration [s] (default 3)")
    move.add_argument("--namespace", default="/cdpr", help="namespace of the controller (default /cdpr)")
    move.add_argument("--timeout", type=float, default=DISCOVERY_TIMEOUT * 2, help="wait for the server [s]")
    move.add_argument("--quiet", action="store_true", help="no feedback lines")
    move.set_defaults(func=_cmd_move)

    node = sub.add_parser("node", help="nodes of the graph")
    node_sub = node.add_subparsers(dest="node_verb", required=True)
    node_list = node_sub.add_parser("list", help="fully qualified node names")
    node_list.add_argument(
        "--spin-time", type=float, default=2.0, help="least discovery time [s] (default 2); then until stable"
    )
    node_list.add_argument(
        "--timeout",
        type=float,
        default=DISCOVERY_TIMEOUT * 3,
        help="most discovery time [s] (default 15): the list is printed once it is unchanged for 1 s and every "
        "discovered endpoint's node is known",
    )
    node_list.set_defaults(func=_cmd_node_list)

    param = sub.add_parser("param", help="list, get or set a node's parameters")
    param.add_argument("action", choices=["list", "get", "set"])
    param.add_argument("node", help="fully qualified node name, e.g. /cdpr/controller")
    param.add_argument("name", nargs="?", help="parameter name (get, set)")
    param.add_argument("value", nargs="?", help="new value, YAML (set)")
    param.add_argument("--timeout", type=float, default=SERVICE_TIMEOUT, help="wait for the node's services [s]")
    param.set_defaults(func=_cmd_param)
