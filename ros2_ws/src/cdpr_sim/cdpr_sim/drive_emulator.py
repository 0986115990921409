"""drive_emulator: a stand-in for the CRAFT drive gateway (tests, docs, bench).

Runs the PlantSimulator physics in real time at the scenario's plant rate (100 Hz) and serves the
drive gateway protocol of cdpr_sim.backends (newline-delimited JSON over TCP) to one plant at a
time: each received command is applied from the next period on (zero-order hold), and every
period one measurement frame is sent. Before the first command of a client, and after a client
is lost, the winch brakes are engaged: the platform is frozen at rest where it is (the physics is
not integrated; the reported tensions are the static hold of that pose). A new connection
replaces the old one. SIGINT / SIGTERM stop it cleanly (exit status 0).

    drive_emulator --port 47100 --scenario free
    python -m cdpr_sim.drive_emulator --port 0 --scenario reference    # 0 = any free port

It prints `drive_emulator listening on HOST:PORT` (flushed) once it accepts connections.
"""
from __future__ import annotations

import argparse
import selectors
import signal
import socket
import sys
import time
from dataclasses import replace

import numpy as np

from cdpr_model.scenario import load_scenario
from cdpr_model.types import pose

from .backends import (
    MAX_FRAME_BYTES, ProtocolError, check_hello, command_from_frame, decode_frame, encode_frame, hello_frame,
    measurement_frame,
)
from .simulator import Measurement, PlantConfig, PlantSimulator, plant_config_from_dict


class _Client:
    def __init__(self, sock: socket.socket, address) -> None:
        self.sock = sock
        self.address = address
        self.buffer = b""
        self.greeted = False
        self.commanded = False


class DriveEmulator:
    """The drives of one robot behind a TCP socket; call serve() (blocks until stop())."""

    def __init__(self, scenario_name: str, host: str = "127.0.0.1", port: int = 0, config: PlantConfig = PlantConfig(),
                 log=sys.stderr) -> None:
        self.scenario = load_scenario(scenario_name)
        self.sim = PlantSimulator(self.scenario, config)
        self.m = self.scenario.robot.cable_count
        self.period = self.scenario.plant_period
        self.command = self.sim.hold_tensions()
        self.ack = 0
        self.braked = True
        self.brake_tensions = self.command.copy()
        self.tick = 0
        self.seq = 0
        self.running = True
        self.log = log
        self.counts = {"commands": 0, "malformed": 0, "clients": 0, "overruns": 0}
        self.selector = selectors.DefaultSelector()
        self.server = socket.create_server((host, port))
        self.server.setblocking(False)
        self.selector.register(self.server, selectors.EVENT_READ)
        self.client: _Client | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.server.getsockname()[:2]

    def stop(self) -> None:
        self.running = False

    # ---- connections --------------------------------------------------------------------
    def _say(self, text: str) -> None:
        print(f"drive_emulator: {text}", file=self.log, flush=True)

    def _accept(self) -> None:
        sock, address = self.server.accept()
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self.client is not None:
            self._drop("replaced by a new connection")
        self.client = _Client(sock, address)
        self.counts["clients"] += 1
        self.selector.register(sock, selectors.EVENT_READ)
        self._say(f"client {address[0]}:{address[1]} connected")

    def _drop(self, reason: str) -> None:
        client, self.client = self.client, None
        if client is None:
            return
        self.selector.unregister(client.sock)
        client.sock.close()
        self._engage_brakes()
        self._say(f"client {client.address[0]}:{client.address[1]} lost ({reason}); brakes engaged")

    def _send(self, frame: dict) -> None:
        if self.client is None:
            return
        try:
            self.client.sock.sendall(encode_frame(frame))
        except (BlockingIOError, InterruptedError):
            self._drop("send buffer full")
        except OSError as exc:
            self._drop(f"send failed: {exc}")

    def _receive(self) -> None:
        client = self.client
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(f"receive failed: {exc}")
            return
        if not data:
            self._drop("closed by the client")
            return
        client.buffer += data
        while self.client is client and b"\n" in client.buffer:
            line, client.buffer = client.buffer.split(b"\n", 1)
            self._handle(client, line)
        if self.client is client and len(client.buffer) > MAX_FRAME_BYTES:
            self._drop("frame too long")

    def _handle(self, client: _Client, line: bytes) -> None:
        try:
            frame = decode_frame(line)
            if not client.greeted:
                check_hello(frame, self.m)
                client.greeted = True
                self._send(hello_frame(self.m, rate=1.0 / self.period, scenario=self.scenario.name))
                return
            if frame["type"] != "command":
                raise ProtocolError(f"unexpected frame type '{frame['type']}'")
            seq, tensions = command_from_frame(frame, self.m)
        except ProtocolError as exc:
            if not client.greeted:
                self._send({"type": "error", "message": str(exc)})
                self._drop(f"bad handshake: {exc}")
                return
            self.counts["malformed"] += 1
            return
        self.command, self.ack = tensions, seq
        self.counts["commands"] += 1
        if self.braked:
            self.braked = False
            self._say("first command: brakes released")
        client.commanded = True

    # ---- physics ------------------------------------------------------------------------
    def _engage_brakes(self) -> None:
        if self.braked:
            return
        self.braked = True
        self.sim.state = np.concatenate((pose(self.sim.state), np.zeros(6)))
        self.brake_tensions = self.sim.hold_tensions()
        self.command = self.brake_tensions.copy()

    def _measurement(self) -> Measurement:
        meas = self.sim.measure()
        meas = replace(meas, time=self.tick * self.period)
        if self.braked:
            meas = replace(meas, tensions=self.brake_tensions.copy(), length_rates=np.zeros(self.m))
        return meas

    def _period(self) -> None:
        if not self.braked:
            self.sim.step(self.command)
        self.tick += 1
        if self.client is not None and self.client.greeted:
            self.seq += 1
            self._send(measurement_frame(self.seq, self.ack, self._measurement()))

    def serve(self, duration: float | None = None) -> None:
        """Run the real-time loop until stop() (or for `duration` s)."""
        start = time.monotonic()
        next_tick = start + self.period
        while self.running and (duration is None or time.monotonic() - start < duration):
            timeout = max(0.0, next_tick - time.monotonic())
            for key, _ in self.selector.select(timeout):
                if key.fileobj is self.server:
                    self._accept()
                elif self.client is not None and key.fileobj is self.client.sock:
                    self._receive()
            now = time.monotonic()
            if now >= next_tick:
                self._period()
                next_tick += self.period
                if now - next_tick > self.period:  # fell behind (machine busy): resynchronise
                    self.counts["overruns"] += 1
                    next_tick = now + self.period

    def close(self) -> None:
        self._drop("shutdown")
        self.selector.close()
        self.server.close()


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="drive_emulator", description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=47100, help="TCP port (0 = any free port; default 47100)")
    parser.add_argument("--scenario", default="reference", help="scenario name or YAML path (robot, start pose, obstacle, push)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until stopped)")
    parser.add_argument("--substeps", type=int, default=1, help="RK4 substeps per plant period")
    parser.add_argument("--winch-time-constant", type=float, default=0.0, help="first-order winch lag [s] (0 = ideal)")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        config = plant_config_from_dict({"substeps": args.substeps, "winch_time_constant": args.winch_time_constant})
        emulator = DriveEmulator(args.scenario, args.host, args.port, config)
    except (ValueError, OSError) as exc:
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
        print(f"drive_emulator: stopped ({emulator.counts['commands']} commands, {emulator.tick} periods, "
              f"{emulator.counts['overruns']} overruns)", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
