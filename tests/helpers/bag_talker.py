"""Talker for tests/test_bag_tools.py.

Publishes at --rate Hz (reliable, transient-local, depth 1000):
- /cdpr/state (cdpr_msgs/PlatformState): header.stamp = k * period (--stamps sim) or wall time
  (--stamps wall), frame_id 'world', pose.position.x = k;
- /cdpr/tension_cmd (cdpr_msgs/CableTensions) every second step: tension = [k, k + 0.5];
- /talker/chatter (std_msgs/String) every tenth step: 'chatter <k>' (a user topic the recorder
  only finds at runtime).
With --wait-subscribers it first waits (up to 15 s) until each publisher has a subscriber.
Prints 'READY', then 'DONE <steps>' after --count steps (0 = until SIGINT/SIGTERM or stdin EOF).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from cdpr_msgs.msg import CableTensions, PlatformState

QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--count", type=int, default=0)
    parser.add_argument("--stamps", choices=("sim", "wall"), default="sim")
    parser.add_argument("--wait-subscribers", action="store_true")
    args = parser.parse_args()
    stop = {"now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bag_talker")
    state_pub = node.create_publisher(PlatformState, "/cdpr/state", QOS)
    tension_pub = node.create_publisher(CableTensions, "/cdpr/tension_cmd", QOS)
    chatter_pub = node.create_publisher(String, "/talker/chatter", QOS)
    if args.wait_subscribers:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and any(
            p.get_subscription_count() == 0 for p in (state_pub, tension_pub, chatter_pub)
        ):
            rclpy.spin_once(node, timeout_sec=0.02)
    print("READY", flush=True)
    period = 1.0 / args.rate
    period_ns = int(round(period * 1e9))
    start = time.monotonic()
    k = 0
    while not stop["now"] and (args.count == 0 or k < args.count):
        msg = PlatformState()
        stamp = k * period_ns if args.stamps == "sim" else time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.header.frame_id = "world"
        msg.pose.position.x = float(k)
        msg.pose.orientation.w = 1.0
        state_pub.publish(msg)
        if k % 2 == 0:
            cmd = CableTensions(tension=[float(k), k + 0.5])
            cmd.header = msg.header
            tension_pub.publish(cmd)
        if k % 10 == 0:
            chatter_pub.publish(String(data=f"chatter {k}"))
        k += 1
        delay = start + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    # a finite run: DONE only once every matched subscriber (the recorder) acknowledged all
    # (reliable publishers); an open-ended run may have lost its subscriber (SIGKILL test)
    if args.count:
        for pub in (state_pub, tension_pub, chatter_pub):
            pub.wait_for_all_acked(Duration(seconds=30))
    print(f"DONE {k}", flush=True)
    # keep serving transient-local history until asked to stop
    while not stop["now"] and args.count:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
