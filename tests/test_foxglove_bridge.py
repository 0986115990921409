"""`cdpr foxglove` (issue 15): a live Foxglove WebSocket server bridging the plant's topics, checked
with a real WebSocket client (subprotocol foxglove.sdk.v1) that subscribes and decodes the CDR
payloads twice: with the advertised ros2msg schema alone (rosbags) and with rclpy."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import sys
import time

import pytest
from ros_harness import node_command, processes

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

SUBPROTOCOL = "foxglove.sdk.v1"
WANTED = ("/cdpr/state", "/cdpr/pose")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def connect(url: str, timeout: float):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def collect(url: str, timeout: float, want_messages: int = 20) -> tuple[dict, dict[str, list[bytes]]]:
    """Subscribe to WANTED once advertised; returns ({topic: channel}, {topic: [payload, ...]})."""
    ws = await connect(url, timeout)
    channels: dict[str, dict] = {}
    payloads: dict[str, list[bytes]] = {t: [] for t in WANTED}
    by_subscription: dict[int, str] = {}
    deadline = time.monotonic() + timeout
    try:
        assert ws.subprotocol == SUBPROTOCOL
        while time.monotonic() < deadline and min(len(v) for v in payloads.values()) < want_messages:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    # as a viewer does: a topic advertised again under a new channel id (the server
                    # replaced its channel) is subscribed again under that id
                    new = [
                        c
                        for c in msg["channels"]
                        if c["topic"] in WANTED and channels.get(c["topic"], {}).get("id") != c["id"]
                    ]
                    for c in new:
                        channels[c["topic"]] = c
                        by_subscription[c["id"]] = c["topic"]
                    if new:
                        await ws.send(
                            json.dumps(
                                {
                                    "op": "subscribe",
                                    "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in new],
                                }
                            )
                        )
                continue
            if frame[0] == 0x01:  # MessageData: opcode, uint32 subscription id, uint64 log time, payload
                (sub_id, _log_time) = struct.unpack_from("<IQ", frame, 1)
                if sub_id in by_subscription:
                    payloads[by_subscription[sub_id]].append(bytes(frame[13:]))
    finally:
        await ws.close()
    return channels, payloads


def test_bridge_serves_decodable_state_and_pose(tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from cdpr_msgs.msg import PlatformState

    port = free_port()
    plant = node_command("cdpr_sim.plant_node", {"mode": "realtime", "scenario": "reference"})
    bridge = [sys.executable, "-m", "cdpr_bringup", "foxglove", "--port", str(port)]
    with processes(plant, bridge, log_dir=tmp_path) as procs:
        channels, payloads = asyncio.run(collect(f"ws://127.0.0.1:{port}", timeout=60.0))
        assert all(p.poll() is None for p in procs), (tmp_path / "proc1.log").read_text()
    assert set(channels) == set(WANTED), f"advertised {sorted(channels)}"
    for topic, channel in channels.items():
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
        assert len(payloads[topic]) >= 20, f"{topic}: {len(payloads[topic])} messages"
    state_schema = channels["/cdpr/state"]["schema"]
    assert channels["/cdpr/state"]["schemaName"] == "cdpr_msgs/msg/PlatformState"
    for dependency in (
        "MSG: std_msgs/Header",
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Twist",
        "MSG: builtin_interfaces/Time",
    ):
        assert dependency in state_schema

    # Decoder 1: only the advertised schema text (what Foxglove has), in an empty-ish typestore.
    store = get_typestore(Stores.EMPTY)
    for section in state_schema.split("=" * 80):
        section = section.strip()
        if section.startswith("MSG: "):
            header, _, body = section.partition("\n")
            name = header[5:].strip()
            name = name if "/msg/" in name else name.replace("/", "/msg/")
            store.register(get_types_from_msg(body, name))
        elif section:
            store.register(get_types_from_msg(section, "cdpr_msgs/msg/PlatformState"))
    # Decoder 2: rclpy with the installed types.
    states = {}
    for raw in payloads["/cdpr/state"]:
        a = store.deserialize_cdr(raw, "cdpr_msgs/msg/PlatformState")
        b = deserialize_message(raw, PlatformState)
        assert a.header.frame_id == b.header.frame_id == "world"
        assert (a.pose.position.x, a.pose.position.y, a.pose.position.z) == (
            b.pose.position.x,
            b.pose.position.y,
            b.pose.position.z,
        )
        states[(b.header.stamp.sec, b.header.stamp.nanosec)] = b
    matched = 0
    for raw in payloads["/cdpr/pose"]:
        pose = deserialize_message(raw, PoseStamped)
        state = states.get((pose.header.stamp.sec, pose.header.stamp.nanosec))
        if state is not None:
            assert pose.header.frame_id == "world" and pose.pose == state.pose
            matched += 1
    assert matched >= 5, "pose and state of the same stamp must carry the same pose"
