"""``cdpr bag info|play|record|reindex``: the ros2 bag verbs for a machine without rosbag2.

- ``info BAG``: duration, start/end, per-topic type/count/frequency (also for a bag left
  without metadata.yaml by a killed recorder; it is then reported as not complete).
- ``play BAG [--rate R] [--topics T ...] [--loop] [--clock [HZ]] [--delay S]
  [--wait-for-subscribers S]``: republishes the recorded CDR bytes unchanged (raw publish) with
  the recorded timing divided by the rate, on reliable transient-local publishers (depth 1000).
  ``--clock`` publishes /clock (rosgraph_msgs/Clock) from the bag time at HZ (default 40, as
  ros2 bag play) and then does not replay a recorded /clock. No interactive controls (no
  --start-paused). Message i is due its log-time offset from the first message divided by the
  rate, /clock tick k at k periods (``due_offset_ns``, ``clock_tick``); nothing is published
  before it is due. The last stderr line reports the schedule's length, the time the playback
  took and the latest publish behind schedule (``published N messages from BAG (scheduled S s,
  taken T s, at most L ms late)``).
- ``record [TOPICS ...] [-o OUT] [--all] [--mode M]``: runs the recorder node in this process.
- ``reindex BAG``: rewrites a recovered bag into a complete one (summary and metadata.yaml).
Run standalone with ``python -m cdpr_bringup.tools.bag_tools <verb> ...``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cdpr_bringup.tools.bagio import (
    BagError,
    bag_connections,
    bag_info,
    format_bag_info,
    read_bag,
    reindex_bag,
    replay_qos,
)
from cdpr_bringup.tools.topic_tools import cli_node, message_class, run

DEFAULT_CLOCK_HZ = 40.0
PLAY_QOS_DEPTH = 1000


def _print_info(action: str, produce: Any, bag: str) -> int:
    """Print the BagInfo produce(bag) returns; a clear error and status 1 when it fails."""
    try:
        info = produce(bag)
    except (BagError, OSError) as exc:
        print(f"[ERROR] cannot {action} bag {bag}: {exc}", file=sys.stderr)
        return 1
    print(format_bag_info(info), flush=True)
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    return _print_info("read", bag_info, args.bag)


def cmd_reindex(args: argparse.Namespace) -> int:
    return _print_info("reindex", reindex_bag, args.bag)


def cmd_record(args: argparse.Namespace) -> int:
    from rclpy.parameter import Parameter

    from cdpr_bringup.orchestration.recorder_node import RecorderNode
    from cdpr_common.node import run_node

    overrides = [Parameter("mode", value=args.mode), Parameter("record_all", value=bool(args.all))]
    if args.topics:
        overrides.append(Parameter("topics", value=list(args.topics)))
    if args.output:
        overrides.append(Parameter("output", value=args.output))
    ros_args = list(getattr(args, "ros_args", None) or [])
    return run_node(lambda: RecorderNode(parameter_overrides=overrides), ["cdpr", *ros_args])


class _Player:
    """Publishers for the bag's connections plus the optional /clock publisher."""

    def __init__(self, node: Any, bag: Path, topics: set[str] | None, clock_hz: float | None) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.node = node
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=PLAY_QOS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.publishers: dict[tuple[str, str], Any] = {}
        for conn in bag_connections(bag):
            if topics is not None and conn.topic not in topics:
                continue
            if clock_hz is not None and conn.topic == "/clock":
                continue
            try:
                cls = message_class(conn.msgtype)
            except ValueError as exc:
                node.get_logger().warning(f"not playing {conn.topic}: {exc}")
                continue
            self.publishers[(conn.topic, conn.msgtype)] = node.create_publisher(
                cls, conn.topic, replay_qos(conn.offered_qos, qos)
            )  # the recorded publishers' QoS
        self.clock_pub = None
        if clock_hz is not None:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", qos)

    def wait_for_subscribers(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        pubs = list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else [])
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs):
            time.sleep(0.02)

    def publish_clock(self, t_ns: int) -> None:
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock

        assert self.clock_pub is not None
        self.clock_pub.publish(Clock(clock=Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)))

    def flush(self, timeout: float = 2.0) -> None:
        from rclpy.duration import Duration

        for pub in list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else []):
            pub.wait_for_all_acked(Duration(seconds=timeout))


def _sleep_until(deadline: float) -> None:
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        time.sleep(min(remaining, 0.05))


def due_offset_ns(t_ns: int, t0_ns: int, rate: float) -> int:
    """When [ns after the first message] a message logged at ``t_ns`` is published: its bag offset
    divided by the rate."""
    return round((t_ns - t0_ns) / rate)


def clock_tick(k: int, clock_period_ns: int, t0_ns: int, rate: float) -> tuple[int, int]:
    """/clock tick k: (due offset [ns after the first message], bag time it publishes [ns])."""
    offset = k * clock_period_ns
    return offset, t0_ns + round(offset * rate)


@dataclass
class PlaybackTiming:
    """One pass of ``play``: messages published, the schedule's length (the last message's due
    offset) and the time the pass took (first to last publish) [s], the latest publish behind its
    due instant [s]. Publishing never precedes the schedule, so ``taken_s >= scheduled_s``."""

    count: int = 0
    scheduled_s: float = 0.0
    taken_s: float = 0.0
    max_late_s: float = 0.0


def play_once(player: _Player, messages: Iterable[Any], rate: float, clock_period_ns: int | None) -> PlaybackTiming:
    """Publish one pass of ``messages`` (topic, msgtype, t_ns, raw) with scaled timing: message i
    at its due offset (``due_offset_ns``) after the first publish, /clock ticks (``clock_tick``)
    interleaved at theirs; never earlier."""
    timing = PlaybackTiming()
    start = 0.0
    t0: int | None = None
    ticks = 0
    for topic, msgtype, t_ns, raw in messages:
        pub = player.publishers.get((topic, msgtype))
        if pub is None:
            continue
        if t0 is None:
            start, t0 = time.monotonic(), t_ns
        due = due_offset_ns(t_ns, t0, rate)
        if clock_period_ns is not None:
            while (tick := clock_tick(ticks, clock_period_ns, t0, rate))[0] <= due:
                _sleep_until(start + tick[0] * 1e-9)
                player.publish_clock(tick[1])
                ticks += 1
        _sleep_until(start + due * 1e-9)
        pub.publish(raw)
        now = time.monotonic()
        timing.count += 1
        timing.scheduled_s, timing.taken_s = due * 1e-9, now - start
        timing.max_late_s = max(timing.max_late_s, now - start - due * 1e-9)
    return timing


def cmd_play(args: argparse.Namespace) -> int:
    bag = Path(args.bag)
    if args.rate <= 0:
        print("[ERROR] --rate must be positive", file=sys.stderr)
        return 2
    clock_hz = args.clock
    if clock_hz is not None and clock_hz <= 0:
        print("[ERROR] --clock rate must be positive", file=sys.stderr)
        return 2
    topics = set(args.topics) if args.topics else None
    ros_args = list(getattr(args, "ros_args", None) or [])
    try:
        with cli_node("bag_play", ros_args) as node:
            player = _Player(node, bag, topics, clock_hz)
            if not player.publishers:
                print(f"[ERROR] nothing to play in {bag}", file=sys.stderr)
                return 1
            if args.wait_for_subscribers > 0:
                player.wait_for_subscribers(args.wait_for_subscribers)
            if args.delay > 0:
                time.sleep(args.delay)
            clock_period_ns = None if clock_hz is None else round(1e9 / clock_hz)
            total = PlaybackTiming()
            while True:
                timing = play_once(player, read_bag(bag, topics), args.rate, clock_period_ns)
                total.count += timing.count
                total.scheduled_s += timing.scheduled_s
                total.taken_s += timing.taken_s
                total.max_late_s = max(total.max_late_s, timing.max_late_s)
                if not args.loop:
                    break
            player.flush()
            print(
                f"[bag play] published {total.count} messages from {bag} "
                f"(scheduled {total.scheduled_s:.6f} s, taken {total.taken_s:.6f} s, "
                f"at most {total.max_late_s * 1e3:.1f} ms late)",
                file=sys.stderr,
                flush=True,
            )
    except KeyboardInterrupt:
        return 0
    except (BagError, OSError) as exc:
        print(f"[ERROR] cannot play bag {bag}: {exc}", file=sys.stderr)
        return 1
    return 0


def add_bag_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``bag`` with its verbs on an argparse subparsers object; each verb sets
    ``func(args) -> exit code``. Parsed args may carry ``ros_args`` (list) for rclpy."""
    bag = subparsers.add_parser("bag", help="inspect, play, record rosbag2 (MCAP) bags")
    verbs = bag.add_subparsers(dest="bag_verb", metavar="VERB", required=True)

    p = verbs.add_parser("info", help="summary of a bag")
    p.add_argument("bag", help="bag directory (or .mcap file)")
    p.set_defaults(func=cmd_info)

    p = verbs.add_parser("play", help="republish a bag with its recorded timing")
    p.add_argument("bag", help="bag directory (or .mcap file)")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="playback rate factor (2 = twice as fast)")
    p.add_argument("--topics", nargs="+", default=None, help="play only these topics")
    p.add_argument("-l", "--loop", action="store_true", help="repeat until interrupted")
    p.add_argument(
        "--clock",
        type=float,
        nargs="?",
        const=DEFAULT_CLOCK_HZ,
        default=None,
        metavar="HZ",
        help=f"publish /clock from the bag time at HZ (default {DEFAULT_CLOCK_HZ:g})",
    )
    p.add_argument("-d", "--delay", type=float, default=0.0, help="seconds to sleep before playing")
    p.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="TIMEOUT",
        help="wait up to TIMEOUT s until every publisher has a subscriber",
    )
    p.set_defaults(func=cmd_play)

    p = verbs.add_parser("record", help="record topics (runs the recorder node)")
    p.add_argument("topics", nargs="*", help="topics (default: the docs/design.md §3 topics in /cdpr)")
    p.add_argument("-o", "--output", default="", help="bag directory to create")
    p.add_argument("-a", "--all", action="store_true", help="record every topic of the graph")
    p.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="realtime",
        help="QoS and time base (default realtime: receive time)",
    )
    p.set_defaults(func=cmd_record)

    p = verbs.add_parser("reindex", help="rebuild summary and metadata.yaml of a recovered bag")
    p.add_argument("bag", help="bag directory")
    p.set_defaults(func=cmd_reindex)
    return bag


def main(argv: Sequence[str] | None = None) -> int:
    return run(sys.argv[1:] if argv is None else argv, add_bag_parser, "bag")


if __name__ == "__main__":
    sys.exit(main())
