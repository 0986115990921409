"""Drive gateway protocol v2 (issue 17, item 1): against a real drive_emulator process over
localhost TCP, the gateway itself clamps and rate-limits to the robot description, refuses
clients without the token, unauthenticated and replayed frames, a second controller (unless it
asks for a takeover, which the first one sees), and holds the platform when commands stop."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest
from test_backends import HOLD, emulator, wait_for

from cdpr_model.scenario import load_scenario
from cdpr_sim.backends import (
    BackendError,
    FrameOpener,
    FrameSealer,
    SocketBackend,
    check_hello,
    check_server_proof,
    command_frame,
    decode_frame,
    encode_frame,
    hello_frame,
    measurement_from_frame,
    new_nonce,
    session_keys,
)

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

TOKEN = os.environ["CDPR_GATEWAY_TOKEN"].encode()
ROBOT = load_scenario("free").robot


class RawClient:
    """A hand-driven protocol v2 client (what a hostile or careless process can send)."""

    def __init__(self, port: int, token: bytes = TOKEN, takeover: bool = False, auth: bool = True) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.reader = self.sock.makefile("rb")
        self.nonce = new_nonce()
        self.sock.sendall(encode_frame(hello_frame(8, nonce=self.nonce)))
        self.hello = decode_frame(self.reader.readline())
        check_hello(self.hello, 8)
        c2s, s2c = session_keys(token, self.nonce, self.hello["nonce"])
        self.sealer, self.opener = FrameSealer(c2s), FrameOpener(s2c)
        self.sent: list[bytes] = []
        if auth:
            self.send({"type": "auth", "takeover": takeover})
            self.reply = self.opener.open(self.reader.readline())

    def send(self, frame: dict) -> bytes:
        line = self.sealer.seal(frame)
        self.sock.sendall(line)
        self.sent.append(line)
        return line

    def command(self, tensions) -> bytes:
        return self.send(command_frame(0, np.asarray(tensions, dtype=float)))

    def next_frame(self) -> dict:
        return self.opener.open(self.reader.readline())

    def measurement(self):
        frame = self.next_frame()
        assert frame["type"] == "measurement", frame
        return measurement_from_frame(frame, 8)

    def latest_measurement(self, frames: int = 3):
        for _ in range(frames - 1):
            self.measurement()
        return self.measurement()

    def close(self) -> None:
        self.sock.close()


def counters(proc: subprocess.Popen) -> str:
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=10)
    return proc.stderr.read()


def test_a_5000_N_command_is_clamped_and_rate_limited_by_the_gateway_and_the_platform_stays_in_the_frame():
    with emulator() as (proc, port):
        client = RawClient(port)
        assert client.reply["type"] == "granted"
        assert client.hello["limits"]["tension_max"] == ROBOT.tension_max.tolist()
        start = client.measurement()[2].state[0:3]
        previous = client.measurement()[2].tensions
        steps, positions = [], []
        for _ in range(30):  # 0.3 s of 5000 N commands, as in the issue
            client.command(np.full(8, 5000.0))
            _seq, ack, meas = client.measurement()
            if ack:
                steps.append(np.max(np.abs(meas.tensions - previous)))
                assert np.all(meas.tensions <= ROBOT.tension_max + 1e-12)
            previous = meas.tensions
            positions.append(meas.state[0:3])
        assert max(steps) <= 500.0 * 0.01 + 1e-9, f"tension change {max(steps)} N in one period"
        bounds = ROBOT.frame_bounds
        travelled = np.max(np.linalg.norm(np.array(positions) - start, axis=1))
        assert all(np.all(p >= bounds[:, 0]) and np.all(p <= bounds[:, 1]) for p in positions)
        client.close()
        text = counters(proc)
        assert (
            int(re.search(r"(\d+) clamped", text).group(1)) == 30
            and int(re.search(r"(\d+) rate_limited", text).group(1)) > 0
        ), text
        print(f"\n5000 N for 0.3 s: platform moved {travelled:.3f} m (v1: z 0.87 -> 3.94 m)")


def test_a_client_without_the_token_is_refused_and_the_gateway_with_another_token_too():
    with emulator() as (_proc, port):
        with pytest.raises(Exception, match=r"mac|refused|closed"):
            RawClient(port, token=b"wrong-token")
        with pytest.raises(BackendError, match=r"token|proof"):
            SocketBackend(8, port=port, connect_timeout=2.0, token=b"wrong-token").start()
        # a plain (unsealed) v1-style command from a fresh connection is refused and never applied
        sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        reader = sock.makefile("rb")
        sock.sendall(encode_frame(hello_frame(8, nonce=new_nonce())))
        decode_frame(reader.readline())
        sock.sendall(encode_frame(command_frame(1, np.full(8, 5000.0))))
        refusal = json.loads(reader.readline())
        assert "error" in json.dumps(refusal) and reader.readline() == b""  # then the gateway closes
        sock.close()
        # the plant side verifies the gateway: a server without the token fails the proof
        with pytest.raises(Exception, match="proof"):
            check_server_proof(TOKEN, {"nonce": "0" * 32, "proof": "00" * 32}, new_nonce())


def test_replayed_and_tampered_frames_are_refused_and_counted():
    with emulator() as (proc, port):
        client = RawClient(port)
        client.measurement()
        high = HOLD + 3.0
        line = client.command(high)
        assert wait_for(lambda: client.measurement()[1] == client.sealer.seq, 2.0)
        client.command(HOLD)  # back to HOLD
        assert wait_for(lambda: client.measurement()[1] == client.sealer.seq, 2.0)
        client.sock.sendall(line)  # replay of the HOLD + 3 command
        inner = json.loads(json.loads(line)["frame"])
        inner["seq"] = 10_000
        tampered = json.dumps({"frame": json.dumps({**inner, "tensions": [99.0] * 8}), "mac": json.loads(line)["mac"]})
        client.sock.sendall(tampered.encode() + b"\n")
        acks = [client.measurement()[1] for _ in range(5)]
        assert acks[-1] == client.sealer.seq  # still the last valid command (HOLD), not the replay
        for _ in range(10):
            client.command(HOLD)
            _seq, _ack, _meas = client.measurement()
        assert wait_for(lambda: client.measurement()[1] == client.sealer.seq, 2.0)
        np.testing.assert_allclose(client.measurement()[2].tensions, HOLD, atol=1e-9)
        client.close()
        text = counters(proc)
    assert re.search(r"\b1 replayed", text) and re.search(r"\b1 unauthenticated", text), text


def test_one_controller_at_a_time_and_an_explicit_takeover_the_first_one_sees():
    with emulator() as (_proc, port):
        first = RawClient(port)
        assert first.reply["type"] == "granted"
        second = RawClient(port)
        assert second.reply["type"] == "error" and "takeover" in second.reply["message"]
        assert second.reader.readline() == b""  # closed
        first.measurement()  # the first one still controls
        third = RawClient(port, takeover=True)
        assert third.reply["type"] == "granted"
        frames = []
        while True:
            line = first.reader.readline()
            if not line:
                break
            frames.append(first.opener.open(line))
        assert frames[-1]["type"] == "error" and "taken over" in frames[-1]["message"]
        third.measurement()
        for c in (first, second, third):
            c.close()


def test_the_gateway_watchdog_holds_the_platform_when_commands_stop():
    with emulator() as (_proc, port):
        client = RawClient(port)
        for _ in range(10):
            client.command(HOLD + 2.0)
            client.measurement()
        moving = client.measurement()[2]
        assert np.linalg.norm(moving.state[6:12]) > 0.0
        held = None
        for _ in range(100):  # 1 s without commands (watchdog 0.2 s)
            held = client.measurement()[2]
            if np.linalg.norm(held.state[6:12]) == 0.0:
                break
        assert np.linalg.norm(held.state[6:12]) == 0.0 and np.all(held.length_rates == 0.0)
        again = [client.measurement()[2] for _ in range(5)]
        assert all(np.array_equal(m.state, held.state) for m in again)  # frozen at rest
        client.close()


def test_the_emulator_refuses_to_start_without_a_token():
    env = {k: v for k, v in os.environ.items() if k not in ("CDPR_GATEWAY_TOKEN", "CDPR_GATEWAY_TOKEN_FILE")}
    res = subprocess.run(
        [sys.executable, "-m", "cdpr_sim.drive_emulator", "--port", "0", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert res.returncode == 2 and "CDPR_GATEWAY_TOKEN" in res.stderr


def test_the_token_file_is_read(tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text("file-secret\n")
    env = {k: v for k, v in os.environ.items() if k != "CDPR_GATEWAY_TOKEN"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cdpr_sim.drive_emulator",
            "--port",
            "0",
            "--scenario",
            "free",
            "--token-file",
            str(token_file),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=env,
    )
    try:
        port = int(proc.stdout.readline().rsplit(":", 1)[1])
        backend = SocketBackend(8, port=port, token=b"file-secret")
        backend.start()
        assert backend.read() is not None
        backend.stop()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
