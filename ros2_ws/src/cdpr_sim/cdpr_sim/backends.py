"""Plant backends hosted by the plant node (no rclpy): where tensions go and measurements come from.

A backend is started once, then per plant cycle the node writes the tensions to apply (held by
the drives until the next write: zero-order hold) and reads the latest measurement
(cdpr_sim.simulator.Measurement). Only a simulated backend has simulated time (step(dt)) and
ground truth (wrap_snapshot(), external_wrench(t), cable_paths()); the others return None.

- SimBackend: PlantSimulator in-process (lockstep and realtime; the behaviour of the plant before
  backends existed, bit for bit).
- SocketBackend: an external drive gateway over TCP (127.0.0.1 by default), realtime only: real
  drives run on their own clock and cannot wait for a lockstep command. A receiver thread keeps
  the latest measurement and calls `on_measurement` for each one (the node runs one cycle per
  measurement); connection loss (EOF, socket error, or no measurement for
  `measurement_timeout` s) is detected and reported by health(); the backend reconnects every
  `reconnect_period` s.

Drive gateway protocol, version 1 (PROTOCOL_VERSION): newline-delimited JSON over one TCP
connection, UTF-8, one object per line (at most MAX_FRAME_BYTES), floats in SI units written
with Python's repr (exact round trip). The plant (client) connects to the gateway (server).
  client -> server  {"type": "hello", "protocol": 1, "cables": m}
  server -> client  {"type": "hello", "protocol": 1, "cables": m, "rate": 100.0, "scenario": "free"}
  client -> server  {"type": "command", "seq": n, "tensions": [m values, N]}
  server -> client  {"type": "measurement", "seq": k, "ack": n, "time": t [s],
                     "state": [12: p (m), theta ZYX (rad), v (m/s), omega world (rad/s)],
                     "lengths": [m, m], "length_rates": [m, m/s], "tensions": [m, N]}
  server -> client  {"type": "error", "message": "..."}  (then the server closes the connection)
`seq` counts the sender's frames from 1; `ack` is the seq of the command the drives are applying
(0 = none yet). The server holds the last valid command; malformed commands are ignored and
counted. On loss of its client the gateway must brake (drive_emulator does).
"""
from __future__ import annotations

import json
import math
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from typing import Any, Callable

import numpy as np

from cdpr_model.limits import MAX_STATE_ABS, MAX_TENSION_ABS

from cdpr_model.scenario import Scenario

from .simulator import Measurement, PlantConfig, PlantSimulator, WrapSnapshot
from .wrapping import wrapped_path

PROTOCOL_VERSION = 1
MAX_FRAME_BYTES = 65536
BACKENDS = ("sim", "socket")


class BackendError(RuntimeError):
    """A backend that cannot start or talk to its drives; the message names the endpoint."""


class ProtocolError(ValueError):
    """A malformed frame of the drive gateway protocol; the message names the field."""


# ---- protocol -----------------------------------------------------------------------------
def encode_frame(frame: dict[str, Any]) -> bytes:
    """One protocol frame -> a UTF-8 JSON line."""
    return (json.dumps(frame, separators=(",", ":")) + "\n").encode()


def decode_frame(line: bytes) -> dict[str, Any]:
    """A received line -> frame dict with a string 'type' (ProtocolError otherwise)."""
    if len(line) > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame longer than {MAX_FRAME_BYTES} bytes")
    try:
        frame = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError(f"not a JSON line: {exc}") from None
    if not isinstance(frame, dict) or not isinstance(frame.get("type"), str):
        raise ProtocolError("frame: expected an object with a string 'type'")
    return frame


def _vector(frame: dict[str, Any], key: str, size: int, limit: float = MAX_STATE_ABS) -> np.ndarray:
    values = frame.get(key)
    if not isinstance(values, list) or len(values) != size or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise ProtocolError(f"field '{key}': expected {size} numbers")
    out = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(out)):
        raise ProtocolError(f"field '{key}': non-finite value")
    if size and float(np.max(np.abs(out))) > limit:
        raise ProtocolError(f"field '{key}': implausible magnitude (limit {limit:g})")
    return out


def _counter(frame: dict[str, Any], key: str) -> int:
    value = frame.get(key)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ProtocolError(f"field '{key}': expected an integer >= 0")
    return value


def hello_frame(cables: int, **extra: Any) -> dict[str, Any]:
    return {"type": "hello", "protocol": PROTOCOL_VERSION, "cables": int(cables), **extra}


def check_hello(frame: dict[str, Any], cables: int) -> None:
    """Validate a hello frame against this side's protocol version and cable count."""
    if frame.get("type") != "hello":
        raise ProtocolError(f"expected a hello frame, got '{frame.get('type')}'")
    if frame.get("protocol") != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {frame.get('protocol')!r}; this side speaks {PROTOCOL_VERSION}")
    if frame.get("cables") != cables:
        raise ProtocolError(f"cable count {frame.get('cables')!r}; this side has {cables}")


def command_frame(seq: int, tensions: np.ndarray) -> dict[str, Any]:
    return {"type": "command", "seq": int(seq), "tensions": [float(v) for v in tensions]}


def command_from_frame(frame: dict[str, Any], cables: int) -> tuple[int, np.ndarray]:
    """(seq, tensions [N]) of a command frame."""
    return _counter(frame, "seq"), _vector(frame, "tensions", cables, MAX_TENSION_ABS)


def measurement_frame(seq: int, ack: int, meas: Measurement) -> dict[str, Any]:
    return {"type": "measurement", "seq": int(seq), "ack": int(ack), "time": float(meas.time),
            "state": meas.state.tolist(), "lengths": meas.lengths.tolist(),
            "length_rates": meas.length_rates.tolist(), "tensions": meas.tensions.tolist()}


def measurement_from_frame(frame: dict[str, Any], cables: int) -> tuple[int, int, Measurement]:
    """(seq, ack, Measurement) of a measurement frame."""
    t = frame.get("time")
    if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
        raise ProtocolError("field 'time': expected a finite number [s]")
    meas = Measurement(float(t), _vector(frame, "state", 12), _vector(frame, "lengths", cables),
                       _vector(frame, "length_rates", cables), _vector(frame, "tensions", cables, MAX_TENSION_ABS))
    return _counter(frame, "seq"), _counter(frame, "ack"), meas


# ---- interface ----------------------------------------------------------------------------
class PlantBackend(ABC):
    """What the plant node needs from a plant: start/stop, write tensions, read measurements."""

    name = "abstract"
    supports_lockstep = False

    def start(self) -> None:
        """Connect / initialise; a first measurement is available afterwards (BackendError if not)."""

    def stop(self) -> None:
        """Release the drives / connection (idempotent)."""

    @abstractmethod
    def write_tensions(self, tensions: np.ndarray) -> None:
        """Tensions [N] to apply from now on (zero-order hold until the next write)."""

    @abstractmethod
    def read(self) -> Measurement | None:
        """The latest measurement (None before the first)."""

    @property
    def measurement_count(self) -> int:
        """Number of measurements received so far (a new one increments it)."""
        return 0

    def step(self, dt: float) -> None:
        """Advance simulated time by one plant period dt [s]; drives keep their own time (no-op)."""

    def initial_tensions(self) -> np.ndarray:
        """Tensions [N] the drives are applying before the first write."""
        meas = self.read()
        if meas is None:
            raise BackendError(f"{self.name} backend: no measurement yet")
        return meas.tensions.copy()

    def health(self) -> tuple[bool, str]:
        """(ok, message): False when the drives cannot be reached."""
        return True, "ok"

    def diagnostics(self) -> dict[str, str]:
        """Key/values for /diagnostics."""
        return {}

    # ground truth: simulated backends only
    def wrap_snapshot(self) -> WrapSnapshot | None:
        return None

    def external_wrench(self, t: float) -> np.ndarray | None:
        return None

    def cable_paths(self) -> list[np.ndarray] | None:
        """Each cable's polyline [m] (wrapped path) for visualisation; None = straight cables."""
        return None


class SimBackend(PlantBackend):
    """PlantSimulator in-process: step(dt) integrates one plant period with the written tensions,
    then takes the (sensor-model) measurement once, so the RNG/latency sequence is as before."""

    name = "sim"
    supports_lockstep = True

    def __init__(self, scenario: Scenario, config: PlantConfig = PlantConfig()) -> None:
        self.sim = PlantSimulator(scenario, config)
        self._command = self.sim.hold_tensions()
        self._measurement: Measurement | None = None
        self._count = 0

    def start(self) -> None:
        if self._measurement is None:
            self._measurement = self.sim.measure()
            self._count = 1

    def write_tensions(self, tensions: np.ndarray) -> None:
        self._command = np.array(tensions, dtype=float)

    def step(self, dt: float) -> None:
        if abs(dt - self.sim.dt) > 1e-12:
            raise ValueError(f"sim backend: step of {dt} s, the plant period is {self.sim.dt} s")
        self.sim.step(self._command)
        self._measurement = self.sim.measure()
        self._count += 1

    def read(self) -> Measurement | None:
        return self._measurement

    @property
    def measurement_count(self) -> int:
        return self._count

    @property
    def step_index(self) -> int:
        return self.sim.step_index

    @property
    def time(self) -> float:
        return self.sim.time

    def initial_tensions(self) -> np.ndarray:
        return self.sim.hold_tensions()

    def diagnostics(self) -> dict[str, str]:
        wrapped = ",".join(str(i + 1) for i in np.flatnonzero(self.sim.memory.side)) or "none"
        return {"sim_time": f"{self.sim.time:.3f}", "slack_events": str(self.sim.slack_count), "wrapped_cables": wrapped}

    def wrap_snapshot(self) -> WrapSnapshot:
        return self.sim.wrap_snapshot()

    def external_wrench(self, t: float) -> np.ndarray:
        return self.sim.external_wrench(t)

    def cable_paths(self) -> list[np.ndarray]:
        snap_obstacle = self.sim.obstacle_at(self.sim.time)
        anchors = self.sim.anchors_world()
        exits = self.sim.model.exit_points
        return [wrapped_path(exits[i], anchors[i], snap_obstacle, int(self.sim.memory.side[i]), float(self.sim.memory.arc[i]))
                for i in range(exits.shape[0])]


class SocketBackend(PlantBackend):
    """Drive gateway over TCP (protocol in the module docstring); realtime only."""

    name = "socket"
    supports_lockstep = False

    def __init__(self, cables: int, host: str = "127.0.0.1", port: int = 47100, connect_timeout: float = 10.0,
                 measurement_timeout: float = 0.1, reconnect_period: float = 1.0,
                 on_measurement: Callable[[], None] | None = None) -> None:
        self.cables = cables
        self.host, self.port = host, int(port)
        self.connect_timeout = connect_timeout
        self.measurement_timeout = measurement_timeout
        self.reconnect_period = reconnect_period
        self.on_measurement = on_measurement
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._measurement: Measurement | None = None
        self._count = 0
        self._ack = 0
        self._last_rx = 0.0
        self._seq = 0
        self._lost_reason = "not connected"
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.server_info: dict[str, Any] = {}

    @property
    def endpoint(self) -> str:
        return f"{self.host}:{self.port}"

    # ---- connection -------------------------------------------------------------------
    def _connect(self, timeout: float) -> socket.socket:
        sock = socket.create_connection((self.host, self.port), timeout=timeout)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(encode_frame(hello_frame(self.cables)))
        reader = sock.makefile("rb")
        line = reader.readline(MAX_FRAME_BYTES + 1)
        if not line:
            sock.close()
            raise BackendError(f"socket backend: {self.endpoint} closed the connection during the handshake")
        frame = decode_frame(line)
        if frame.get("type") == "error":
            sock.close()
            raise BackendError(f"socket backend: {self.endpoint} refused: {frame.get('message')}")
        check_hello(frame, self.cables)
        self.server_info = frame
        sock.settimeout(None)
        self._reader = reader
        return sock

    def start(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        last_error = ""
        while True:
            try:
                self._sock = self._connect(timeout=max(0.1, min(1.0, deadline - time.monotonic())))
                break
            except ProtocolError as exc:
                raise BackendError(f"socket backend: {self.endpoint}: {exc}") from None
            except OSError as exc:
                last_error = str(exc)
            if time.monotonic() >= deadline:
                raise BackendError(f"socket backend: cannot connect to the drive gateway at {self.endpoint} within "
                                   f"{self.connect_timeout:.1f} s ({last_error}); is it running (e.g. drive_emulator --port {self.port})?")
            time.sleep(0.1)
        self._lost_reason = ""
        self._thread = threading.Thread(target=self._receive_loop, name="drive-gateway-rx", daemon=True)
        self._thread.start()
        while self.read() is None:
            if time.monotonic() >= deadline:
                raise BackendError(f"socket backend: no measurement from {self.endpoint} within {self.connect_timeout:.1f} s")
            time.sleep(0.01)

    def stop(self) -> None:
        self._stopping.set()
        self._drop("stopped")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _drop(self, reason: str) -> None:
        with self._lock:
            sock, self._sock = self._sock, None
            if sock is not None and not self._stopping.is_set():
                self.counts["connection_losses"] += 1
            if sock is not None or not self._lost_reason:
                self._lost_reason = reason
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def _receive_loop(self) -> None:
        while not self._stopping.is_set():
            sock = self._sock
            if sock is None:
                if self._stopping.wait(self.reconnect_period):
                    return
                try:
                    new = self._connect(timeout=1.0)
                except (OSError, ProtocolError, BackendError):
                    continue
                with self._lock:
                    self._sock, self._lost_reason = new, ""
                    self.counts["reconnects"] += 1
                continue
            try:
                line = self._reader.readline(MAX_FRAME_BYTES + 1)
            except (OSError, ValueError) as exc:
                self._drop(f"connection error: {exc}")
                continue
            if not line:
                self._drop("the drive gateway closed the connection")
                continue
            self._handle(line)

    def _handle(self, line: bytes) -> None:
        try:
            frame = decode_frame(line)
            if frame["type"] == "error":
                self._drop(f"gateway error: {frame.get('message')}")
                return
            if frame["type"] != "measurement":
                raise ProtocolError(f"unexpected frame type '{frame['type']}'")
            _seq, ack, meas = measurement_from_frame(frame, self.cables)
        except ProtocolError as exc:
            self.counts["malformed_frames"] += 1
            self._last_protocol_error = str(exc)
            return
        with self._lock:
            self._measurement, self._ack = meas, ack
            self._count += 1
            self._last_rx = time.monotonic()
        if self.on_measurement is not None:
            self.on_measurement()

    # ---- I/O --------------------------------------------------------------------------
    def write_tensions(self, tensions: np.ndarray) -> None:
        sock = self._sock
        if sock is None:
            self.counts["commands_dropped"] += 1
            return
        with self._send_lock:
            self._seq += 1
            try:
                sock.sendall(encode_frame(command_frame(self._seq, np.asarray(tensions, dtype=float))))
                self.counts["commands_sent"] += 1
            except OSError as exc:
                self.counts["commands_dropped"] += 1
                self._drop(f"send failed: {exc}")

    def read(self) -> Measurement | None:
        with self._lock:
            return self._measurement

    @property
    def measurement_count(self) -> int:
        with self._lock:
            return self._count

    def health(self) -> tuple[bool, str]:
        with self._lock:
            connected, reason, last_rx = self._sock is not None, self._lost_reason, self._last_rx
        if not connected:
            return False, f"drive gateway {self.endpoint}: connection lost ({reason})"
        age = time.monotonic() - last_rx
        if age > self.measurement_timeout:
            return False, f"drive gateway {self.endpoint}: no measurement for {age:.3f} s"
        return True, "ok"

    def diagnostics(self) -> dict[str, str]:
        ok, message = self.health()
        with self._lock:
            values = {"backend.endpoint": self.endpoint, "backend.connected": str(ok), "backend.health": message,
                      "backend.measurements": str(self._count), "backend.ack": str(self._ack)}
        values.update({f"backend.{k}": str(v) for k, v in sorted(self.counts.items())})
        return values
