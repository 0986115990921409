"""Readiness of a ROS graph seen from a test peer, messages kept by their header stamp, and the
latest /diagnostics values of a node."""

from __future__ import annotations

from collections.abc import Callable, Mapping, MutableMapping
from typing import Any

from rclpy.node import Node
from rclpy.publisher import Publisher

from cdpr_common.messages import stamp_to_ns


def graph_ready(
    node: Node,
    matched: Mapping[Publisher, int] | None = None,
    subscribers: Mapping[str, int] | None = None,
    publishers: Mapping[str, int] | None = None,
) -> Callable[[], bool]:
    """A predicate for spin_until: each of the peer's publishers is matched to at least n
    subscriptions, and at least n subscribers / publishers exist on each topic (graph)."""

    def ready() -> bool:
        return (
            all(pub.get_subscription_count() >= n for pub, n in (matched or {}).items())
            and all(node.count_subscribers(topic) >= n for topic, n in (subscribers or {}).items())
            and all(node.count_publishers(topic) >= n for topic, n in (publishers or {}).items())
        )

    return ready


def keep_by_stamp(
    node: Node,
    msg_type: type,
    topic: str,
    store: MutableMapping[int, Any],
    qos: Any,
    convert: Callable[[Any], Any] = lambda m: m,
) -> None:
    """Subscribe `topic`: store[header stamp in ns] = convert(message)."""
    node.create_subscription(msg_type, topic, lambda m: store.__setitem__(stamp_to_ns(m.header.stamp), convert(m)), qos)


def diagnostics_values(diags: list, node: str) -> dict[str, str]:
    """The key/values of the latest DiagnosticStatus named `node` in the received DiagnosticArrays
    `diags` ({} when none)."""
    for msg in reversed(diags):
        for status in msg.status:
            if status.name == node:
                return {kv.key: kv.value for kv in status.values}
    return {}
