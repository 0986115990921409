"""A test peer's view of a realtime plant node over DDS: the stamps of its /cdpr/state, its
/diagnostics key/values (with the status level) and a 50 Hz command stream into /cdpr/tension_cmd."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from cdpr_common.messages import stamp_to_ns, tensions_to_msg
from cdpr_common.node import publisher_qos, subscriber_qos
from cdpr_msgs.msg import CableTensions, PlatformState

COMMAND_PERIOD_S = 0.02  # a 50 Hz controller


class PlantProbe:
    """Subscribes to the plant's state and diagnostics (status `status_name`) on `node`."""

    def __init__(self, node: Node, executor: SingleThreadedExecutor, status_name: str = "/cdpr/plant") -> None:
        self.executor = executor
        self.state_stamps: list[int] = []  # [ns], in arrival order
        self.diags: list[dict] = []  # one dict per status report: key -> value, "_level" -> level
        node.create_subscription(
            PlatformState,
            "/cdpr/state",
            lambda m: self.state_stamps.append(stamp_to_ns(m.header.stamp)),
            subscriber_qos("realtime"),
        )
        node.create_subscription(
            DiagnosticArray,
            "/diagnostics",
            lambda m: self.diags.extend(
                {kv.key: kv.value for kv in s.values} | {"_level": s.level} for s in m.status if s.name == status_name
            ),
            50,
        )
        self.commands = node.create_publisher(CableTensions, "/cdpr/tension_cmd", publisher_qos())

    def latest(self, key: str) -> str | None:
        """The newest reported value of diagnostics `key`, None before the first report of it."""
        return next((d[key] for d in reversed(self.diags) if key in d), None)

    def stream(self, seconds: float, tensions: np.ndarray, stamp_of: Callable[[], int] | None = None) -> int:
        """Publish `tensions` [N] every 20 ms for `seconds` [s] (while spinning), stamped with
        stamp_of() [ns] or, by default, the newest state's stamp (the fresh command of a
        controller); returns how many were published."""
        stamp_of = stamp_of or (lambda: self.state_stamps[-1])
        end, sent, count = time.monotonic() + seconds, 0.0, 0
        while time.monotonic() < end:
            if time.monotonic() - sent >= COMMAND_PERIOD_S:
                self.commands.publish(tensions_to_msg(tensions, stamp_of()))
                sent, count = time.monotonic(), count + 1
            self.executor.spin_once(timeout_sec=0.005)
        return count

    def stream_until(
        self, predicate: Callable[[], bool], tensions: np.ndarray, timeout: float = 20.0, chunk: float = 0.25
    ) -> int:
        """stream() in `chunk` [s] pieces until predicate() holds or `timeout` [s] (generous: the
        plant reports at 1 Hz and a busy machine delays it); returns how many were published."""
        sent, deadline = 0, time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            sent += self.stream(chunk, tensions)
        return sent
