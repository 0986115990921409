#!/usr/bin/env python3
"""hop_s: a bare rclpy hop of a PlatformState message between two processes, the yardstick the
whole-stack loop latency is compared with in the same bench run.

Two processes in a private ROS domain (bench_common.reserve_domain), each a bare rclpy node on
the executor the stack's nodes use (cdpr_common.node.make_executor: EventsExecutor unless
CDPR_EXECUTOR=single) with the stack's QoS (publisher_qos / subscriber_qos("realtime")):
- ping (this process): a steady-clock timer at the plant's rate (100 Hz) publishes a
  PlatformState (the stack's own message, a state from cdpr_common.messages.state_to_msg) on
  /hop/ping with the send time in header.stamp;
- echo (a child process, `bench_hop.py --echo`): republishes every ping unchanged on /hop/pong
  from its subscription callback (nothing else: no conversion, no validation).
Round trip = ping's receive time of the pong - the stamp (one clock, no offset); one hop =
round trip / 2 (the two directions are the same path). The CPU fraction of both processes over
the measured round trips is the floor of what a node that receives and sends one PlatformState
per plant period costs (cpu_fraction rows, compared with the stack's nodes). The first --warmup round trips (discovery,
first allocations) are dropped. Median and p99 of the hop are what the realtime loop latency is
measured against: the stack's loop has 3 such hops (plant -> controller -> allocator -> plant)
plus the control tick, so its goal is p99 <= 1.5 x (3 hop p99 + tick p99) (bench_report.py).

--in-process ROUNDS: the same round trip with the echo node in the ping's process (two nodes, one
context = one DDS participant, one executor: a node container, as `cdpr run --compose`), measured
in ROUNDS blocks interleaved with blocks of the two-process round trip (separate, in-process,
separate, ...; --count round trips of each in all): rows "one hop, two nodes in one process" and
"one hop, two processes (interleaved with the in-process blocks)".

Usage: scripts/bench_hop.py [--count N] [--warmup N] [--rate HZ] [--raw] [--in-process ROUNDS] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import NS_PER_S, figure, load_average, print_table, this_command, write_raw

PING, PONG = "/hop/ping", "/hop/pong"


def _node_parts():
    import rclpy
    from rclpy.clock import Clock, ClockType

    from cdpr_common.node import make_executor, publisher_qos, subscriber_qos
    from cdpr_msgs.msg import PlatformState

    return rclpy, Clock, ClockType, make_executor, publisher_qos, subscriber_qos, PlatformState


def echo(deadline_s: float, raw: bool = False) -> int:
    """Child: republish every ping on pong until the deadline or SIGINT/SIGTERM (raw: the
    serialized bytes, no Python message objects)."""
    rclpy, _Clock, _ClockType, make_executor, publisher_qos, subscriber_qos, PlatformState = _node_parts()
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=[])
    node = rclpy.create_node("hop_echo")
    pub = node.create_publisher(PlatformState, PONG, publisher_qos())
    node.create_subscription(PlatformState, PING, pub.publish, subscriber_qos("realtime"), raw=raw)
    executor = make_executor()
    executor.add_node(node)
    end = time.monotonic() + deadline_s
    try:
        while rclpy.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):  # SIGTERM from the ping process
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def measure(
    count: int, warmup: int, rate_hz: float, match_timeout_s: float = 30.0, raw: bool = False, in_process: bool = False
) -> dict:
    """Round trips [s] of `count` pings (after `warmup`), sent at rate_hz (0: back to back, each ping
    sent from the callback of the previous pong, as a lockstep chain hands a message on: no idle
    gap between hops), the executor's name and the CPU fraction over the measured round trips. The
    echo is a child process (cpu_fraction "ping" and "echo"), or with in_process a second node of
    this process on the ping's executor (one context, one participant; cpu_fraction "process": both
    nodes). raw: both subscriptions take the serialized bytes (the pong decoded by cdpr_common.cdr)."""
    rclpy, Clock, ClockType, make_executor, publisher_qos, subscriber_qos, PlatformState = _node_parts()
    import psutil

    from cdpr_common.cdr import state_from_cdr
    from cdpr_common.messages import state_to_msg

    child = None
    if not in_process:
        budget = match_timeout_s + 2.0 * (count + warmup) / max(rate_hz, 100.0) + 10.0
        child = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--echo", "--deadline", f"{budget:.0f}"]
            + (["--raw"] if raw else []),
            env=os.environ.copy(),
        )
    rclpy.init(args=[])
    node = rclpy.create_node("hop_ping")
    nodes = [node]
    executor = make_executor()
    if in_process:
        echo_node = rclpy.create_node("hop_echo")
        pong_pub = echo_node.create_publisher(PlatformState, PONG, publisher_qos())
        echo_node.create_subscription(PlatformState, PING, pong_pub.publish, subscriber_qos("realtime"), raw=raw)
        nodes.append(echo_node)
    pub = node.create_publisher(PlatformState, PING, publisher_qos())
    clock = Clock(clock_type=ClockType.STEADY_TIME)
    template = state_to_msg(np.linspace(0.1, 1.2, 12), 0)
    rtt: list[int] = []
    sent = {"n": 0}

    def on_pong(msg) -> None:
        now = clock.now().nanoseconds
        sent_ns = state_from_cdr(msg)[0] if raw else msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
        rtt.append(now - sent_ns)
        if rate_hz <= 0:
            tick()

    def tick() -> None:
        if sent["n"] >= count + warmup or pub.get_subscription_count() == 0:
            return
        template.header.stamp.sec, template.header.stamp.nanosec = divmod(clock.now().nanoseconds, NS_PER_S)
        pub.publish(template)
        sent["n"] += 1

    node.create_subscription(PlatformState, PONG, on_pong, subscriber_qos("realtime"), raw=raw)
    for n in nodes:
        executor.add_node(n)
    # wait until both directions are matched, then start the timer
    end = time.monotonic() + match_timeout_s
    while time.monotonic() < end and (pub.get_subscription_count() == 0 or node.count_publishers(PONG) == 0):
        executor.spin_once(timeout_sec=0.05)
    if pub.get_subscription_count() == 0:
        raise RuntimeError(
            "hop: the echo did not match within "
            f"{match_timeout_s:.0f} s (ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID')})"
        )
    if rate_hz > 0:
        node.create_timer(1.0 / rate_hz, tick, clock=clock)
    else:
        tick()  # the first ping; every pong sends the next one
    end = time.monotonic() + 2.0 * (count + warmup) / max(rate_hz, 100.0) + 5.0
    echo_proc = psutil.Process(child.pid) if child is not None else None

    def cpu_now() -> tuple[float, float, float]:  # wall, this process's CPU, the echo process's CPU [s]
        return time.monotonic(), time.process_time(), sum(echo_proc.cpu_times()[:2]) if echo_proc else 0.0

    cpu = {}
    try:
        while time.monotonic() < end and len(rtt) < count + warmup:
            executor.spin_once(timeout_sec=0.05)
            if len(rtt) >= warmup and "start" not in cpu:
                cpu["start"] = cpu_now()
        if "start" in cpu:
            (w0, p0, e0), (w1, p1, e1) = cpu["start"], cpu_now()
            cpu = (
                {"ping": (p1 - p0) / (w1 - w0), "echo": (e1 - e0) / (w1 - w0)}
                if echo_proc
                else {"process": (p1 - p0) / (w1 - w0)}
            )
    finally:
        executor_name = type(executor).__name__
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown()
        if child is not None:
            child.terminate()
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
    return {
        "round_trip_s": np.asarray(rtt[warmup:], dtype=float) / NS_PER_S,
        "sent": sent["n"],
        "received": len(rtt),
        "executor": executor_name,
        "cpu_fraction": cpu,
    }


def in_process_rows(rounds: int, count: int, warmup: int, rate_hz: float, command: str) -> list[dict]:
    """Interleaved blocks (two processes, one process, ...) of count / rounds round trips each."""
    per_block = max(1, count // rounds)
    separate, inside, cpu_sep, cpu_in, loads = [], [], [], [], []
    for _ in range(rounds):
        loads.append(load_average())
        r = measure(per_block, warmup, rate_hz)
        separate.append(r["round_trip_s"])
        cpu_sep.append(sum(r["cpu_fraction"].values()) if r["cpu_fraction"] else None)
        q = measure(per_block, warmup, rate_hz, in_process=True)
        inside.append(q["round_trip_s"])
        cpu_in.append(q["cpu_fraction"].get("process"))
    ratio = [float(np.median(b) / np.median(a)) for a, b in zip(separate, inside)]
    note = (
        f"{rounds} interleaved blocks of {per_block} round trips each (first {warmup} of each dropped), "
        f"{rate_hz:g} Hz; per-block median ratio in-process / two processes: "
        + ", ".join(f"{x:.2f}" for x in ratio)
        + "; loads "
        + "; ".join(" ".join(f"{v:.2f}" for v in x) for x in loads)
    )
    load = loads[0]
    return [
        figure(
            "hop_s",
            "one hop, two processes (round trip / 2; interleaved with the in-process blocks)",
            "s",
            np.concatenate(separate) / 2.0,
            command=command,
            load=load,
            notes=note,
        ),
        figure(
            "hop_s",
            "one hop, two nodes in one process (one participant, one executor; round trip / 2)",
            "s",
            np.concatenate(inside) / 2.0,
            command=command,
            load=load,
            notes=note,
            extra={"per_block_median_ratio": ratio},
        ),
        figure(
            "cpu_fraction",
            "bare rclpy ping + echo, two processes together (interleaved blocks)",
            "fraction of one core",
            [c for c in cpu_sep if c is not None],
            command=command,
            load=load,
        ),
        figure(
            "cpu_fraction",
            "bare rclpy ping + echo nodes in one process (interleaved blocks)",
            "fraction of one core",
            [c for c in cpu_in if c is not None],
            command=command,
            load=load,
        ),
    ]


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="round trips measured (after the warm-up)")
    parser.add_argument("--warmup", type=int, default=50, help="round trips dropped at the start")
    parser.add_argument("--rate", type=float, default=100.0, help="pings per second [Hz] (the plant's rate)")
    parser.add_argument("--json", default=None, help="raw output file (default bench/raw/hop.json)")
    parser.add_argument(
        "--raw", action="store_true", help="also measure raw (serialized-bytes) subscriptions, as with cdpr_common.cdr"
    )
    parser.add_argument(
        "--in-process",
        type=int,
        default=0,
        metavar="ROUNDS",
        help="also the hop between two nodes of one process, in ROUNDS blocks interleaved with two-process blocks",
    )
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--deadline", type=float, default=120.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        sys.exit(echo(args.deadline, args.raw))
    command = this_command(argv)
    from bench_stack import private_domain

    domain = private_domain()
    load = load_average()
    r = measure(args.count, args.warmup, args.rate)
    raw_rows = []
    if args.raw:
        rr = measure(args.count, args.warmup, args.rate, raw=True)
        raw_rows = [
            figure(
                "hop_s",
                "one hop, raw subscriptions (serialized bytes; cdpr_common.cdr decode)",
                "s",
                rr["round_trip_s"] / 2.0,
                command=command,
                load=load,
            )
        ]
        raw_rows += [
            figure(
                "cpu_fraction",
                f"bare rclpy {side} process, raw subscriptions",
                "fraction of one core",
                [frac],
                command=command,
                load=load,
            )
            for side, frac in rr["cpu_fraction"].items()
        ]
    rtt = r["round_trip_s"]
    note = (
        f"bare rclpy, PlatformState, {r['executor']}, stack QoS (reliable, keep-last 1000), {args.rate:g} Hz, "
        f"{r['received']}/{r['sent']} returned, first {args.warmup} dropped; ROS domain {domain}"
    )
    rows = [
        figure("hop_s", "round trip (ping -> echo process -> ping)", "s", rtt, command=command, load=load, notes=note),
        figure("hop_s", "one hop (round trip / 2)", "s", rtt / 2.0, command=command, load=load, notes=note),
    ]
    for side, frac in r["cpu_fraction"].items():  # the CPU floor of a bare node at this message rate
        rows.append(
            figure(
                "cpu_fraction",
                f"bare rclpy {side} process ({args.rate:g} Hz PlatformState in and out)",
                "fraction of one core",
                [frac],
                command=command,
                load=load,
                notes="CPU s / wall s over the measured round trips (psutil / process_time)",
            )
        )
    rows += raw_rows
    if args.in_process > 0:
        rows += in_process_rows(args.in_process, args.count, args.warmup, args.rate, command)
    print_table(rows)
    write_raw("hop", {"figures": rows, "executor": r["executor"], "domain": domain}, args.json)
    return rows


if __name__ == "__main__":
    main()
