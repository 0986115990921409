"""``cdpr topic list|info|echo|hz``: the ros2 topic verbs for a machine without ros2cli.

Topic names are taken as given; relative names resolve against the tool node's namespace, '/'
by default (``--ros-args -r __ns:=/cdpr`` makes ``state`` mean ``/cdpr/state``). Types are
resolved at runtime from the graph and imported from 'pkg/msg/Name' with importlib (no
rosidl_runtime_py). There is no ros2 daemon: ``list`` collects the graph for ``--spin-time``
seconds; the other verbs wait until the topic appears, at most ``--spin-time`` seconds.
QoS of echo/hz adapts to the publishers (reliable / transient-local only when all offer it);
hz always subscribes volatile so latched history does not count as a burst. hz measures
arrival times on the node clock (``--ros-args -p use_sim_time:=true`` for sim time).
Run standalone with ``python -m cdpr_bringup.tools.topic_tools <verb> ...``; from another argparse CLI
use :func:`add_topic_parser` and set ``args.ros_args`` (see :func:`split_ros_args`).
"""

from __future__ import annotations

import argparse
import array
import importlib
import itertools
import math
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import yaml

# Discovery on these machines usually takes ~0.1 s but 2-3 s now and then (Fast DDS
# participant announcements): `list` waits a fixed time, the other verbs wait until the topic
# appears, at most DISCOVERY_TIMEOUT.
LIST_SPIN_TIME = 2.0
DISCOVERY_TIMEOUT = 5.0
QOS_DEPTH = 1000


# ---- helpers shared with the recorder and bag play -------------------------------------------
def message_class(msgtype: str) -> Any:
    """'pkg/msg/Name' (or 'pkg/Name') -> the generated Python message class (ValueError if absent)."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"invalid message type '{msgtype}' (expected pkg/msg/Name)")
    package, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type '{msgtype}' is not installed: {exc}") from exc


def adapted_qos(publishers: Sequence[Any], depth: int = QOS_DEPTH) -> Any:
    """Subscription QoS compatible with every publisher: reliable / transient-local only when
    all publishers offer it (what rosbag2 and ros2 topic echo do)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = bool(publishers) and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = bool(publishers) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` into (tool arguments, ``--ros-args ... [--]`` arguments)."""
    tool: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
        elif inside:
            ros.append(arg)
        else:
            tool.append(arg)
    return tool, ros


@contextmanager
def cli_node(name: str, ros_args: Sequence[str] = ()) -> Iterator[Any]:
    """A hidden node in its own context; SIGINT raises KeyboardInterrupt as usual."""
    import os

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(args=["cdpr", *ros_args], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node(f"_cdpr_{name}_{os.getpid()}", context=context, start_parameter_services=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)  # node.executor: spin_once in the node's own context
    try:
        yield node
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_node()
        if context.ok():
            context.shutdown()


def spin_once(node: Any, timeout: float) -> None:
    node.executor.spin_once(timeout_sec=timeout)


def spin_for(node: Any, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        spin_once(node, min(0.05, remaining))


def wait_for_type(node: Any, topic: str, seconds: float) -> str | None:
    """Type of ``topic`` as soon as the graph shows it (None after ``seconds``)."""
    deadline = time.monotonic() + seconds
    while True:
        types = dict(node.get_topic_names_and_types()).get(topic)
        if types:
            return types[0]
        if time.monotonic() >= deadline:
            return None
        spin_once(node, 0.05)


def spin_until(node: Any, done: Any, timeout: float | None = None) -> None:
    deadline = None if timeout is None else time.monotonic() + timeout
    while not done() and (deadline is None or time.monotonic() < deadline):
        spin_once(node, 0.05)


# ---- message -> YAML (ros2 topic echo style) ------------------------------------------------
def message_to_ordered(value: Any) -> Any:
    """rclpy message -> nested dict/list of plain Python values, fields in definition order."""
    if hasattr(value, "get_fields_and_field_types"):
        return {name: message_to_ordered(getattr(value, name)) for name in value.get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple, array.array)):
        return [message_to_ordered(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return message_to_ordered(value.tolist())
    return value


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(dict, lambda d, data: d.represent_mapping("tag:yaml.org,2002:map", data.items()))


def to_yaml(value: Any) -> str:
    """YAML text of a message or field value, like ``ros2 topic echo`` (block style)."""
    return (
        yaml.dump(
            message_to_ordered(value), Dumper=_Dumper, default_flow_style=False, allow_unicode=True, width=1 << 30
        )
        .rstrip("\n")
        .removesuffix("\n...")
    )


def get_field(message: Any, path: str) -> Any:
    """Value of a dotted field path ('header.stamp.sec'; list items by index 'point_c.0.x')."""
    value = message
    for part in path.split("."):
        if part == "":
            continue
        if isinstance(value, (list, tuple, array.array)) or (hasattr(value, "__getitem__") and part.isdigit()):
            value = value[int(part)]
        elif hasattr(value, "get_fields_and_field_types") and part in value.get_fields_and_field_types():
            value = getattr(value, part)
        else:
            raise KeyError(f"invalid field '{path}': no '{part}'")
    return value


# ---- rate statistics (ros2 topic hz) --------------------------------------------------------
def rate_statistics(stamps_ns: Sequence[int]) -> tuple[float, float, float, float, int] | None:
    """(average rate [Hz], min, max, std dev of the periods [s], window) of arrival stamps; None
    with fewer than two stamps. Rate = 1 / mean period, as ros2 topic hz."""
    if len(stamps_ns) < 2:
        return None
    periods = [(b - a) * 1e-9 for a, b in itertools.pairwise(stamps_ns)]
    mean = sum(periods) / len(periods)
    if mean <= 0:
        return None
    std = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
    return 1.0 / mean, min(periods), max(periods), std, len(periods)


def format_rate(stats: tuple[float, float, float, float, int]) -> str:
    rate, low, high, std, window = stats
    return f"average rate: {rate:.3f}\n\tmin: {low:.3f}s max: {high:.3f}s std dev: {std:.5f}s window: {window}"


# ---- verbs ----------------------------------------------------------------------------------
def _ros_args(args: argparse.Namespace) -> list[str]:
    return list(getattr(args, "ros_args", None) or [])


def cmd_list(args: argparse.Namespace) -> int:
    with cli_node("topic_list", _ros_args(args)) as node:
        spin_for(node, args.spin_time)
        for name, types in sorted(node.get_topic_names_and_types()):
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    sys.stdout.flush()
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    with cli_node("topic_info", _ros_args(args)) as node:
        topic = node.resolve_topic_name(args.topic)
        msgtype = wait_for_type(node, topic, args.spin_time)
        if msgtype is None:
            print(f"Unknown topic '{topic}'", file=sys.stderr)
            return 1
        spin_for(node, min(0.5, args.spin_time))  # let the endpoint counts settle
        types = dict(node.get_topic_names_and_types()).get(topic, [msgtype])
        publishers = node.get_publishers_info_by_topic(topic)
        subscribers = node.get_subscriptions_info_by_topic(topic)
        print(f"Type: {', '.join(types)}")
        print(f"Publisher count: {len(publishers)}")
        if args.verbose:
            _print_endpoints(publishers)
        print(f"Subscription count: {len(subscribers)}")
        if args.verbose:
            _print_endpoints(subscribers)
    sys.stdout.flush()
    return 0


def _print_endpoints(endpoints: Sequence[Any]) -> None:
    for info in endpoints:
        qos = info.qos_profile
        print("")
        print(f"Node name: {info.node_name}")
        print(f"Node namespace: {info.node_namespace}")
        print(f"Topic type: {info.topic_type}")
        print(f"Endpoint type: {info.endpoint_type.name}")
        print("QoS profile:")
        print(f"  Reliability: {qos.reliability.name}")
        print(f"  History (Depth): {qos.history.name} ({qos.depth})")
        print(f"  Durability: {qos.durability.name}")
    if endpoints:
        print("")


def _subscription_qos(node: Any, topic: str, args: argparse.Namespace) -> Any:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    qos = adapted_qos(node.get_publishers_info_by_topic(topic))
    if getattr(args, "qos_reliability", None):
        qos.reliability = (
            ReliabilityPolicy.RELIABLE if args.qos_reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
        )
    if getattr(args, "qos_durability", None):
        qos.durability = (
            DurabilityPolicy.TRANSIENT_LOCAL if args.qos_durability == "transient_local" else DurabilityPolicy.VOLATILE
        )
    return qos


def _resolve(node: Any, args: argparse.Namespace) -> tuple[str, str | None]:
    topic = node.resolve_topic_name(args.topic)
    msgtype = getattr(args, "message_type", None) or wait_for_type(node, topic, args.spin_time)
    if msgtype is None:
        print(f"WARNING: topic [{topic}] does not appear to be published yet", file=sys.stderr)
        print("Could not determine the type for the passed topic", file=sys.stderr)
    elif not getattr(args, "message_type", None):
        spin_for(node, 0.1)  # publishers' QoS shows up with the type; give the rest a moment
    return topic, msgtype


def _resolve_class(node: Any, args: argparse.Namespace) -> tuple[str, Any]:
    """(topic, message class) of args.topic, or (topic, None) after printing why not."""
    topic, msgtype = _resolve(node, args)
    if msgtype is None:
        return topic, None
    try:
        return topic, message_class(msgtype)
    except ValueError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr)
        return topic, None


def newest_samples(
    node: Any, cls: Any, topic: str, qos: Any, count: int, latched_wait: float, timeout: float | None, deliver: Any
) -> None:
    """Deliver the ``count`` newest samples of a topic with transient-local publishers (not the
    oldest of their backlog, which a transient-local subscription receives first): the next
    ``count`` live samples (volatile subscription) or, when none arrives within ``latched_wait``
    [s] (a latched topic, a stopped publisher), the newest ``count`` of the publishers' history."""
    from collections import deque

    from rclpy.qos import DurabilityPolicy, QoSProfile

    history: deque = deque(maxlen=count)
    live: list = []
    latched = QoSProfile(
        history=qos.history, depth=max(count, 1), reliability=qos.reliability, durability=qos.durability
    )
    volatile = QoSProfile(
        history=qos.history, depth=max(count, 10), reliability=qos.reliability, durability=DurabilityPolicy.VOLATILE
    )
    sub_history = node.create_subscription(cls, topic, lambda m: history.append(m), latched)
    sub_live = node.create_subscription(cls, topic, lambda m: live.append(m), volatile)
    deadline = math.inf if timeout is None else time.monotonic() + timeout
    latched_deadline = time.monotonic() + latched_wait
    while len(live) < count and time.monotonic() < deadline:
        if not live and history and time.monotonic() > latched_deadline:
            break
        spin_once(node, 0.05)
    node.destroy_subscription(sub_history)
    node.destroy_subscription(sub_live)
    for msg in live[:count] if len(live) >= count or not history else list(history):
        deliver(msg)


def cmd_echo(args: argparse.Namespace) -> int:
    from rclpy.qos import DurabilityPolicy

    count = 1 if args.once else args.count
    with cli_node("topic_echo", _ros_args(args)) as node:
        topic, cls = _resolve_class(node, args)
        if cls is None:
            return 1
        received = {"n": 0, "error": None}

        def on_message(msg: Any) -> None:
            if count is not None and received["n"] >= count:
                return
            try:
                value = get_field(msg, args.field) if args.field else msg
            except (KeyError, IndexError, ValueError) as exc:
                received["error"] = str(exc)
                return
            received["n"] += 1
            text = to_yaml(value)
            print(text)
            print("---", flush=True)

        qos = _subscription_qos(node, topic, args)
        if count is not None and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
            newest_samples(node, cls, topic, qos, count, args.latched_wait, args.timeout, on_message)
        else:
            node.create_subscription(cls, topic, on_message, qos)
        try:
            spin_until(
                node,
                lambda: received["error"] is not None or (count is not None and received["n"] >= count),
                args.timeout,
            )
        except KeyboardInterrupt:
            return 0
        if received["error"]:
            print(f"[ERROR] {received['error']}", file=sys.stderr)
            return 1
        if count is not None and received["n"] < count:
            print(
                f"[ERROR] received {received['n']} of {count} messages on {topic} within {args.timeout} s",
                file=sys.stderr,
            )
            return 1
    return 0


def fill_message(message: Any, values: Any, path: str = "") -> Any:
    """Set the fields of ``message`` from a (nested) dict of plain values; ValueError naming the
    field for an unknown field or a value of the wrong type."""
    if not isinstance(values, dict):
        raise ValueError(f"{path or 'message'}: expected a mapping of field names, got {values!r}")
    fields = message.get_fields_and_field_types()
    for name, value in values.items():
        where = f"{path}.{name}" if path else str(name)
        if name not in fields:
            raise ValueError(f"{where}: no such field (fields: {', '.join(fields)})")
        current = getattr(message, name)
        if hasattr(current, "get_fields_and_field_types"):
            fill_message(current, value, where)
            continue
        try:
            setattr(message, name, value)
        except (TypeError, AssertionError, ValueError) as exc:
            raise ValueError(f"{where}: {value!r} does not fit type {fields[name]} ({exc})") from None
    return message


def cmd_pub(args: argparse.Namespace) -> int:
    """Publish a message given as YAML (e.g. '{data: true}') --times N at --rate Hz, after the
    first subscriber matched (at most --spin-time s); reliable + transient-local, depth 10."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    try:
        cls = message_class(args.message_type)
        message = fill_message(cls(), yaml.safe_load(args.values) if args.values else {})
    except (ValueError, yaml.YAMLError) as exc:
        print(f"[ERROR] {exc}", file=sys.stderr)
        return 2
    times = 1 if args.once else args.times
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    with cli_node("topic_pub", _ros_args(args)) as node:
        topic = node.resolve_topic_name(args.topic)
        pub = node.create_publisher(cls, topic, qos)
        spin_until(node, lambda: pub.get_subscription_count() > 0, args.spin_time)
        if pub.get_subscription_count() == 0:
            print(f"WARNING: no subscriber of {topic} after {args.spin_time:g} s; publishing anyway", file=sys.stderr)
        k = 0
        try:
            while times is None or k < times:
                pub.publish(message)
                k += 1
                print(f"publishing #{k}: {to_yaml(message_to_ordered(message))}", flush=True)
                if times is None or k < times:
                    spin_for(node, 1.0 / args.rate)
            spin_for(node, 0.2)  # reliable delivery of the last sample before the node goes
        except KeyboardInterrupt:
            return 0
    return 0


def cmd_hz(args: argparse.Namespace) -> int:
    from collections import deque

    with cli_node("topic_hz", _ros_args(args)) as node:
        topic, cls = _resolve_class(node, args)
        if cls is None:
            return 1
        stamps: deque[int] = deque(maxlen=args.window + 1)
        state = {"new": False}
        clock = node.get_clock()

        def on_message(_raw: bytes) -> None:
            stamps.append(clock.now().nanoseconds)
            state["new"] = True

        qos = _subscription_qos(node, topic, args)
        if not args.qos_durability:  # latched history would arrive as one burst and fake the rate
            from rclpy.qos import DurabilityPolicy

            qos.durability = DurabilityPolicy.VOLATILE
        node.create_subscription(cls, topic, on_message, qos, raw=True)
        start = time.monotonic()
        next_print = start + 1.0
        try:
            while args.duration is None or time.monotonic() - start < args.duration:
                spin_until(node, lambda due=next_print: time.monotonic() >= due, None)
                next_print += 1.0
                stats = rate_statistics(list(stamps))
                if state["new"] and stats is not None:
                    print(format_rate(stats), flush=True)
                else:
                    print("no new messages", flush=True)
                state["new"] = False
        except KeyboardInterrupt:
            return 0
    return 0


# ---- argparse -------------------------------------------------------------------------------
def _common(parser: argparse.ArgumentParser, default: float = DISCOVERY_TIMEOUT) -> None:
    parser.add_argument(
        "--spin-time",
        type=float,
        default=default,
        help=f"seconds to wait for discovery (there is no daemon), default {default:g}",
    )


def _qos_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--qos-reliability",
        choices=("reliable", "best_effort"),
        help="override the reliability adapted to the publishers",
    )
    parser.add_argument(
        "--qos-durability",
        choices=("transient_local", "volatile"),
        help="override the durability adapted to the publishers",
    )


def add_topic_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``topic`` with its verbs on an argparse subparsers object; each verb sets
    ``func(args) -> exit code``. Parsed args may carry ``ros_args`` (list) for rclpy."""
    topic = subparsers.add_parser("topic", help="inspect topics (ros2 topic equivalents)")
    verbs = topic.add_subparsers(dest="topic_verb", metavar="VERB", required=True)

    p = verbs.add_parser("list", help="list topics")
    p.add_argument("-t", "--show-types", action="store_true", help="show the type of each topic")
    _common(p, LIST_SPIN_TIME)
    p.set_defaults(func=cmd_list)

    p = verbs.add_parser("info", help="type and publisher/subscription counts of a topic")
    p.add_argument("topic")
    p.add_argument("-v", "--verbose", action="store_true", help="list endpoints with their QoS")
    _common(p)
    p.set_defaults(func=cmd_info)

    p = verbs.add_parser("echo", help="print messages as YAML")
    p.add_argument("topic")
    p.add_argument("message_type", nargs="?", help="type 'pkg/msg/Name' (default: from the graph)")
    p.add_argument("--once", action="store_true", help="print the first message and exit")
    p.add_argument("--count", type=int, default=None, help="exit after N messages")
    p.add_argument(
        "--latched-wait",
        type=float,
        default=1.0,
        help="--once/--count on a transient-local topic: the newest live samples, or after this long [s] "
        "without one the newest of the publishers' history (default 1)",
    )
    p.add_argument("--field", default=None, help="print only this field, e.g. header.stamp or pose.position.x")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds (exit 1)")
    _common(p)
    _qos_options(p)
    p.set_defaults(func=cmd_echo)

    p = verbs.add_parser("pub", help="publish a message given as YAML")
    p.add_argument("topic")
    p.add_argument("message_type", help="type 'pkg/msg/Name', e.g. std_msgs/msg/Bool")
    p.add_argument("values", nargs="?", default="", help="field values as YAML, e.g. '{data: true}'")
    p.add_argument("--once", action="store_true", help="publish once and exit")
    p.add_argument("--times", "-t", type=int, default=None, help="publish N times and exit (default: until Ctrl-C)")
    p.add_argument("--rate", "-r", type=float, default=1.0, help="publishing rate [Hz] (default 1)")
    _common(p)
    p.set_defaults(func=cmd_pub)

    p = verbs.add_parser("hz", help="print the average publishing rate")
    p.add_argument("topic")
    p.add_argument("--window", "-w", type=int, default=10000, help="number of periods in the statistics window")
    p.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    p.add_argument("message_type", nargs="?", help=argparse.SUPPRESS)
    _common(p)
    _qos_options(p)
    p.set_defaults(func=cmd_hz)
    return topic


def run(argv: Sequence[str], add_parser: Any, command: str) -> int:
    """Parse ``command`` + ``argv`` (with ``--ros-args`` passthrough) and run the verb."""
    tool_args, ros_args = split_ros_args(argv)
    parser = argparse.ArgumentParser(prog="cdpr")
    add_parser(parser.add_subparsers(dest="command", metavar="COMMAND"))
    args = parser.parse_args([command, *tool_args])
    args.ros_args = ros_args
    return int(args.func(args))


def main(argv: Sequence[str] | None = None) -> int:
    return run(sys.argv[1:] if argv is None else argv, add_topic_parser, "topic")


if __name__ == "__main__":
    sys.exit(main())
