"""The `cdpr` command: run the stack, inspect topics, record/replay bags, build the report.

cdpr run SCENARIO [--controller C] [--management on|off] [--mode M] [--out DIR]
cdpr topic list|info|echo|hz ...
cdpr bag info|play ...
cdpr report RUN_DIR... [--out DIR]
cdpr gains [--controller C]          effective closed-loop gains per axis
cdpr sweep [--out DIR]               eps x eps_bar sweep with matched PIDs (in-process)
cdpr foxglove [--port 8765]
cdpr move X Y Z [--yaw DEG] [--duration S];  cdpr estop on|off;  cdpr node list;  cdpr param list|get|set
cdpr campaign SPEC.yaml --out DIR [--workers N | --scheduler ADDRESS] | export DIR SAMPLE --out XDIR | report DIR
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any


def _parse_param(text: str) -> tuple[str, str, object]:
    """NODE:NAME=VALUE (VALUE parsed as YAML)."""
    import yaml

    try:
        node_name, value = text.split("=", 1)
        node, name = node_name.split(":", 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param '{text}': expected NODE:NAME=VALUE, e.g. plant:substeps=2") from None
    return node, name, yaml.safe_load(value)


def _cmd_run(args: argparse.Namespace) -> int:
    from cdpr_model.description import DescriptionError

    from .orchestration.orchestrate import RunError, RunOptions, run

    out = (
        Path(args.out)
        if args.out
        else Path("runs")
        / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        / (f"{Path(args.scenario).stem}_{args.controller}_{'managed' if args.management == 'on' else 'unmanaged'}")
    )
    node_params: dict[str, dict] = {}
    for node, name, value in args.param or []:
        node_params.setdefault(node, {})[name] = value
    options = RunOptions(
        scenario=args.scenario,
        controller=args.controller,
        management=args.management == "on",
        mode=args.mode,
        out=out,
        duration=args.duration,
        node_params=node_params,
        progress=not args.quiet,
        metrics=not args.no_metrics,
        namespace=args.namespace,
        ros_args=list(args.ros_args),
        sensing=args.sensing,
        domain=args.domain,
        network=args.network,
        compose=args.compose,
    )
    try:
        code = run(options)
    except (RunError, DescriptionError) as exc:
        print(f"cdpr run: {exc}", file=sys.stderr)
        return 2
    if code == 0:
        print(f"run complete: {out}")
    return code


def _cmd_report(args: argparse.Namespace) -> int:
    from .evaluation.report import ReportError, build_report

    try:
        html = build_report([Path(d) for d in args.run_dirs], Path(args.out) if args.out else None)
    except ReportError as exc:
        print(f"cdpr report: {exc}", file=sys.stderr)
        return 2
    print(f"report: {html}")
    return 0


def _cmd_foxglove(args: argparse.Namespace) -> int:
    from cdpr_common.node import run_node

    from .tools.foxglove_bridge import FoxgloveBridge

    ros_args = list(args.ros_args) or ["--ros-args"]
    ros_args += ["-p", f"port:={args.port}", "-p", f"host:={args.host}"]
    return run_node(lambda: FoxgloveBridge(), ["cdpr_foxglove", *ros_args])


def _add_run_parser(sub: Any) -> None:
    run = sub.add_parser("run", help="run the stack on a scenario (all nodes as processes, bag recorded)")
    run.add_argument("scenario", help="bundled scenario (reference, withdraw, push, free) or YAML path")
    from cdpr_control.controllers import CONTROLLER_NAMES

    run.add_argument("--controller", default=CONTROLLER_NAMES[0], choices=CONTROLLER_NAMES)
    run.add_argument(
        "--management", default="on", choices=["on", "off"], help="tension-bound management of the hit cable"
    )
    run.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"])
    run.add_argument("--out", help="run directory (default runs/<UTC time>/<scenario>_<controller>_<management>)")
    run.add_argument("--duration", type=float, help="override the scenario duration [s]")
    run.add_argument(
        "--sensing",
        choices=["ideal", "realistic", "realistic_tracker"],
        help="sensor models: ideal = exact state (default unless the scenario's `sensing` says otherwise); "
        "realistic* = encoders/winch tensions (+ tracker), pose by the state_estimator node",
    )
    run.add_argument(
        "--param",
        type=_parse_param,
        action="append",
        metavar="NODE:NAME=VALUE",
        help="extra node parameter, e.g. plant:sensors.length_std=1e-4 (repeatable)",
    )
    run.add_argument("--quiet", action="store_true", help="no progress line")
    run.add_argument("--namespace", help="put every node and topic under this namespace (default /cdpr), e.g. /robot1")
    run.add_argument("--no-metrics", action="store_true", help="skip metrics.json")
    run.add_argument("--domain", type=int, help="ROS_DOMAIN_ID of the run (default: reserve a free one in 201..232)")
    run.add_argument(
        "--network",
        default="localhost",
        choices=["localhost", "subnet"],
        help="localhost: loopback-only DDS (bundled Fast DDS profile; default); subnet: multi-host, "
        "the caller's DDS environment",
    )
    run.add_argument(
        "--compose",
        default="none",
        choices=["none", "control", "control_plant", "all"],
        help="none: every node its own process (default); control: the detector, manager, controller, allocator "
        "(and state estimator) in one node container (one process, one executor); control_plant: the plant too; "
        "all: every node, the recorder too",
    )
    run.set_defaults(func=_cmd_run)


def _add_foxglove_parser(sub: Any) -> None:
    fox = sub.add_parser("foxglove", help="live Foxglove WebSocket server bridging the stack's topics")
    fox.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 = any free port)")
    fox.add_argument("--host", default="127.0.0.1", help="listen address (default 127.0.0.1; 0.0.0.0 for other hosts)")
    fox.set_defaults(func=_cmd_foxglove)


def _add_report_parser(sub: Any) -> None:
    rep = sub.add_parser("report", help="figures, metrics table and HTML page from run directories")
    rep.add_argument("run_dirs", nargs="+", help="run directories (each with bag/)")
    rep.add_argument("--out", help="report directory (default: <parent of the first run>/report)")
    rep.set_defaults(func=_cmd_report)


def _adder(module: str, function: str) -> Callable[[Any], None]:
    """The `add_*_parser(subparsers)` of a tool module, imported only when its verbs are parsed."""

    def add(sub: Any) -> None:
        import importlib

        getattr(importlib.import_module(module, __package__), function)(sub)

    return add


# Sub-command groups in the order of `cdpr --help`: (verbs, function that registers them, whether an
# ImportError of its module (a partial install: dask, pyarrow missing) only hides the group). Each
# group's module (and what it imports: rclpy, numpy, the controllers' scipy) is imported only when
# one of its verbs is the command, so `cdpr node list` does not pay for the controllers.
VERB_GROUPS: tuple[tuple[tuple[str, ...], Callable[[Any], None], bool], ...] = (
    (("run",), _add_run_parser, False),
    (("topic",), _adder(".tools.topic_tools", "add_topic_parser"), True),
    (("bag",), _adder(".tools.bag_tools", "add_bag_parser"), True),
    (("foxglove",), _add_foxglove_parser, False),
    (("estop",), _adder(".tools.estop", "add_estop_parser"), False),
    (("report",), _add_report_parser, False),
    (("move", "node", "param"), _adder(".tools.ros_verbs", "add_ros_verb_parsers"), False),
    (("campaign",), _adder(".campaign.cli", "add_campaign_parser"), True),
    (("check-plant",), _adder(".tools.check_plant", "add_check_plant_parser"), True),
    (("gains", "sweep"), _adder(".tools.control_tools", "add_control_parsers"), True),
)


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The `cdpr` parser: every sub-command, or only the group of `verb` when it names one (the
    others' modules are then not imported)."""
    parser = argparse.ArgumentParser(
        prog="cdpr", description="CDPR human-cable interaction control stack (ROS 2 Jazzy)."
    )
    sub = parser.add_subparsers(dest="verb", required=True)
    groups = [group for group in VERB_GROUPS if verb in group[0]] or VERB_GROUPS
    for _verbs, add, optional in groups:
        try:
            add(sub)
        except ImportError:  # pragma: no cover - tools missing from a partial install
            if not optional:
                raise
    return parser


def main(argv: list[str] | None = None) -> int:
    from .tools.topic_tools import split_ros_args

    tool_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    verb = next((arg for arg in tool_args if not arg.startswith("-")), None)
    args = build_parser(verb).parse_args(tool_args)
    args.ros_args = ros_args
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
