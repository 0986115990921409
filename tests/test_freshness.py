"""Pure cores of issue 17: command freshness, the e-stop release check, frame sealing."""

from __future__ import annotations

import math

import pytest

from cdpr_sim.backends import AuthenticationError, FrameOpener, FrameSealer, session_keys
from cdpr_sim.safety import CommandFreshness, release_authorised


def test_only_stamps_of_recently_published_states_are_fresh():
    fresh = CommandFreshness(0.25)
    for k in range(100):  # 100 Hz states, stamps in ns
        fresh.published(k * 10_000_000, k * 0.01)
    now = 0.99
    assert fresh.check(99 * 10_000_000, now) == ""
    assert fresh.check(80 * 10_000_000, now) == ""  # 0.19 s ago
    assert "not the stamp" in fresh.check(70 * 10_000_000, now)  # 0.29 s ago: forgotten
    assert "not the stamp" in fresh.check(4_102_444_800 * 10**9, now)  # 2100
    assert "not the stamp" in fresh.check(0, now) and "not the stamp" in fresh.check(99 * 10_000_000 + 1, now)
    assert "max_command_age" in fresh.check(99 * 10_000_000, now + 0.3)  # still stored, too old by now
    off = CommandFreshness(math.inf)
    off.published(5, 0.0)
    assert off.check(123, 100.0) == ""


def test_release_needs_the_configured_token():
    assert release_authorised(b"secret", "secret")
    assert not release_authorised(b"secret", "secre") and not release_authorised(b"secret", "")
    assert not release_authorised(b"", "")  # no token configured: nothing releases


def test_sealed_frames_open_once_in_order_and_only_with_the_session_key():
    c2s, _ = session_keys(b"token", "a" * 32, "b" * 32)
    other, _ = session_keys(b"token", "a" * 32, "c" * 32)
    sealer, opener = FrameSealer(c2s), FrameOpener(c2s)
    first, second = sealer.seal({"type": "command"}), sealer.seal({"type": "command"})
    assert opener.open(first)["seq"] == 1
    assert opener.open(second)["seq"] == 2
    with pytest.raises(AuthenticationError, match="replayed"):
        opener.open(first)
    with pytest.raises(AuthenticationError, match="mac"):
        FrameOpener(other).open(FrameSealer(c2s).seal({"type": "command"}))
    with pytest.raises(AuthenticationError, match="unauthenticated"):
        opener.open(b'{"type": "command", "seq": 9}')
