"""The one time base of the stack: stamps are integer nanoseconds everywhere in cores and nodes.

Seconds appear only inside the math that needs them (a step length dt, a ramp phase); the
conversion is these functions, nowhere else. Sim time starts at 0 (t_k = k * plant period).
"""

from __future__ import annotations

NS_PER_S = 1_000_000_000  # integer: stamps stay exact (hashable keys of the lockstep join)


def ns_to_seconds(stamp_ns: int) -> float:
    """Integer nanoseconds -> seconds (float; only for math and printing)."""
    return stamp_ns / NS_PER_S


def seconds_to_ns(seconds: float) -> int:
    """Seconds -> integer nanoseconds (rounded to the nearest ns)."""
    return int(round(seconds * NS_PER_S))


__all__ = ["NS_PER_S", "ns_to_seconds", "seconds_to_ns"]
