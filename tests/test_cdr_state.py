"""cdpr_common.cdr.state_from_cdr against rclpy's own serialization of PlatformState."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from cdpr_common.cdr import state_from_cdr
from cdpr_common.messages import InvalidMessage, bounds_to_msg, stamp_to_ns, state_from_msg, state_to_msg
from cdpr_msgs.msg import PlatformState, TensionBounds

RNG = np.random.default_rng(11)


@pytest.mark.parametrize("frame_id", ["", "w", "world", "abcdefg", "a_much_longer_frame_name_x"])
def test_matches_rclpy_deserialization_bit_for_bit(frame_id):
    for _ in range(20):
        x = RNG.normal(size=12) * np.array([1, 1, 1, 0.3, 0.3, 3, 1, 1, 1, 1, 1, 1])
        stamp = int(RNG.integers(0, 2**40))
        raw = serialize_message(state_to_msg(x, stamp, frame_id))
        reference = deserialize_message(raw, PlatformState)
        got_stamp, got = state_from_cdr(raw)
        assert got_stamp == stamp_to_ns(reference.header.stamp) == stamp
        assert got.tobytes() == state_from_msg(reference).tobytes()


def test_rejects_non_finite_and_truncated_messages():
    x = np.zeros(12)
    x[4] = float("nan")
    with pytest.raises(InvalidMessage, match=r"^state: non-finite"):
        state_from_cdr(serialize_message(state_to_msg(x, 1)))
    good = serialize_message(state_to_msg(np.zeros(12), 1))
    with pytest.raises(InvalidMessage, match="truncated"):
        state_from_cdr(good[:-8])
    with pytest.raises(InvalidMessage, match="encapsulation"):
        state_from_cdr(b"\x07\x07" + good[2:])


def test_stamp_is_readable_when_the_values_are_rejected():
    """A node counts a rejected state and (lockstep) still completes its step: the stamp must come
    out of the bytes even when the values are non-finite, and equal stamp_to_ns of the message."""
    from cdpr_common.cdr import state_stamp_from_cdr

    x = np.zeros(12)
    x[7] = float("inf")
    for stamp in (0, 1, 10_000_000, 2**40 + 7):
        raw = serialize_message(state_to_msg(x, stamp, "world"))
        assert state_stamp_from_cdr(raw) == stamp_to_ns(deserialize_message(raw, PlatformState).header.stamp) == stamp
        with pytest.raises(InvalidMessage, match=r"^state: non-finite"):
            state_from_cdr(raw)
    msg = PlatformState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = -3, 1_999_999_999  # fuzzed stamps: what stamp_to_ns gives
    assert state_stamp_from_cdr(serialize_message(msg)) == stamp_to_ns(msg.header.stamp)
    with pytest.raises(InvalidMessage, match="encapsulation or truncated"):
        state_stamp_from_cdr(serialize_message(msg)[:10])


def _verdict(convert, *args):
    """('ok', bytes of the result) or ('rejected', message) of a conversion."""
    try:
        lower, upper = convert(*args)
    except InvalidMessage as exc:
        return "rejected", str(exc)
    return "ok", lower.tobytes() + upper.tobytes()


def _random_bounds(rng) -> TensionBounds:
    msg = TensionBounds()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(-5, 2**31 - 1)), int(rng.integers(0, 2**32 - 1))
    msg.header.frame_id = "w" * int(rng.integers(0, 12))
    sizes = [8 if rng.random() < 0.6 else int(rng.integers(0, 11)) for _ in range(3)]
    values = [rng.uniform(0.0, 400.0, n) for n in sizes]
    values[0] = values[0] * 0.2  # lower mostly below upper
    for arr in values:
        if arr.size and rng.random() < 0.2:
            arr[rng.integers(arr.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e300])
    msg.lower, msg.upper = values[0].tolist(), values[1].tolist()
    msg.upper_held = [] if rng.random() < 0.4 else values[2].tolist()
    msg.cable, msg.phase = int(rng.integers(0, 256)), int(rng.integers(0, 256))
    msg.schedule, msg.feasible_limit = float(rng.normal()), float(rng.normal())
    msg.limited_by_feasibility = bool(rng.random() < 0.5)
    return msg


def test_bounds_decode_equals_rclpy_deserialization_and_rejects_the_same():
    """bounds_from_cdr(raw) against bounds_from_msg(deserialize_message(raw)): every field size
    0..10 (the empty sequences shift the alignment), NaN / inf / huge, lower > upper, held > upper;
    the same values bit for bit or the same rejection message, and the same stamp."""
    from cdpr_common.cdr import bounds_from_cdr
    from cdpr_common.messages import bounds_from_msg

    rng = np.random.default_rng(5)
    verdicts = set()
    for _ in range(600):
        raw = serialize_message(_random_bounds(rng))
        reference = deserialize_message(raw, TensionBounds)
        expected = _verdict(bounds_from_msg, reference, 8)
        got = _verdict(lambda r, m: bounds_from_cdr(r, m)[1], raw, 8)
        assert got == expected
        if expected[0] == "ok":
            assert bounds_from_cdr(raw, 8)[0] == stamp_to_ns(reference.header.stamp)
        verdicts.add(expected[1].split(":")[-1].split(" ")[1] if expected[0] == "rejected" else "ok")
    assert {"ok", "expected", "non-finite", "implausible", "lower", "upper_held"} <= verdicts, verdicts
    good = serialize_message(bounds_to_msg(np.zeros(8), np.ones(8), 3, 0, 0, 0.0, upper_held=np.ones(8)))
    assert _verdict(lambda r: bounds_from_cdr(r, 8)[1], good)[0] == "ok"
    for cut in (2, 10, 30, 80, len(good) - 1):
        with pytest.raises(InvalidMessage, match=r"^tension_bounds.*truncated"):
            bounds_from_cdr(good[:cut], 8)


def test_wrench_decode_equals_rclpy_deserialization_and_rejects_the_same():
    """wrench_from_cdr(raw) against wrench_from_msg(deserialize_message(raw).wrench, 'wrench_cmd.wrench')
    (what the allocator did): frame ids of every length mod 8, NaN / inf / huge; same values bit for
    bit or the same rejection message; truncated or unknown encodings rejected."""
    from geometry_msgs.msg import WrenchStamped

    from cdpr_common.cdr import wrench_from_cdr
    from cdpr_common.messages import wrench_from_msg, wrench_stamped_to_msg

    def verdict(convert, raw):
        try:
            return "ok", convert(raw)[1].tobytes()
        except InvalidMessage as exc:
            return "rejected", str(exc)

    def reference_of(raw):
        return deserialize_message(raw, WrenchStamped)

    rng = np.random.default_rng(3)
    verdicts = set()
    for i in range(300):
        wrench = rng.normal(size=6) * 50.0
        if rng.random() < 0.3:
            wrench[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf, 1e300])
        raw = serialize_message(wrench_stamped_to_msg(wrench, int(rng.integers(0, 2**40)), "f" * (i % 9)))
        reference = reference_of(raw)
        expected = verdict(lambda r: (0, wrench_from_msg(reference_of(r).wrench, "wrench_cmd.wrench")), raw)
        assert verdict(wrench_from_cdr, raw) == expected
        if expected[0] == "ok":
            assert wrench_from_cdr(raw)[0] == stamp_to_ns(reference.header.stamp)
        verdicts.add(expected[0] if expected[0] == "ok" else expected[1].split(": ")[1].split(" ")[0])
    assert verdicts == {"ok", "non-finite", "implausible"}, verdicts
    good = serialize_message(wrench_stamped_to_msg(np.ones(6), 5))
    for cut in (3, 12, len(good) - 1):
        with pytest.raises(InvalidMessage, match=r"^wrench_cmd: .*truncated"):
            wrench_from_cdr(good[:cut])
