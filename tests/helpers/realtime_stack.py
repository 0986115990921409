"""Realtime-mode stack for the process-level reliability tests (issue 7): commands for the nodes
and fault relays, and a Monitor (an rclpy peer) that measures tracking error, command arrivals
and /diagnostics. The tracking error is computed here from `state` and `reference` paired by
exact stamp (independent of the controller's own error field).

Discovery of a newly started participant takes 0.1 s usually but 2-3 s now and then on these
machines, and realtime subscriptions are volatile: what a plant publishes before it is matched
is lost. So a run starts the plant with a long duration, and the measurement window is the
first N seconds after the controller's first reference (its trajectory starts at its first
state), not the plant's start."""

from __future__ import annotations

import math
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

STACK = {
    "collision_detector": "cdpr_collision.detector_node",
    "tension_manager": "cdpr_collision.manager_node",
    "controller": "cdpr_control.controller_node",
    "allocator": "cdpr_control.allocator_node",
}
PLANT = "cdpr_sim.plant_node"
RELAY = "cdpr_bringup.orchestration.fault_relay"


def ros_command(
    module: str, params: dict[str, Any], remaps: Sequence[str] = (), prefix: Sequence[str] = ()
) -> list[str]:
    """`[prefix...] python -m module --ros-args -p k:=v ... -r a:=b ...`."""
    cmd = [*prefix, sys.executable, "-m", module, "--ros-args"]
    for key, value in params.items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        cmd += ["-p", f"{key}:={value}"]
    for remap in remaps:
        cmd += ["-r", remap]
    return cmd


def stack_commands(
    scenario: str = "reference",
    params: dict[str, dict] | None = None,
    remaps: dict[str, Sequence[str]] | None = None,
    prefix: Sequence[str] = (),
) -> list[list[str]]:
    """Collision detector, tension manager, controller and allocator in realtime mode."""
    params, remaps = params or {}, remaps or {}
    return [
        ros_command(
            module, {"mode": "realtime", "scenario": scenario, **params.get(name, {})}, remaps.get(name, ()), prefix
        )
        for name, module in STACK.items()
    ]


def plant_command(
    scenario: str = "reference",
    duration: float = 3.0,
    params: dict | None = None,
    remaps: Sequence[str] = (),
    prefix: Sequence[str] = (),
) -> list[str]:
    base = {
        "mode": "realtime",
        "scenario": scenario,
        "duration": duration,
        "stop_at_end": True,
        "marker_decimation": 1000,
    }
    return ros_command(PLANT, {**base, **(params or {})}, remaps, prefix)


def relay_command(name: str, in_topic: str, out_topic: str, msgtype: str, seed: int = 1, **levels: float) -> list[str]:
    params = {
        "in_topic": in_topic,
        "out_topic": out_topic,
        "type": msgtype,
        "seed": seed,
        **{k: float(v) for k, v in levels.items()},
    }
    return ros_command(RELAY, params, [f"__node:={name}"])


@dataclass
class Monitor:
    """Subscribes the contract topics in /cdpr on `node` and records what it sees."""

    node: Any
    states: dict[int, np.ndarray] = field(default_factory=dict)  # stamp -> position
    references: dict[int, np.ndarray] = field(default_factory=dict)  # stamp -> reference position
    arrivals: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))  # topic -> monotonic times
    diagnostics: dict[str, list[tuple[float, Any]]] = field(default_factory=lambda: defaultdict(list))
    statuses: list[tuple[float, int]] = field(default_factory=list)  # (arrival, qp_status) of controller_status
    command_ages: list[tuple[float, float]] = field(default_factory=list)  # (arrival, now - stamp [s]) of tension_cmd

    def __post_init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped

        from cdpr_common.node import subscriber_qos
        from cdpr_msgs.msg import CableTensions, ControllerStatus, PlatformReference, PlatformState

        qos = subscriber_qos("realtime")  # reliable, volatile, keep-last 1000
        self.node.create_subscription(PlatformState, "/cdpr/state", self._on_state, qos)
        self.node.create_subscription(PlatformReference, "/cdpr/reference", self._on_reference, qos)
        self.node.create_subscription(WrenchStamped, "/cdpr/wrench_cmd", lambda m: self._arrive("wrench_cmd"), qos)
        self.node.create_subscription(CableTensions, "/cdpr/tension_cmd", self._on_tension_cmd, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self.node.create_subscription(ControllerStatus, "/cdpr/controller_status", self._on_status, qos)

    @staticmethod
    def _stamp(msg: Any) -> int:
        return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)

    def _arrive(self, topic: str) -> None:
        self.arrivals[topic].append(time.monotonic())

    def _on_state(self, msg: Any) -> None:
        p = msg.pose.position
        self.states[self._stamp(msg)] = np.array([p.x, p.y, p.z])
        self._arrive("state")

    def _on_reference(self, msg: Any) -> None:
        self.references[self._stamp(msg)] = np.array(msg.pose[:3])

    def _on_tension_cmd(self, msg: Any) -> None:
        self._arrive("tension_cmd")
        self.command_ages.append((time.monotonic(), (time.time_ns() - self._stamp(msg)) * 1e-9))

    def _on_status(self, msg: Any) -> None:
        self.statuses.append((time.monotonic(), int(msg.qp_status)))

    def _on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic()
        for status in msg.status:
            self.diagnostics[status.name].append((now, status))

    def errors_between(self, start_ns: int, end_ns: int) -> np.ndarray:
        """|p_ref - p| [m] at the paired stamps in [start_ns, end_ns)."""
        common = sorted(s for s in set(self.states) & set(self.references) if start_ns <= s < end_ns)
        return np.array([np.linalg.norm(self.references[s] - self.states[s]) for s in common])

    def longest_state_gap(self, start_ns: int, end_ns: int) -> float:
        """Longest interval [s] between consecutive state stamps in [start_ns, end_ns) (a plant
        that missed steps, e.g. starved of CPU, leaves gaps > 10 ms)."""
        stamps = np.array(sorted(s for s in self.states if start_ns <= s < end_ns), dtype=np.int64)
        return float(np.max(np.diff(stamps))) * 1e-9 if stamps.size > 1 else math.inf

    def value_at(self, node_fqn: str, key: str, t: float, default: float = 0.0) -> float:
        """Numeric diagnostics value `key` of the last report of `node_fqn` received before t."""
        value = default
        for arrival, status in self.diagnostics.get(node_fqn, []):
            if arrival > t:
                break
            for kv in status.values:
                if kv.key == key:
                    value = float(kv.value)
        return value

    def tracked_for(self) -> float:
        """Seconds of reference stamps received so far (0 before the controller started)."""
        return (max(self.references) - min(self.references)) * 1e-9 if self.references else 0.0

    def count_after(self, topic: str, t: float) -> int:
        return sum(1 for a in self.arrivals[topic] if a > t)

    def latest_values(self, node_fqn: str) -> dict[str, str]:
        reports = self.diagnostics.get(node_fqn)
        return {kv.key: kv.value for kv in reports[-1][1].values} if reports else {}

    def statuses_since(self, node_fqn: str, t: float) -> list[Any]:
        return [s for a, s in self.diagnostics.get(node_fqn, []) if a > t]


def graph_ready(node: Any, state_subscribers: int = 4) -> bool:
    """The stack's subscriptions of state and its tension_cmd publisher are in the graph."""
    return (
        node.count_subscribers("/cdpr/state") >= state_subscribers
        and node.count_publishers("/cdpr/wrench_cmd") >= 1
        and node.count_subscribers("/cdpr/wrench_cmd") >= 1
    )
