"""Pure cores of issue 17: the e-stop release check, frame sealing (command freshness: the plant's
input policy, tests/test_input_policy.py)."""

from __future__ import annotations

import pytest

from cdpr_sim.backends import AuthenticationError, FrameOpener, FrameSealer, session_keys
from cdpr_sim.safety import release_authorised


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
