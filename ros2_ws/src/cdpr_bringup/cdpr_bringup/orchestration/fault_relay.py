"""Node ``fault_relay`` (namespace /cdpr): republishes a topic with injected transport faults.

Placed between two nodes by remapping, e.g. the allocator publishes ``tension_cmd_raw``
(``-r tension_cmd:=tension_cmd_raw``) and the relay forwards it to ``tension_cmd``:

    python -m cdpr_bringup.orchestration.fault_relay --ros-args -p in_topic:=tension_cmd_raw \
        -p out_topic:=tension_cmd -p type:=cdpr_msgs/msg/CableTensions -p drop:=5.0 -p delay_ms:=10.0

Messages are relayed raw (serialized bytes, no deserialization). Per received message, in this
order and with one seeded random draw each (the same seed gives the same fault sequence):
- drop (percent): the message is discarded;
- reorder (percent): the message is held back and sent right after the next one (adjacent
  swap); a held message is released alone after ``reorder_timeout_ms`` if nothing follows;
- duplicate (percent): the message is sent twice;
- delay_ms: every output is sent delay_ms after its input arrived (a sender thread; 0 = sent
  from the callback at once).
Parameters: in_topic, out_topic (relative names resolve in the node namespace), type
('pkg/msg/Name'), drop, delay_ms, duplicate, reorder (these four may be changed at runtime,
e.g. by a SetParameters call), seed, reorder_timeout_ms (100), mode (realtime: volatile
subscription; lockstep: transient-local). QoS: reliable, depth 1000.
Counters (in, out, dropped, duplicated, reordered) are reported on /diagnostics.
Several relays in one graph need distinct node names: ``-r __node:=relay_state``.
"""

from __future__ import annotations

import heapq
import itertools
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cdpr_common.node import MODES, CdprNode, ConfigError, publisher_qos, run_node, subscriber_qos


# ---- pure core (no rclpy) -----------------------------------------------------------------------
@dataclass(frozen=True)
class FaultLevels:
    """Fault levels: percentages in [0, 100], delay [s] >= 0."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: float = 0.0

    def validate(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 100.0:
                raise ConfigError(f"parameter '{name}': must be a percentage in [0, 100], got {value}")
        if not self.delay >= 0.0:
            raise ConfigError(f"parameter 'delay_ms': must be >= 0, got {self.delay * 1e3}")


@dataclass
class FaultInjector:
    """Decides, per input, which items leave and when: feed(item, now) -> [(due_time, item)]."""

    levels: FaultLevels
    seed: int = 0
    counts: dict[str, int] = field(
        default_factory=lambda: {k: 0 for k in ("in", "out", "dropped", "duplicated", "reordered")}
    )

    def __post_init__(self) -> None:
        self.levels.validate()
        self.rng = np.random.default_rng(self.seed)
        self.held: Any = None
        self.held_since = 0.0

    def feed(self, item: Any, now: float) -> list[tuple[float, Any]]:
        drop, reorder, duplicate = self.rng.random(3) * 100.0  # always three draws: a stable sequence
        self.counts["in"] += 1
        if drop < self.levels.drop:
            self.counts["dropped"] += 1
            return []
        items = [item, item] if duplicate < self.levels.duplicate else [item]
        if len(items) == 2:
            self.counts["duplicated"] += 1
        if self.held is None and reorder < self.levels.reorder:
            self.held, self.held_since = items, now
            self.counts["reordered"] += 1
            return []
        if self.held is not None:
            items, self.held = items + self.held, None
        return self._out(items, now)

    def release_held(self, now: float, timeout: float) -> list[tuple[float, Any]]:
        """Outputs of a held item older than `timeout` [s] (nothing followed it)."""
        if self.held is None or now - self.held_since < timeout:
            return []
        items, self.held = self.held, None
        return self._out(items, now)

    def _out(self, items: list[Any], now: float) -> list[tuple[float, Any]]:
        self.counts["out"] += len(items)
        return [(now + self.levels.delay, i) for i in items]


class DelayedSender:
    """Sends (due_time, payload) items at their due time (monotonic clock) from one thread."""

    def __init__(self, send) -> None:
        self.send = send
        self.queue: list[tuple[float, int, Any]] = []
        self.order = itertools.count()
        self.cv = threading.Condition()
        self.stopped = False
        self.thread = threading.Thread(target=self._run, name="fault_relay_sender", daemon=True)
        self.thread.start()

    def put(self, due: float, payload: Any) -> None:
        with self.cv:
            heapq.heappush(self.queue, (due, next(self.order), payload))
            self.cv.notify()

    def _run(self) -> None:
        while True:
            with self.cv:
                while not self.stopped and (not self.queue or self.queue[0][0] > time.monotonic()):
                    self.cv.wait(None if not self.queue else max(0.0, self.queue[0][0] - time.monotonic()))
                if self.stopped:
                    return
                _, _, payload = heapq.heappop(self.queue)
            self.send(payload)

    def stop(self) -> None:
        with self.cv:
            self.stopped = True
            self.cv.notify()
        self.thread.join(timeout=1.0)


# ---- node ----------------------------------------------------------------------------------------
class FaultRelayNode(CdprNode):
    def __init__(self) -> None:
        super().__init__("fault_relay", namespace="/cdpr")
        from rclpy.clock import Clock, ClockType

        from ..tools.topic_tools import message_class

        in_topic = self.declare("in_topic", "", "Topic to relay from (relative names resolve in the namespace).")
        out_topic = self.declare("out_topic", "", "Topic to republish on.")
        msgtype = self.declare("type", "", "Message type of both topics, 'pkg/msg/Name'.")
        levels = FaultLevels(
            drop=float(self.declare("drop", 0.0, "Percentage of messages dropped.", read_only=False)),
            duplicate=float(self.declare("duplicate", 0.0, "Percentage of messages sent twice.", read_only=False)),
            reorder=float(
                self.declare("reorder", 0.0, "Percentage of messages swapped with the next one.", read_only=False)
            ),
            delay=float(self.declare("delay_ms", 0.0, "Delay of every message [ms].", read_only=False)) * 1e-3,
        )
        seed = int(self.declare("seed", 0, "Seed of the fault sequence."))
        self.reorder_timeout = (
            float(self.declare("reorder_timeout_ms", 100.0, "Release a held message after [ms].")) * 1e-3
        )
        mode = self.declare("mode", "realtime", "QoS: realtime (volatile subscription) or lockstep (transient-local).")
        if mode not in MODES:
            raise ConfigError(f"parameter 'mode': must be one of {', '.join(MODES)}, got '{mode}'")
        if not in_topic or not out_topic:
            raise ConfigError(
                "parameters 'in_topic' and 'out_topic': both required (e.g. tension_cmd_raw, tension_cmd)"
            )
        if self.resolve_topic_name(in_topic) == self.resolve_topic_name(out_topic):
            raise ConfigError(f"parameters 'in_topic'/'out_topic': must differ, both are {in_topic}")
        try:
            cls = message_class(msgtype)
        except ValueError as exc:
            raise ConfigError(f"parameter 'type': {exc}") from None
        self.injector = FaultInjector(levels, seed)
        self.lock = threading.Lock()
        self.pub = self.create_publisher(cls, out_topic, publisher_qos())
        self.create_subscription(cls, in_topic, self.on_message, subscriber_qos(mode), raw=True)
        self.sender: DelayedSender | None = None
        self.set_levels(levels)
        self.create_timer(
            max(self.reorder_timeout / 4, 0.005), self.on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.add_on_set_parameters_callback(self.on_parameters)
        self.start_diagnostics()
        self.get_logger().info(
            f"relaying {self.resolve_topic_name(in_topic)} -> {self.resolve_topic_name(out_topic)} "
            f"[{msgtype}]: drop {levels.drop}%, duplicate {levels.duplicate}%, reorder "
            f"{levels.reorder}%, delay {levels.delay * 1e3:g} ms, seed {seed}"
        )

    def set_levels(self, levels: FaultLevels) -> None:
        """New fault levels (same random sequence); a sender thread once a delay is asked for."""
        levels.validate()
        with self.lock:
            self.injector.levels = levels
        if levels.delay > 0 and self.sender is None:
            self.sender = DelayedSender(self.pub.publish)
        for key, value in (
            ("drop", levels.drop),
            ("duplicate", levels.duplicate),
            ("reorder", levels.reorder),
            ("delay_ms", levels.delay * 1e3),
        ):
            self.set_value(f"level.{key}", f"{value:g}")

    def on_parameters(self, params):
        """drop, duplicate, reorder and delay_ms may change at runtime (ros2 param set)."""
        from dataclasses import replace

        from rcl_interfaces.msg import SetParametersResult

        changes = {}
        for param in params:
            if param.name in ("drop", "duplicate", "reorder"):
                changes[param.name] = float(param.value)
            elif param.name == "delay_ms":
                changes["delay"] = float(param.value) * 1e-3
        if not changes:
            return SetParametersResult(successful=True)
        try:
            self.set_levels(replace(self.injector.levels, **changes))
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.get_logger().info(f"fault levels now {self.injector.levels}")
        return SetParametersResult(successful=True)

    def on_message(self, raw: bytes) -> None:
        with self.lock:
            outputs = self.injector.feed(raw, time.monotonic())
        self.emit(outputs)

    def on_timer(self) -> None:
        if self.injector.held is None:
            return
        with self.lock:
            outputs = self.injector.release_held(time.monotonic(), self.reorder_timeout)
        self.emit(outputs)

    def emit(self, outputs: list[tuple[float, bytes]]) -> None:
        for due, raw in outputs:
            if self.sender is None or self.injector.levels.delay <= 0:
                self.pub.publish(raw)
            else:
                self.sender.put(due, raw)

    def publish_diagnostics(self) -> None:
        with self.lock:
            for key, value in self.injector.counts.items():
                self.counters[key] = value
        super().publish_diagnostics()

    def close(self) -> None:
        if self.sender is not None:
            self.sender.stop()


def main(args=None) -> None:
    sys.exit(run_node(FaultRelayNode, args))


if __name__ == "__main__":
    main()
