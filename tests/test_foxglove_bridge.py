"""`cdpr foxglove` (issue 15): a live Foxglove WebSocket server bridging the plant's topics, checked
with a real WebSocket client (subprotocol foxglove.sdk.v1) that subscribes and decodes the CDR
payloads twice: with the advertised ros2msg schema alone (rosbags) and with rclpy. The client connects
before the plant runs (the order in which a live advertisement raced its subscription): the channels
must be advertised on connection and stay the same."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import sys
import time
from contextlib import ExitStack

import pytest
from ros_harness import node_command, processes

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

SUBPROTOCOL = "foxglove.sdk.v1"
WANTED = ("/cdpr/state", "/cdpr/pose", "/cdpr/markers", "/diagnostics")  # every one advertised on connection
WANT_MESSAGES = {"/cdpr/state": 20, "/cdpr/pose": 20, "/cdpr/markers": 3, "/diagnostics": 2}  # 100, 100, 10, 1 Hz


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


async def frames(ws, deadline: float):
    """The server's frames until ``deadline`` (monotonic s): JSON control messages as dicts,
    binary frames as bytes."""
    while time.monotonic() < deadline:
        try:
            frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
        except TimeoutError:
            continue
        yield json.loads(frame) if isinstance(frame, str) else frame


async def collect(
    url: str, start_plant, timeout: float, advertise_timeout: float = 20.0
) -> tuple[dict, dict[str, list[bytes]]]:
    """Connect before any topic has a publisher; WANTED must be advertised then (in the server's
    advertisement on connection: foxglove-sdk registers a channel for a client only after sending
    it a live advertisement, so a subscription sent at once to a live one can be refused). Subscribe
    to them, call ``start_plant()``, and collect payloads (WANT_MESSAGES of each topic). Any refused
    subscription or a WANTED topic advertised again, or unadvertised, fails. Returns
    ({topic: channel}, {topic: [payload, ...]})."""
    ws = await connect(url, timeout)
    channels: dict[str, dict] = {}
    payloads: dict[str, list[bytes]] = {t: [] for t in WANTED}
    by_subscription: dict[int, str] = {}
    try:
        assert ws.subprotocol == SUBPROTOCOL
        async for msg in frames(ws, time.monotonic() + advertise_timeout):
            if isinstance(msg, dict) and msg.get("op") == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"] if c["topic"] in WANTED})
                if set(channels) == set(WANTED):
                    break
        assert set(channels) == set(WANTED), f"advertised on connection, before the plant: {sorted(channels)}"
        by_subscription = {c["id"]: topic for topic, c in channels.items()}
        subscriptions = [{"id": c["id"], "channelId": c["id"]} for c in channels.values()]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        start_plant()
        async for msg in frames(ws, time.monotonic() + timeout):
            if isinstance(msg, dict):
                assert "Unknown channel" not in msg.get("message", ""), msg  # a refused subscription
                for c in msg.get("channels", []) if msg.get("op") == "advertise" else []:
                    assert c["topic"] not in WANTED, (
                        f"{c['topic']} advertised again: {c} (first {channels[c['topic']]})"
                    )
                if msg.get("op") == "unadvertise":
                    assert not set(msg["channelIds"]) & set(by_subscription), f"unadvertised: {msg}"
            elif msg[0] == 0x01:  # MessageData: opcode, uint32 subscription id, uint64 log time, payload
                (sub_id, _log_time) = struct.unpack_from("<IQ", msg, 1)
                if sub_id in by_subscription:
                    payloads[by_subscription[sub_id]].append(bytes(msg[13:]))
                if all(len(payloads[t]) >= n for t, n in WANT_MESSAGES.items()):
                    break
    finally:
        await ws.close()
    return channels, payloads


@pytest.mark.workers  # decodable payloads (readiness waits, no rate or age): first stage
def test_bridge_serves_decodable_state_and_pose(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from visualization_msgs.msg import MarkerArray

    from cdpr_msgs.msg import PlatformState

    port = free_port()
    plant = node_command("cdpr_sim.plant_node", {"mode": "realtime", "scenario": "reference"})
    bridge = [sys.executable, "-m", "cdpr_bringup", "foxglove", "--port", str(port)]
    (tmp_path / "bridge").mkdir()
    (tmp_path / "plant").mkdir()
    with ExitStack() as stack:
        (bridge_proc,) = stack.enter_context(processes(bridge, log_dir=tmp_path / "bridge"))
        started: list = []

        def start_plant() -> None:  # the order that raced before: client connected, then discovery
            started.extend(stack.enter_context(processes(plant, log_dir=tmp_path / "plant")))

        channels, payloads = asyncio.run(collect(f"ws://127.0.0.1:{port}", start_plant, timeout=60.0))
        for proc, log in ((bridge_proc, "bridge"), *((p, "plant") for p in started)):
            assert proc.poll() is None, (tmp_path / log / "proc0.log").read_text()
    assert set(channels) == set(WANTED), f"advertised {sorted(channels)}"
    for topic, channel in channels.items():
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
        assert len(payloads[topic]) >= WANT_MESSAGES[topic], f"{topic}: {len(payloads[topic])} messages"
    assert channels["/cdpr/markers"]["schemaName"] == "visualization_msgs/msg/MarkerArray"
    assert channels["/diagnostics"]["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"
    for raw in payloads["/cdpr/markers"]:  # the plant's frame, cables, platform (and obstacle) markers
        assert {m.header.frame_id for m in deserialize_message(raw, MarkerArray).markers} == {"world"}
    for raw in payloads["/diagnostics"]:  # the stack's nodes (the bridge's own 1 Hz report included)
        statuses = deserialize_message(raw, DiagnosticArray).status
        assert statuses and all(s.hardware_id == "cdpr" and s.name.startswith("/cdpr/") for s in statuses)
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
