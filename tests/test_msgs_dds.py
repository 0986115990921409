"""Every cdpr_msgs type crosses DDS between two OS processes with every field intact.

The talker (tests/helpers/msgs_talker.py, its own process) publishes one sample per type, each
field filled with a distinct non-default value; this process subscribes and compares each
received message field by field (arrays, nested messages, sequences of messages) with the
sample rebuilt here. Constants of the received classes are checked against the .msg files
(parsed independently), and the type hash the talker's endpoint advertises against the one the
bag tools compute from the .msg files (what a bag records as type_description_hash).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "helpers"))

from msg_samples import cdpr_type_names, compare, leaves, load_class, msg_constants, sample

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
TIMEOUT_S = 20.0


def test_samples_are_non_default_and_distinct():
    for msgtype in cdpr_type_names():
        cls = load_class(msgtype)
        defaults = dict(leaves(cls()))
        values = list(leaves(sample(cls)))
        assert values, msgtype
        for path, value in values:
            assert defaults.get(path, object()) != value, f"{msgtype}.{path} kept its default"
        scalars = [repr(v) for _, v in values if not isinstance(v, (list, bool))]
        assert len(scalars) == len(set(scalars)), f"{msgtype}: repeated values"


@pytest.mark.ros
def test_every_type_crosses_dds_between_processes():
    talker = subprocess.Popen(
        [sys.executable, str(HERE / "helpers" / "msgs_talker.py"), str(TIMEOUT_S + 10)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("msgs_dds_listener", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received: dict[str, object] = {}
    try:
        names = cdpr_type_names()
        for msgtype in names:
            cls = load_class(msgtype)
            node.create_subscription(
                cls, f"/msgs_dds/{cls.__name__}", lambda msg, t=msgtype: received.setdefault(t, msg), QOS
            )
        deadline = time.monotonic() + TIMEOUT_S
        while len(received) < len(names) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            assert talker.poll() is None, f"talker exited: {talker.stderr.read()}"
        assert sorted(received) == names, f"missing: {sorted(set(names) - set(received))}"

        from cdpr_bringup.tools.bagio import make_typestore

        typestore = make_typestore()
        for msgtype in names:
            cls = load_class(msgtype)
            msg = received[msgtype]
            assert type(msg) is cls
            problems = compare(sample(cls), msg)
            assert not problems, f"{msgtype}: {problems}"
            for key, value in msg_constants(msgtype).items():
                assert getattr(type(msg), key) == value, f"{msgtype}.{key}"
            publishers = node.get_publishers_info_by_topic(f"/msgs_dds/{cls.__name__}")
            assert len(publishers) == 1 and publishers[0].node_name == "msgs_dds_talker"
            assert publishers[0].node_name != node.get_name()
            assert str(publishers[0].topic_type_hash) == typestore.hash_rihs01(msgtype), msgtype
    finally:
        node.destroy_node()
        context.shutdown()
        if talker.poll() is None:
            talker.stdin.close()
            try:
                talker.wait(timeout=5)
            except subprocess.TimeoutExpired:
                talker.kill()
                talker.wait()
