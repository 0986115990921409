"""cdpr_common.cdr.state_from_cdr against rclpy's own serialization of PlatformState."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from cdpr_common.cdr import state_from_cdr
from cdpr_common.messages import InvalidMessage, state_from_msg, state_to_msg, stamp_to_ns
from cdpr_msgs.msg import PlatformState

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
    with pytest.raises(InvalidMessage, match="^state: non-finite"):
        state_from_cdr(serialize_message(state_to_msg(x, 1)))
    good = serialize_message(state_to_msg(np.zeros(12), 1))
    with pytest.raises(InvalidMessage, match="truncated"):
        state_from_cdr(good[:-8])
    with pytest.raises(InvalidMessage, match="encapsulation"):
        state_from_cdr(b"\x07\x07" + good[2:])
