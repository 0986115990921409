"""Lockstep input join (docs/design.md §9): step k is computed only from inputs stamped t_k.

Pure Python (no rclpy): every lockstep node buffers its inputs by exact integer-ns stamp and
computes a step once all inputs of that stamp have arrived, in stamp order.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


class StampJoin:
    """Join of the named inputs by exact stamp.

    `add(name, stamp, value)` buffers a value (None is allowed: a rejected input that still
    completes its step, for nodes that hold their last output) and returns the steps that became
    complete, as (stamp, {name: value}) in stamp order. Inputs stamped at or before the last
    completed step are stale (`is_stale`); buffers keep at most `limit` stamps per input.
    """

    def __init__(self, names: Iterable[str], limit: int = 1000) -> None:
        self.names = tuple(names)
        self.buffers: dict[str, dict[int, Any]] = {name: {} for name in self.names}
        self.limit = limit
        self.last_stamp = -1

    def is_stale(self, stamp: int) -> bool:
        """True when `stamp` [ns] is not after the last completed step."""
        return stamp <= self.last_stamp

    def add(self, name: str, stamp: int, value: Any) -> list[tuple[int, dict[str, Any]]]:
        buffer = self.buffers[name]
        buffer[stamp] = value
        if len(buffer) > self.limit:
            del buffer[min(buffer)]
        # only the stamp just added can have become complete (an earlier complete stamp was
        # returned when its last input arrived), so one membership test per input decides
        buffers = self.buffers
        for b in buffers.values():
            if stamp not in b:
                return []
        steps = [(stamp, {n: b.pop(stamp) for n, b in buffers.items()})]
        self.last_stamp = stamp
        for b in buffers.values():
            if b:
                for old in [s for s in b if s <= stamp]:
                    del b[old]
        return steps
