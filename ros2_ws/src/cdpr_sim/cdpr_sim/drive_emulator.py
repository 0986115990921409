"""drive_emulator: a stand-in for the CRAFT drive gateway (tests, docs, bench).

Runs the PlantSimulator physics in real time at the scenario's plant rate (100 Hz) and serves the
drive gateway protocol v2 of cdpr_sim.backends (newline-delimited JSON over TCP, shared-secret
handshake, HMAC-SHA256-sealed frames with sequence numbers) to one controlling plant at a time:
each accepted command is clipped to the robot description's [tension_min, tension_max] and
applied from the next period on (zero-order hold), its change limited to max_tension_rate per
second; every period one measurement frame is sent to the controller. Before the first command,
after the controlling client is lost and when no valid command arrived for watchdog_timeout s,
the winch brakes are engaged: the platform is frozen at rest where it is (the physics is not
integrated; the reported tensions are the static hold of that pose). A second client is refused
unless it asks for a takeover (the first one is told and closed). Unauthenticated, replayed and
malformed frames are refused and counted. SIGINT / SIGTERM stop it cleanly (exit status 0).

    CDPR_GATEWAY_TOKEN=secret drive_emulator --port 47100 --scenario free
    python -m cdpr_sim.drive_emulator --port 0 --scenario reference --token-file ~/.cdpr/token   # 0 = any free port

It prints `drive_emulator listening on HOST:PORT` (flushed) once it accepts connections; without a
token it exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import selectors
import signal
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, TextIO

import numpy as np

from cdpr_model.scenario import load_scenario
from cdpr_model.types import pose

from .backends import (
    MAX_FRAME_BYTES,
    AuthenticationError,
    BackendError,
    FrameOpener,
    FrameSealer,
    ProtocolError,
    check_hello,
    command_from_frame,
    decode_frame,
    encode_frame,
    hello_frame,
    load_token,
    measurement_frame,
    new_nonce,
    server_proof,
    session_keys,
)
from .simulator import Measurement, PlantConfig, PlantSimulator, plant_config_from_dict


class _Client:
    def __init__(self, sock: socket.socket, address: tuple[str, int]) -> None:
        self.sock = sock
        self.address = address
        self.buffer = b""
        self.greeted = False
        self.commanded = False
        self.sealer: FrameSealer | None = None
        self.opener: FrameOpener | None = None
        self.connected_at = time.monotonic()

    @property
    def name(self) -> str:
        return f"{self.address[0]}:{self.address[1]}"


class DriveEmulator:
    """The drives of one robot behind a TCP socket; call serve() (blocks until stop()).

    token: the shared secret of protocol v2; max_tension_rate [N/s] (inf = no limit) and
    watchdog_timeout [s] (inf = off) are the gateway's own limits; tension bounds come from the
    scenario's robot description. handshake_timeout [s]: a connection that has not authenticated
    by then is closed.
    """

    def __init__(
        self,
        scenario_name: str,
        host: str = "127.0.0.1",
        port: int = 0,
        config: PlantConfig = PlantConfig(),
        log: TextIO = sys.stderr,
        token: bytes = b"",
        max_tension_rate: float = 500.0,
        watchdog_timeout: float = 0.2,
        handshake_timeout: float = 2.0,
        max_pending: int = 4,
    ) -> None:
        if not token:
            raise ValueError("drive gateway token is empty")
        self.scenario = load_scenario(scenario_name)
        self.sim = PlantSimulator(self.scenario, config)
        self.m = self.scenario.robot.cable_count
        self.period = self.scenario.plant_period
        self.token = token
        self.tension_min, self.tension_max = self.scenario.robot.tension_min, self.scenario.robot.tension_max
        self.max_tension_rate = float(max_tension_rate)
        self.watchdog_timeout = float(watchdog_timeout)
        self.handshake_timeout = float(handshake_timeout)
        self.max_pending = int(max_pending)
        self.command = self.sim.hold_tensions()
        self.applied = self.command.copy()
        self.ack = 0
        self.braked = True
        self.brake_tensions = self.command.copy()
        self.last_command_time = -math.inf
        self.tick = 0
        self.running = True
        self.log = log
        self.counts = {
            "commands": 0,
            "malformed": 0,
            "clients": 0,
            "overruns": 0,
            "clamped": 0,
            "rate_limited": 0,
            "unauthenticated": 0,
            "replayed": 0,
            "refused_clients": 0,
            "takeovers": 0,
            "watchdog_holds": 0,
        }
        self.selector = selectors.DefaultSelector()
        self.server = socket.create_server((host, port))
        self.server.setblocking(False)
        self.selector.register(self.server, selectors.EVENT_READ)
        self.client: _Client | None = None  # the controlling (authenticated) client
        self.pending: list[_Client] = []  # connected, not yet authenticated

    @property
    def address(self) -> tuple[str, int]:
        host, port = self.server.getsockname()[:2]
        return str(host), int(port)

    def stop(self) -> None:
        self.running = False

    # ---- connections --------------------------------------------------------------------
    def _say(self, text: str) -> None:
        print(f"drive_emulator: {text}", file=self.log, flush=True)

    def _accept(self) -> None:
        sock, address = self.server.accept()
        if len(self.pending) >= self.max_pending:
            sock.close()
            self.counts["refused_clients"] += 1
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, address)
        self.pending.append(client)
        self.selector.register(sock, selectors.EVENT_READ, client)
        self._say(f"client {client.name} connected")

    def _close(self, client: _Client, reason: str) -> None:
        if client is self.client:
            self.client = None
            self._engage_brakes()
            reason += "; brakes engaged"
        elif client in self.pending:
            self.pending.remove(client)
        else:
            return
        self.selector.unregister(client.sock)
        client.sock.close()
        self._say(f"client {client.name} lost ({reason})")

    def _drop(self, reason: str) -> None:
        if self.client is not None:
            self._close(self.client, reason)

    def _send(self, client: _Client, frame: dict[str, Any], sealed: bool = True) -> None:
        try:
            client.sock.sendall(client.sealer.seal(frame) if sealed and client.sealer else encode_frame(frame))
        except (BlockingIOError, InterruptedError):
            self._close(client, "send buffer full")
        except OSError as exc:
            self._close(client, f"send failed: {exc}")

    def _refuse(self, client: _Client, message: str) -> None:
        self.counts["refused_clients"] += 1
        self._send(client, {"type": "error", "message": message}, sealed=client.sealer is not None)
        self._close(client, f"refused: {message}")

    def _receive(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._close(client, f"receive failed: {exc}")
            return
        if not data:
            self._close(client, "closed by the client")
            return
        client.buffer += data
        while self._is_open(client) and b"\n" in client.buffer:
            line, client.buffer = client.buffer.split(b"\n", 1)
            self._handle(client, line)
        if self._is_open(client) and len(client.buffer) > MAX_FRAME_BYTES:
            self._close(client, "frame too long")

    def _is_open(self, client: _Client) -> bool:
        return client is self.client or client in self.pending

    def _handle(self, client: _Client, line: bytes) -> None:
        if not client.greeted:
            self._hello(client, line)
            return
        try:
            assert client.opener is not None  # (narrowing: set by the greeting)
            frame = client.opener.open(line)
        except AuthenticationError as exc:
            self.counts["replayed" if "replayed" in str(exc) else "unauthenticated"] += 1
            if client is not self.client:
                self._refuse(client, str(exc))
            return
        except ProtocolError:
            self.counts["malformed"] += 1
            return
        if client is not self.client:
            self._authenticate(client, frame)
            return
        try:
            if frame["type"] != "command":
                raise ProtocolError(f"unexpected frame type '{frame['type']}'")
            seq, tensions = command_from_frame(frame, self.m)
        except ProtocolError:
            self.counts["malformed"] += 1
            return
        self._accept_command(seq, tensions)

    def _hello(self, client: _Client, line: bytes) -> None:
        try:
            frame = decode_frame(line)
            check_hello(frame, self.m)
            nonce = frame.get("nonce")
            if not isinstance(nonce, str) or not 16 <= len(nonce) <= 128:
                raise ProtocolError("field 'nonce': expected a string of 16..128 characters")
        except ProtocolError as exc:
            self._refuse(client, str(exc))
            return
        server_nonce = new_nonce()
        c2s, s2c = session_keys(self.token, nonce, server_nonce)
        limits = {
            "tension_min": self.tension_min.tolist(),
            "tension_max": self.tension_max.tolist(),
            "max_tension_rate": self.max_tension_rate if math.isfinite(self.max_tension_rate) else None,
            "watchdog_timeout": self.watchdog_timeout if math.isfinite(self.watchdog_timeout) else None,
        }
        self._send(
            client,
            hello_frame(
                self.m,
                nonce=server_nonce,
                proof=server_proof(self.token, nonce, server_nonce),
                rate=1.0 / self.period,
                scenario=self.scenario.name,
                limits=limits,
            ),
            sealed=False,
        )
        client.greeted, client.sealer, client.opener = True, FrameSealer(s2c), FrameOpener(c2s)

    def _authenticate(self, client: _Client, frame: dict[str, Any]) -> None:
        if frame.get("type") != "auth":
            self._refuse(client, f"expected an auth frame, got '{frame.get('type')}'")
            return
        previous = self.client
        if previous is not None:
            if frame.get("takeover") is not True:
                self._refuse(
                    client, f"the drives are controlled by client {previous.name}; connect with takeover to replace it"
                )
                return
            self._send(previous, {"type": "error", "message": f"taken over by client {client.name}"})
            self.counts["takeovers"] += 1
            if previous is self.client:
                self._close(previous, f"taken over by {client.name}")
        self.pending.remove(client)
        self.client = client
        self.counts["clients"] += 1
        self._send(client, {"type": "granted"})
        self._say(f"client {client.name} controls the drives")

    def _accept_command(self, seq: int, tensions: np.ndarray) -> None:
        clipped = np.clip(tensions, self.tension_min, self.tension_max)
        if not np.array_equal(clipped, tensions):
            self.counts["clamped"] += 1
        self.command, self.ack = clipped, seq
        self.counts["commands"] += 1
        self.last_command_time = time.monotonic()
        if self.braked:
            self.braked = False
            self.applied = self.brake_tensions.copy()
            self._say("command: brakes released")
        assert self.client is not None  # (narrowing: commands come from the controlling client)
        self.client.commanded = True

    def _expire_pending(self) -> None:
        now = time.monotonic()
        for client in [c for c in self.pending if now - c.connected_at > self.handshake_timeout]:
            self._refuse(client, f"no authentication within {self.handshake_timeout:g} s")

    # ---- physics ------------------------------------------------------------------------
    def _engage_brakes(self) -> None:
        if self.braked:
            return
        self.braked = True
        self.sim.state = np.concatenate((pose(self.sim.state), np.zeros(6)))
        self.brake_tensions = self.sim.hold_tensions()
        self.command = self.brake_tensions.copy()
        self.applied = self.brake_tensions.copy()

    def _rate_limited(self) -> np.ndarray:
        """The tensions of this period: the command, its change since the last period limited to
        max_tension_rate * period per cable."""
        step = self.max_tension_rate * self.period
        change = self.command - self.applied
        limited = np.clip(change, -step, step)
        if not np.array_equal(limited, change):
            self.counts["rate_limited"] += 1
        tensions: np.ndarray = self.applied + limited
        return tensions

    def _measurement(self) -> Measurement:
        meas = self.sim.measure()
        meas = replace(meas, time=self.tick * self.period)
        if self.braked:
            meas = replace(meas, tensions=self.brake_tensions.copy(), length_rates=np.zeros(self.m))
        return meas

    def _period(self) -> None:
        if not self.braked and time.monotonic() - self.last_command_time > self.watchdog_timeout:
            self.counts["watchdog_holds"] += 1
            self._engage_brakes()
            self._say(f"no command for {self.watchdog_timeout:g} s: brakes engaged (watchdog)")
        if not self.braked:
            self.applied = self._rate_limited()
            self.sim.step(self.applied)
        self.tick += 1
        self._expire_pending()
        if self.client is not None:
            self._send(self.client, measurement_frame(0, self.ack, self._measurement()))

    def serve(self, duration: float | None = None) -> None:
        """Run the real-time loop until stop() (or for `duration` s)."""
        start = time.monotonic()
        next_tick = start + self.period
        while self.running and (duration is None or time.monotonic() - start < duration):
            timeout = max(0.0, next_tick - time.monotonic())
            for key, _ in self.selector.select(timeout):
                if key.fileobj is self.server:
                    self._accept()
                elif self._is_open(key.data):
                    self._receive(key.data)
            now = time.monotonic()
            if now >= next_tick:
                self._period()
                next_tick += self.period
                if now - next_tick > self.period:  # fell behind (machine busy): resynchronise
                    self.counts["overruns"] += 1
                    next_tick = now + self.period

    def close(self) -> None:
        for client in list(self.pending):
            self._close(client, "shutdown")
        self._drop("shutdown")
        self.selector.close()
        self.server.close()


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="drive_emulator", description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=47100, help="TCP port (0 = any free port; default 47100)")
    parser.add_argument(
        "--scenario", default="reference", help="scenario name or YAML path (robot, start pose, obstacle, push)"
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="stop after this many seconds (default: run until stopped)"
    )
    parser.add_argument("--substeps", type=int, default=1, help="RK4 substeps per plant period")
    parser.add_argument("--winch-time-constant", type=float, default=0.0, help="first-order winch lag [s] (0 = ideal)")
    parser.add_argument(
        "--token-file",
        default=None,
        help="file holding the shared secret (default: $CDPR_GATEWAY_TOKEN_FILE, else $CDPR_GATEWAY_TOKEN)",
    )
    parser.add_argument(
        "--max-tension-rate", type=float, default=500.0, help="largest tension change [N/s] (0 = no limit)"
    )
    parser.add_argument(
        "--watchdog-timeout",
        type=float,
        default=0.2,
        help="brakes engage when no valid command arrived for this long [s] (0 = off)",
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        config = plant_config_from_dict({"substeps": args.substeps, "winch_time_constant": args.winch_time_constant})
        for name, value in (
            ("--max-tension-rate", args.max_tension_rate),
            ("--watchdog-timeout", args.watchdog_timeout),
        ):
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name}: must be a number >= 0 (0 = off), got {value}")
        emulator = DriveEmulator(
            args.scenario,
            args.host,
            args.port,
            config,
            token=load_token(args.token_file),
            max_tension_rate=args.max_tension_rate or math.inf,
            watchdog_timeout=args.watchdog_timeout or math.inf,
        )
    except (ValueError, OSError, BackendError) as exc:
        print(f"drive_emulator: error: {exc}", file=sys.stderr, flush=True)
        return 2
    signal.signal(signal.SIGINT, lambda *_: emulator.stop())
    signal.signal(signal.SIGTERM, lambda *_: emulator.stop())
    host, port = emulator.address
    print(f"drive_emulator listening on {host}:{port}", flush=True)
    try:
        emulator.serve(args.duration)
    finally:
        emulator.close()
        counts = ", ".join(f"{v} {k}" for k, v in emulator.counts.items())
        print(f"drive_emulator: stopped ({emulator.tick} periods, {counts})", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
