"""Node ``recorder`` (namespace /cdpr): records topics into an MCAP rosbag2 without deserialising.

Parameters
- ``topics`` (string[]): topics to record, resolved relative to the node namespace (remappings
  apply). Default: every topic of docs/design.md §3, including /clock and /diagnostics.
- ``record_all`` (bool, false): also record every other topic that appears in the graph.
- ``output`` (string): bag directory to create; empty = ``cdpr_bag_<UTC date-time>`` in the
  working directory. An existing path is a configuration error (exit status 2).
- ``mode`` (lockstep | realtime): QoS (transient-local subscriptions in lockstep) and time base.
- ``flush_period`` (float, s, 0.5): the pending MCAP chunk is written to disk at least this
  often, so a SIGKILL loses at most about this much data (see cdpr_bringup.tools.bagio).
- ``discovery_period`` (float, s, 0.5): how often the graph is polled for topics whose type is
  only known at runtime.
- ``await_publishers`` (string[], none): lockstep: topics the run's nodes publish (`cdpr run`
  passes them). The ``state`` subscription, the one the lockstep plant counts before step 0, is
  created only once each of these subscriptions has matched a publisher, so every message of the
  run reaches the bag as it is published, not as transient-local history sent to a late match
  (which a node stopped at the end of a short run may not finish: docs/notes/s5-suite.md §3).
- ``start_timeout`` (float, s, 60): lockstep: longest wait for those publishers; then the recorder
  stops with exit status 3 naming the topics without one.

Subscriptions are raw (``raw=True``): the callback gets CDR bytes and writes them as they are.
Topics of the contract whose type is fixed (state, cable_states, ... tension_cmd, sim/*, /clock)
are subscribed at start-up with ``subscriber_qos(mode)``; in lockstep ``state`` comes last (see
``await_publishers``), so the lockstep plant sees the recorder only once it is matched to every
publisher of the run. Other topics (markers, /diagnostics, user topics) are
subscribed when they appear, with reliability/durability matching their publishers.

Timestamps (the bag's log time; cdpr_common.policy.InputPolicy.time_ns, the input policy of every
node):
- realtime: receive time from the node clock (wall clock unless use_sim_time), like
  ``ros2 bag record``.
- lockstep: the stamp carried by the message (std_msgs/Header or builtin_interfaces/Time as the
  first field, read from the CDR bytes), i.e. sim time t_k; a message without a leading stamp
  gets the latest stamp recorded so far (current sim time). Two lockstep runs of one
  configuration then give bags with the same timestamps for every stamped message.
The bag is closed (summary, footer, metadata.yaml) on SIGINT/SIGTERM via ``close()``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile

from cdpr_bringup.tools.bagio import (
    BagError,
    BagWriter,
    cdr_leading_stamp_ns,
    ensure_type,
    leading_stamp,
    make_typestore,
    qos_from_profile,
)
from cdpr_bringup.tools.topic_tools import adapted_qos, message_class
from cdpr_common import topics
from cdpr_common.node import CdprNode, ConfigError, run_node, sensor_subscriber_qos, subscriber_qos
from cdpr_common.policy import InputPolicy
from cdpr_common.topics import STATE

# docs/design.md §3: relative name -> type. None = type decided at runtime (subscribed when seen),
# and so are the topics of topics.SUBSCRIBED_WHEN_PUBLISHED.
CONTRACT_TOPICS: dict[str, str | None] = {
    name: None if name in topics.SUBSCRIBED_WHEN_PUBLISHED else msgtype
    for name, msgtype in topics.MESSAGE_TYPES.items()
}
DEFAULT_TOPICS = list(CONTRACT_TOPICS)
SENSOR_TOPICS = ("state", "cable_states", "pose")
QOS_DEPTH = 1000


class RecorderNode(CdprNode):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("namespace", "/cdpr")
        super().__init__("recorder", **kwargs)
        self.mode = self.declare_mode()
        topics = self.declare(
            "topics", DEFAULT_TOPICS, "Topics to record (relative names resolve in the node namespace)."
        )
        self.record_all = bool(self.declare("record_all", False, "Also record every other topic of the graph."))
        output = self.declare("output", "", "Bag directory to create (must not exist); empty = cdpr_bag_<date-time>.")
        flush_period = self.positive(
            "flush_period", 0.5, "Longest time [s] recorded data stays in memory (SIGKILL loss bound)."
        )
        discovery_period = self.positive(
            "discovery_period", 0.5, "Period [s] of the graph poll for topics with runtime types."
        )
        awaited = [t for t in self.declare("await_publishers", [""], "Lockstep: topics to match before `state`.") if t]
        start_timeout = self.positive("start_timeout", 60.0, "Lockstep: longest wait [s] for await_publishers.")
        if not output:
            output = time.strftime("cdpr_bag_%Y%m%d-%H%M%S", time.gmtime())
        if Path(output).exists():
            raise ConfigError(f"parameter 'output': {output} exists already; choose a new bag directory")
        if not isinstance(topics, list) or not all(isinstance(t, str) and t for t in topics):
            raise ConfigError("parameter 'topics': must be a non-empty list of topic names")

        self.typestore = make_typestore()
        # topic -> fixed type or None (runtime); fully resolved names
        self.wanted: dict[str, str | None] = {}
        contract = {self.resolve_topic_name(name): msgtype for name, msgtype in CONTRACT_TOPICS.items()}
        for name in topics:
            resolved = self.resolve_topic_name(name)
            self.wanted[resolved] = contract.get(resolved)
        try:
            self.writer = BagWriter(
                output,
                self.typestore,
                flush_period=flush_period,
                custom_data={"cdpr.mode": self.mode, "cdpr.recorder": "cdpr_bringup.orchestration.recorder_node"},
            )
        except BagError as exc:
            raise ConfigError(f"parameter 'output': {exc}") from exc
        # log time of a message: lockstep its stamp (unstamped: the newest so far), realtime the node clock
        self.policy = InputPolicy(self.mode, tuple(self.wanted), clock_ns=lambda: self.get_clock().now().nanoseconds)
        self._recorded: dict[str, Any] = {}
        self._unsupported: set[tuple[str, str]] = set()
        self.exit_code, self.finished = 0, False
        state = self.resolve_topic_name(STATE)
        # lockstep: topics of this run's publishers to match before `state` (only those recorded)
        awaited_resolved = {self.resolve_topic_name(t) for t in awaited} & set(self.wanted)
        self._awaited = sorted(awaited_resolved - {state}) if self.policy.lockstep else []
        for topic, msgtype in self.wanted.items():
            if msgtype is not None and not (topic == state and self._awaited):
                self._subscribe_fixed(topic, msgtype)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self._awaited and state in self.wanted:
            self._await_deadline = time.monotonic() + start_timeout
            self._await_timer = self.create_timer(0.05, self._subscribe_state_when_matched, clock=steady)
        self.create_timer(flush_period, self.writer.flush, clock=steady)
        self.create_timer(discovery_period, self.discover, clock=steady)
        self.start_diagnostics()
        self.set_value("output", str(self.writer.path))
        self.discover()
        self.get_logger().info(f"recording {len(self.wanted)} topics ({self.mode}) to {self.writer.path}")

    # ---- subscriptions ------------------------------------------------------------------
    def _subscribe_fixed(self, topic: str, msgtype: str) -> None:
        sensor = topic in {self.resolve_topic_name(t) for t in SENSOR_TOPICS}  # a driver may publish best effort
        self._subscribe(topic, msgtype, (sensor_subscriber_qos if sensor else subscriber_qos)(self.mode, QOS_DEPTH))

    def unmatched(self) -> list[str]:
        """Awaited topics (await_publishers) whose subscription has not matched a publisher yet."""
        return [t for t in self._awaited if t not in self._recorded or self._recorded[t].get_publisher_count() < 1]

    def _subscribe_state_when_matched(self) -> None:
        """Lockstep start barrier, recorder side: ``state`` (counted by the plant) once all are matched."""
        missing = self.unmatched()
        if not missing:
            self._await_timer.cancel()
            state = self.resolve_topic_name(STATE)
            self._subscribe_fixed(state, str(self.wanted[state]))
            self.get_logger().info(f"matched publishers of {len(self._awaited)} topics; subscribed to {state}")
        elif time.monotonic() > self._await_deadline:
            self._await_timer.cancel()
            self.get_logger().error(f"lockstep start timed out: no publisher matched for {', '.join(missing)}")
            self.exit_code, self.finished = 3, True

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> bool:
        if not ensure_type(self.typestore, msgtype):
            if (topic, msgtype) not in self._unsupported:
                self._unsupported.add((topic, msgtype))
                self.get_logger().warning(f"not recording {topic}: no message definition for {msgtype}")
            return False
        try:
            cls = message_class(msgtype)
        except ValueError as exc:
            if (topic, msgtype) not in self._unsupported:
                self._unsupported.add((topic, msgtype))
                self.get_logger().warning(f"not recording {topic}: {exc}")
            return False
        self._recorded[topic] = self.create_subscription(cls, topic, self._callback(topic, msgtype), qos, raw=True)
        self.counters["subscribed"] = len(self._recorded)
        return True

    def discover(self) -> None:
        """Subscribe to wanted topics of runtime type (with record_all, any) that appeared with a type."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or not types or self.wanted.get(topic) is not None:
                continue  # fixed types are subscribed by __init__ (lockstep `state`: after await_publishers)
            if topic not in self.wanted and not self.record_all:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            msgtype = self.wanted.get(topic) or types[0]
            self._subscribe(topic, msgtype, adapted_qos(publishers))

    def _callback(self, topic: str, msgtype: str) -> Callable[[bytes], None]:
        stamped = self.policy.lockstep and leading_stamp(self.typestore, msgtype)  # realtime: receive time
        first = {"pending": True}

        def on_message(raw: bytes) -> None:
            stamp = None
            if stamped:
                try:
                    stamp = cdr_leading_stamp_ns(raw)
                except ValueError:
                    self.reject("short_message", topic)
                    return
            t_ns = self.policy.time_ns(stamp)
            if first["pending"]:  # the publishers' QoS into the bag metadata, as rosbag2 does
                first["pending"] = False
                offered = [qos_from_profile(p.qos_profile) for p in self.get_publishers_info_by_topic(topic)]
                self.writer.add_topic(topic, msgtype, offered)
            self.writer.write(topic, msgtype, t_ns, raw)
            self.counters["messages"] += 1

        return on_message

    def close(self) -> None:
        """Write the bag's summary and metadata.yaml (called by run_node at shutdown)."""
        if not self.writer.closed:
            self.writer.close()
            counts = ", ".join(f"{t}: {n}" for (t, _), n in sorted(self.writer.counts.items()))
            print(
                f"[recorder] wrote {self.writer.message_count} messages to {self.writer.path} ({counts})",
                file=sys.stderr,
                flush=True,
            )


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(lambda: RecorderNode(), args))


if __name__ == "__main__":
    main()
