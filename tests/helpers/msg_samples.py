"""Deterministic sample messages for every cdpr_msgs type, and field-by-field comparison.

``sample(cls)`` fills every leaf field with a distinct non-default value (numbers from a running
counter, strings 's<k>', bools True or alternating, sequences of 2..4 elements, fixed arrays at
their size, nested messages recursively). The talker process and the test build the same
samples independently, so a received message can be checked against its expectation.
``compare(expected, actual)`` walks the rclpy field list of ``expected`` and reads the same
names from ``actual`` (an rclpy message, a rosbags typestore object or an mcap_ros2 decoded
object), returning a list of '<path>: expected X, got Y' mismatches.
"""

from __future__ import annotations

import array
import importlib
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
MSG_DIR = REPO / "ros2_ws" / "src" / "cdpr_msgs" / "msg"
_CONSTANT = re.compile(r"^\s*(\w+)\s+([A-Z][A-Z0-9_]*)\s*=\s*([^#\s]+)")


def cdpr_type_names() -> list[str]:
    """Every cdpr_msgs type defined in the source tree: 'cdpr_msgs/msg/<Name>'."""
    return [f"cdpr_msgs/msg/{p.stem}" for p in sorted(MSG_DIR.glob("*.msg"))]


def msg_constants(name: str) -> dict[str, int | float | str]:
    """Constants declared in cdpr_msgs/msg/<Name>.msg (parsed independently of rosidl)."""
    out: dict[str, Any] = {}
    for line in (MSG_DIR / f"{name.rsplit('/', 1)[-1]}.msg").read_text().splitlines():
        match = _CONSTANT.match(line)
        if match:
            kind, key, value = match.groups()
            out[key] = float(value) if kind.startswith("float") else (value if kind == "string" else int(value, 0))
    return out


def load_class(msgtype: str) -> Any:
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class _Counter:
    def __init__(self, start: int) -> None:
        self.k = start

    def next(self) -> int:
        self.k += 1
        return self.k


def _value(slot: Any, counter: _Counter) -> Any:
    from rosidl_parser.definition import (
        AbstractNestedType,
        AbstractString,
        Array,
        BasicType,
        BoundedSequence,
        NamespacedType,
    )

    if isinstance(slot, AbstractNestedType):
        if isinstance(slot, Array):
            size = slot.size
        else:
            size = 2 + counter.k % 3
            if isinstance(slot, BoundedSequence):
                size = min(size, slot.maximum_size)
        inner = slot.value_type
        if isinstance(inner, BasicType) and inner.typename == "boolean":
            counter.next()
            return [i % 2 == 0 for i in range(size)]
        return [_value(inner, counter) for _ in range(size)]
    if isinstance(slot, NamespacedType):
        cls = getattr(importlib.import_module(".".join(slot.namespaces)), slot.name)
        return _fill(cls(), counter)
    if isinstance(slot, AbstractString):
        return f"s{counter.next()}"
    if isinstance(slot, BasicType):
        k = counter.next()
        t = slot.typename
        if t == "boolean":
            return True
        if t in ("double", "float", "long double"):
            return k + 0.25
        if t in ("octet", "uint8", "char", "int8", "byte"):
            return 1 + k % 120
        if t in ("uint32", "int32", "uint16", "int16"):
            return 1000 * k + 7 if t.startswith("uint32") else k + 3
        return 10_000_000 * k + 11
    raise TypeError(f"unsupported slot type {slot!r}")


def _fill(msg: Any, counter: _Counter) -> Any:
    for name, slot in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES):
        value = _value(slot, counter)
        current = getattr(msg, name)
        if isinstance(current, array.array):
            value = array.array(current.typecode, value)
        setattr(msg, name, value)
    return msg


def sample(cls: Any, seed: int = 0) -> Any:
    """A message of ``cls`` with every field set to a distinct non-default value."""
    return _fill(cls(), _Counter(seed * 1000))


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (array.array, tuple)):
        return list(value)
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    return value


def leaves(msg: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(path, value) for every leaf field of an rclpy message (list items of messages indexed)."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        path = f"{prefix}{name}"
        if hasattr(value, "get_fields_and_field_types"):
            yield from leaves(value, path + ".")
        elif isinstance(value, list) and value and hasattr(value[0], "get_fields_and_field_types"):
            for i, item in enumerate(value):
                yield from leaves(item, f"{path}.{i}.")
        else:
            yield path, _plain(value)


def compare(expected: Any, actual: Any, prefix: str = "") -> list[str]:
    """Mismatches between an rclpy message and any object exposing the same field names."""
    problems: list[str] = []
    for name in expected.get_fields_and_field_types():
        path = f"{prefix}{name}"
        if not hasattr(actual, name):
            problems.append(f"{path}: missing")
            continue
        exp, act = getattr(expected, name), getattr(actual, name)
        if hasattr(exp, "get_fields_and_field_types"):
            problems += compare(exp, act, path + ".")
        elif isinstance(exp, list) and exp and hasattr(exp[0], "get_fields_and_field_types"):
            act_list = list(act)
            if len(act_list) != len(exp):
                problems.append(f"{path}: expected {len(exp)} items, got {len(act_list)}")
            for i, (e, a) in enumerate(zip(exp, act_list)):
                problems += compare(e, a, f"{path}.{i}.")
        else:
            e, a = _plain(exp), _plain(act)
            if isinstance(e, list):
                a = list(a) if not isinstance(a, list) else a
            if type(e) is float and isinstance(a, (int, float)):
                a = float(a)
            if e != a:
                problems.append(f"{path}: expected {e!r}, got {a!r}")
    return problems
