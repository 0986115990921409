"""Talker process for tests/test_msgs_dds.py: publishes one sample of every cdpr_msgs type.

Each type goes on /msgs_dds/<Name> with reliable, transient-local QoS (a late listener still gets
it). Prints 'READY <n>' once everything is published, then spins until stdin closes or the
timeout (argv[1], seconds, default 30) expires.
"""

from __future__ import annotations

import select
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rclpy
from msg_samples import cdpr_type_names, load_class, sample
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def main() -> int:
    timeout = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    rclpy.init()
    node = rclpy.create_node("msgs_dds_talker")
    publishers = []
    for msgtype in cdpr_type_names():
        cls = load_class(msgtype)
        pub = node.create_publisher(cls, f"/msgs_dds/{cls.__name__}", QOS)
        pub.publish(sample(cls))
        publishers.append(pub)
    print(f"READY {len(publishers)}", flush=True)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
            readable, _, _ = select.select([sys.stdin], [], [], 0)
            if readable and not sys.stdin.readline():
                break
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
