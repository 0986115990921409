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
from datetime import UTC, datetime
from pathlib import Path

from cdpr_model.description import DescriptionError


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cdpr", description="CDPR human-cable interaction control stack (ROS 2 Jazzy)."
    )
    sub = parser.add_subparsers(dest="verb", required=True)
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
    try:
        from .tools.topic_tools import add_topic_parser

        add_topic_parser(sub)
    except ImportError:  # pragma: no cover - tools missing from a partial install
        pass
    try:
        from .tools.bag_tools import add_bag_parser

        add_bag_parser(sub)
    except ImportError:  # pragma: no cover
        pass
    fox = sub.add_parser("foxglove", help="live Foxglove WebSocket server bridging the stack's topics")
    fox.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 = any free port)")
    fox.add_argument("--host", default="127.0.0.1", help="listen address (default 127.0.0.1; 0.0.0.0 for other hosts)")
    fox.set_defaults(func=_cmd_foxglove)
    from .tools.estop import add_estop_parser

    add_estop_parser(sub)
    rep = sub.add_parser("report", help="figures, metrics table and HTML page from run directories")
    rep.add_argument("run_dirs", nargs="+", help="run directories (each with bag/)")
    rep.add_argument("--out", help="report directory (default: <parent of the first run>/report)")
    rep.set_defaults(func=_cmd_report)
    from .tools.ros_verbs import add_ros_verb_parsers

    add_ros_verb_parsers(sub)
    try:
        from .campaign.cli import add_campaign_parser

        add_campaign_parser(sub)
    except ImportError:  # pragma: no cover - dask/pyarrow missing
        pass
    try:
        from .tools.check_plant import add_check_plant_parser

        add_check_plant_parser(sub)
    except ImportError:
        pass
    try:
        from .tools.control_tools import add_control_parsers  # cdpr gains, cdpr sweep

        add_control_parsers(sub)
    except ImportError:  # pragma: no cover
        pass
    return parser


def main(argv: list[str] | None = None) -> int:
    from .tools.topic_tools import split_ros_args

    tool_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(tool_args)
    args.ros_args = ros_args
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
