"""Node ``foxglove_bridge`` (``cdpr foxglove [--port 8765]``): a live Foxglove WebSocket server.

Bridges the stack's topics to Foxglove (app or web) without a system ROS: open Foxglove, "Open
connection" -> Foxglove WebSocket -> ``ws://localhost:8765``, and load the layout
``cdpr_bringup/config/foxglove_layout.json`` (3-D panel with ``markers`` and ``pose``, plots of
tensions and bounds, the collision state).

Every topic is subscribed raw (no deserialisation); each gets one foxglove-sdk channel whose
schema is the full ros2msg definition with every dependency appended (the text MCAP files embed,
``====`` separators and ``MSG: pkg/msg/Type`` headers) and whose message encoding is ``cdr``: the
serialized bytes go out as received, Foxglove decodes them with its own CDR reader.

Channels are stable: a topic's channel is created once and never replaced (``channels``: topic ->
channel, ``channel_types``: topic -> the message type it carries). Every wanted topic whose type
the contract fixes (cdpr_common.topics.MESSAGE_TYPES: state, pose, cable_states, ..., markers,
/diagnostics) gets its channel before the server starts listening, so each client receives it in
the advertisement the server sends on connection, before it reads the client's first message; its
subscription to the ROS topic is made when the topic has publishers (with their QoS). A channel
created while a client is connected (topics whose type is only known at runtime: sim/state,
tracker/pose, state_estimate, ``all_topics`` extras) is advertised to it live, and foxglove-sdk
(0.26 source, 0.30.3 wheel) sends that advertisement before it registers the channel for the
client: a client that subscribes at once can be refused ("Unknown channel ID"; measured: 4 to 18 of
200 live channels, docs/notes/s6-suite.md). Such a client has to subscribe again.

Parameters:
- ``host`` (string, "127.0.0.1"): address the server listens on ("0.0.0.0" for other hosts).
- ``port`` (int, 8765): TCP port; 0 lets the OS choose (the port is logged and put on /diagnostics).
- ``topics`` (string[]): topics to bridge, relative names resolve in the node namespace (/cdpr);
  default: the contract topics the recorder records (incl. ``pose``).
- ``all_topics`` (bool, false): also bridge every other topic of the graph.
- ``discovery_period`` (float, s, 0.5): how often the graph is polled for new topics.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType

from cdpr_bringup.orchestration.recorder_node import DEFAULT_TOPICS
from cdpr_bringup.tools.bagio import ensure_type, make_typestore
from cdpr_bringup.tools.topic_tools import adapted_qos, message_class
from cdpr_common import topics as contract
from cdpr_common.node import CdprNode, ConfigError, run_node

DEFAULT_PORT = 8765
BRIDGE_TOPICS = list(DEFAULT_TOPICS)


def ros2msg_schema(typestore: Any, msgtype: str) -> str:
    """Full ros2msg definition of ``msgtype`` ('pkg/msg/Name') with its dependencies appended,
    as MCAP's ros2msg schema encoding (and Foxglove) expect it; ValueError when unknown."""
    if not ensure_type(typestore, msgtype):
        raise ValueError(f"no message definition for '{msgtype}'")
    text, _digest = typestore.generate_msgdef(msgtype, ros_version=2)
    return text


class FoxgloveBridge(CdprNode):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("namespace", "/cdpr")
        super().__init__("foxglove_bridge", **kwargs)
        import foxglove

        self._foxglove = foxglove
        host = str(self.declare("host", "127.0.0.1", "Address the WebSocket server listens on."))
        port = int(self.declare("port", DEFAULT_PORT, "TCP port of the WebSocket server (0 = chosen by the OS)."))
        topics = self.declare(
            "topics", BRIDGE_TOPICS, "Topics to bridge (relative names resolve in the node namespace)."
        )
        self.all_topics = bool(self.declare("all_topics", False, "Also bridge every other topic of the graph."))
        period = self.positive("discovery_period", 0.5, "Period [s] of the graph poll for new topics.")
        if not 0 <= port <= 65535:
            raise ConfigError(f"parameter 'port': {port} is not a TCP port (0..65535)")
        if not isinstance(topics, list) or not all(isinstance(t, str) and t for t in topics):
            raise ConfigError("parameter 'topics': must be a non-empty list of topic names")
        self.wanted = {self.resolve_topic_name(t) for t in topics}
        self.typestore = make_typestore()
        self.channels: dict[str, Any] = {}
        self.channel_types: dict[str, str] = {}
        self._bridged: dict[str, Any] = {}
        self._skipped: set[str] = set()
        fixed = {self.resolve_topic_name(name): msgtype for name, msgtype in contract.MESSAGE_TYPES.items() if msgtype}
        for topic in sorted(self.wanted & fixed.keys()):  # before the server listens: see the module docstring
            self._open_channel(topic, fixed[topic])
        try:
            self.server = foxglove.start_server(name="cdpr", host=host, port=port)
        except Exception as exc:  # re-raised as ConfigError: the SDK raises its own error types (address in use, ...)
            raise ConfigError(f"parameters 'host'/'port': cannot listen on {host}:{port}: {exc}") from exc
        self.port = int(self.server.port)
        self.set_value("url", f"ws://{host}:{self.port}")
        self.create_timer(period, self.discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.start_diagnostics()
        self.discover()
        self.get_logger().info(f"foxglove bridge listening on ws://{host}:{self.port}")

    def discover(self) -> None:
        """Subscribe (raw) every wanted topic that has publishers; open its channel if it has none yet."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._bridged or topic in self._skipped or not types:
                continue
            if topic not in self.wanted and not self.all_topics:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if publishers:
                self._bridge(topic, types[0], adapted_qos(publishers, depth=10))

    def _open_channel(self, topic: str, msgtype: str) -> bool:
        """Create the topic's channel (once; a channel is never replaced); False when the type has
        no definition (the topic is then skipped)."""
        try:
            schema = ros2msg_schema(self.typestore, msgtype)
        except ValueError as exc:
            self._skipped.add(topic)
            self.get_logger().warning(f"not bridging {topic}: {exc}")
            return False
        fox = self._foxglove
        self.channels[topic] = fox.Channel(
            topic, schema=fox.Schema(name=msgtype, encoding="ros2msg", data=schema.encode()), message_encoding="cdr"
        )
        self.channel_types[topic] = msgtype
        self.counters["channels"] = len(self.channels)
        return True

    def _bridge(self, topic: str, msgtype: str, qos: Any) -> None:
        if topic not in self.channels and not self._open_channel(topic, msgtype):
            return
        if self.channel_types[topic] != msgtype:  # the channel stays as advertised; its schema would not decode
            self._skipped.add(topic)
            self.get_logger().warning(
                f"not bridging {topic}: its publishers offer {msgtype}, its channel carries {self.channel_types[topic]}"
            )
            return
        try:
            cls = message_class(msgtype)
        except ValueError as exc:
            self._skipped.add(topic)
            self.get_logger().warning(f"not bridging {topic}: {exc}")
            return
        self._bridged[topic] = self.create_subscription(cls, topic, self._forward(self.channels[topic]), qos, raw=True)

    def _forward(self, channel: Any) -> Callable[[bytes], None]:
        def on_message(raw: bytes) -> None:
            channel.log(bytes(raw), log_time=self.get_clock().now().nanoseconds)
            self.counters["messages"] += 1

        return on_message

    def close(self) -> None:
        """Stop the WebSocket server (called by run_node at shutdown)."""
        server, self.server = getattr(self, "server", None), None
        if server is not None:
            server.stop()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(lambda: FoxgloveBridge(), args))


if __name__ == "__main__":
    main()
