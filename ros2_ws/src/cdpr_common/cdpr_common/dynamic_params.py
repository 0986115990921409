"""Parameters that may change while a node runs (``cdpr param set``), validated before they apply.

Only parameters that are safe to change at run time (thresholds, gains read on every tick) are
declared here; every other parameter stays read-only and rclpy refuses a set with "parameter
'NAME' cannot be set because it is read-only". A value that fails its check is refused with the
check's reason (the node keeps the old value); an accepted value is handed to ``apply`` and
reported on /diagnostics as ``param.<name>``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

Check = Callable[[Any], str | None]  # value -> None (valid) or the reason it is not


def positive(value: Any) -> str | None:
    """Check: a positive finite number."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < float(value) < float("inf")
    return None if ok else f"must be a positive number, got {value!r}"


def non_negative(value: Any) -> str | None:
    """Check: a finite number >= 0."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= float(value) < float("inf")
    return None if ok else f"must be a number >= 0, got {value!r}"


def finite_vector(size: int, minimum: float = 0.0, strict: bool = False) -> Check:
    """Check: ``size`` finite numbers, each > minimum (strict) or >= minimum."""

    def check(value: Any) -> str | None:
        try:
            values = [float(v) for v in value]
        except (TypeError, ValueError):
            return f"must be a list of {size} numbers, got {value!r}"
        ok = len(values) == size and all(v == v and abs(v) != float("inf") for v in values)
        ok = ok and all(v > minimum if strict else v >= minimum for v in values)
        return None if ok else f"must be {size} finite numbers {'>' if strict else '>='} {minimum:g}, got {value!r}"

    return check


class DynamicParameters:
    """Dynamic parameters of one node: declare with a check and an apply callback."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self._entries: dict[str, tuple[Check, Callable[[Any], None]]] = {}
        node.add_on_set_parameters_callback(self._on_set)

    def declare(self, name: str, default: Any, description: str, check: Check, apply: Callable[[Any], None]) -> Any:
        """Declare ``name`` (dynamic), validate its start value (ValueError naming it: exit 2 at
        start-up through run_node), apply it and return it."""
        descriptor = ParameterDescriptor(description=f"{description} (dynamic: cdpr param set)", read_only=False)
        self._entries[name] = (check, apply)
        value = self.node.declare_parameter(name, default, descriptor).value
        reason = check(value)
        if reason is not None:
            raise ValueError(f"parameter '{name}': {reason}")
        apply(value)
        self.node.set_value(f"param.{name}", value)
        return value

    def _on_set(self, parameters: list[Any]) -> SetParametersResult:
        for p in parameters:
            entry = self._entries.get(p.name)
            if entry is None:
                continue  # read-only ones are refused by rclpy itself; declare() of others passes here
            reason = entry[0](p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=f"parameter '{p.name}': {reason}")
        for p in parameters:
            entry = self._entries.get(p.name)
            if entry is not None:
                entry[1](p.value)
                self.node.set_value(f"param.{p.name}", p.value)
        return SetParametersResult(successful=True)
