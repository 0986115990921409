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

Drive gateway protocol, version 2 (PROTOCOL_VERSION; docs/notes/harden.md has the full text):
newline-delimited JSON over one TCP connection, UTF-8, one object per line (at most MAX_FRAME_BYTES),
floats in SI units written with Python's repr (exact round trip). The plant (client) connects to
the gateway (server). Both sides hold a shared secret token (TOKEN_ENV or a token file, see
load_token); it never crosses the wire.
  1. client -> server  {"type": "hello", "protocol": 2, "cables": m, "nonce": cn}            (plain)
  2. server -> client  {"type": "hello", "protocol": 2, "cables": m, "nonce": sn, "proof": P,
                        "rate": 100.0, "scenario": "free", "limits": {...}}                   (plain)
     cn, sn: 32 hex digits of fresh randomness; P = HMAC-SHA256(token, "cdpr-gateway-v2 server|cn|sn")
     (hex): the client checks P in constant time, so a gateway without the token is refused.
  3. every later frame is sealed: {"frame": "<inner JSON text>", "mac": "<hex>"} with
     mac = HMAC-SHA256(K_dir, inner UTF-8 bytes), K_c2s / K_s2c = HMAC-SHA256(token,
     "cdpr-gateway-v2 c2s|cn|sn") / (... "s2c" ...). Each inner frame has "seq": the sender's
     frame counter from 1 within the session, strictly increasing: a frame with a bad mac
     (unauthenticated) or a seq not above the last accepted one (replayed) is refused and
     counted; a frame of another session fails its mac (fresh nonces, fresh keys).
  4. client -> server  {"type": "auth", "seq": 1, "takeover": false}
     server -> client  {"type": "granted", "seq": 1}        (this client now controls the drives)
     or                 {"type": "error", "seq": 1, "message": "..."} and the server closes: the
     gateway already has a controlling client and takeover is false. With takeover true the
     previous controller receives {"type": "error", "message": "taken over by ..."} (sealed)
     and is closed; the new client controls from the next period.
  5. client -> server  {"type": "command", "seq": n, "tensions": [m values, N]}
     server -> client  {"type": "measurement", "seq": k, "ack": n, "time": t [s],
                        "state": [12: p (m), theta ZYX (rad), v (m/s), omega world (rad/s)],
                        "lengths": [m, m], "length_rates": [m, m/s], "tensions": [m, N]}
`ack` is the seq of the command the drives are applying (0 = none yet). The gateway enforces the
robot's limits itself (from the robot description it was started with): every command is clipped
to [tension_min, tension_max] and each period's change to max_tension_rate * period; malformed
commands are ignored and counted. Its own watchdog engages the brakes (platform held at rest)
when no valid command arrived for watchdog_timeout s, and on loss of the controlling client; the
next valid command releases them. An error before step 4 is sent plain, then the server closes.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import math
import os
import secrets
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from cdpr_model.limits import MAX_STATE_ABS, MAX_TENSION_ABS
from cdpr_model.scenario import Scenario

from .simulator import Measurement, PlantConfig, PlantSimulator, WrapSnapshot
from .wrapping import wrapped_path

PROTOCOL_VERSION = 2
TOKEN_ENV = "CDPR_GATEWAY_TOKEN"
TOKEN_FILE_ENV = "CDPR_GATEWAY_TOKEN_FILE"
MAX_FRAME_BYTES = 65536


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
    frame = _json_line(line)
    if not isinstance(frame, dict) or not isinstance(frame.get("type"), str):
        raise ProtocolError("frame: expected an object with a string 'type'")
    return frame


def _vector(frame: dict[str, Any], key: str, size: int, limit: float = MAX_STATE_ABS) -> np.ndarray:
    values = frame.get(key)
    if (
        not isinstance(values, list)
        or len(values) != size
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    ):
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


# ---- authentication (protocol v2) -------------------------------------------------------
def load_token(token_file: str | os.PathLike[str] | None = None) -> bytes:
    """The shared secret: the file `token_file` (or $CDPR_GATEWAY_TOKEN_FILE), else $CDPR_GATEWAY_TOKEN;
    surrounding whitespace stripped. BackendError naming both ways when there is none."""
    path = token_file or os.environ.get(TOKEN_FILE_ENV)
    if path:
        try:
            token = Path(path).read_bytes().strip()
        except OSError as exc:
            raise BackendError(f"drive gateway token file '{path}': {exc.strerror}") from None
        if not token:
            raise BackendError(f"drive gateway token file '{path}' is empty")
        return token
    token = os.environ.get(TOKEN_ENV, "").strip().encode()
    if not token:
        raise BackendError(
            f"no drive gateway token: set {TOKEN_ENV} or give a token file ({TOKEN_FILE_ENV}, "
            "--token-file, parameter socket.token_file); both sides need the same one"
        )
    return token


def new_nonce() -> str:
    """32 hex digits of fresh randomness (one per side and session)."""
    return secrets.token_hex(16)


def _mac(key: bytes, label: str, *parts: str) -> bytes:
    return hmac.new(key, "|".join((f"cdpr-gateway-v2 {label}",) + parts).encode(), hashlib.sha256).digest()


def server_proof(token: bytes, client_nonce: str, server_nonce: str) -> str:
    """P of the server hello: proves the gateway holds the token (hex)."""
    return _mac(token, "server", client_nonce, server_nonce).hex()


def check_server_proof(token: bytes, frame: dict[str, Any], client_nonce: str) -> str:
    """Verify a server hello's proof in constant time; returns the server nonce."""
    nonce, proof = frame.get("nonce"), frame.get("proof")
    if not isinstance(nonce, str) or not isinstance(proof, str):
        raise ProtocolError("server hello: fields 'nonce' and 'proof' are missing (protocol v2 gateway?)")
    if not hmac.compare_digest(proof, server_proof(token, client_nonce, nonce)):
        raise ProtocolError("server hello: wrong proof (the gateway has another token)")
    return nonce


def session_keys(token: bytes, client_nonce: str, server_nonce: str) -> tuple[bytes, bytes]:
    """(K_c2s, K_s2c): the per-session frame keys of both directions."""
    return _mac(token, "c2s", client_nonce, server_nonce), _mac(token, "s2c", client_nonce, server_nonce)


class AuthenticationError(ProtocolError):
    """A sealed frame with a wrong mac or a replayed sequence number."""


class FrameSealer:
    """Seals outgoing frames of one direction of one session: adds seq (1, 2, ...) and the mac."""

    def __init__(self, key: bytes) -> None:
        self.key, self.seq = key, 0

    def seal(self, frame: dict[str, Any]) -> bytes:
        self.seq += 1
        inner = json.dumps({**frame, "seq": self.seq}, separators=(",", ":"))
        mac = hmac.new(self.key, inner.encode(), hashlib.sha256).hexdigest()
        return (json.dumps({"frame": inner, "mac": mac}, separators=(",", ":")) + "\n").encode()


class FrameOpener:
    """Opens incoming sealed frames of one direction: mac checked in constant time, seq strictly
    increasing (AuthenticationError otherwise: the frame is refused, the last seq unchanged)."""

    def __init__(self, key: bytes) -> None:
        self.key, self.last_seq = key, 0

    def open(self, line: bytes) -> dict[str, Any]:
        outer = _decode_json(line)
        inner, mac = outer.get("frame"), outer.get("mac")
        if not isinstance(inner, str) or not isinstance(mac, str):
            raise AuthenticationError('unauthenticated frame (expected {"frame": ..., "mac": ...})')
        if not hmac.compare_digest(mac, hmac.new(self.key, inner.encode(), hashlib.sha256).hexdigest()):
            raise AuthenticationError("frame with a wrong mac refused")
        frame = decode_frame(inner.encode())
        seq = _counter(frame, "seq")
        if seq <= self.last_seq:
            raise AuthenticationError(f"replayed frame refused (seq {seq} <= {self.last_seq})")
        self.last_seq = seq
        return frame


def _json_line(line: bytes) -> Any:
    """A received line (at most MAX_FRAME_BYTES) -> its JSON value (ProtocolError otherwise)."""
    if len(line) > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame longer than {MAX_FRAME_BYTES} bytes")
    try:
        return json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError(f"not a JSON line: {exc}") from None


def _decode_json(line: bytes) -> dict[str, Any]:
    value = _json_line(line)
    if not isinstance(value, dict):
        raise ProtocolError("frame: expected a JSON object")
    return value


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
    return {
        "type": "measurement",
        "seq": int(seq),
        "ack": int(ack),
        "time": float(meas.time),
        "state": meas.state.tolist(),
        "lengths": meas.lengths.tolist(),
        "length_rates": meas.length_rates.tolist(),
        "tensions": meas.tensions.tolist(),
    }


def measurement_from_frame(frame: dict[str, Any], cables: int) -> tuple[int, int, Measurement]:
    """(seq, ack, Measurement) of a measurement frame."""
    t = frame.get("time")
    if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
        raise ProtocolError("field 'time': expected a finite number [s]")
    meas = Measurement(
        float(t),
        _vector(frame, "state", 12),
        _vector(frame, "lengths", cables),
        _vector(frame, "length_rates", cables),
        _vector(frame, "tensions", cables, MAX_TENSION_ABS),
    )
    return _counter(frame, "seq"), _counter(frame, "ack"), meas


# ---- interface ----------------------------------------------------------------------------
class PlantBackend(ABC):
    """What the plant node needs from a plant: start/stop, write tensions, read measurements."""

    name = "abstract"
    supports_lockstep = False

    def start(self) -> None:  # noqa: B027 (optional hook: no-op by default)
        """Connect / initialise; a first measurement is available afterwards (BackendError if not)."""

    def stop(self) -> None:  # noqa: B027 (optional hook: no-op by default)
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

    def step(self, dt: float) -> None:  # noqa: B027 (optional hook: no-op by default)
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
        return {
            "sim_time": f"{self.sim.time:.3f}",
            "slack_events": str(self.sim.slack_count),
            "wrapped_cables": wrapped,
        }

    def wrap_snapshot(self) -> WrapSnapshot:
        return self.sim.wrap_snapshot()

    def external_wrench(self, t: float) -> np.ndarray:
        return self.sim.external_wrench(t)

    def cable_paths(self) -> list[np.ndarray]:
        snap_obstacle = self.sim.obstacle_at(self.sim.time)
        anchors = self.sim.anchors_world()
        exits = self.sim.model.exit_points
        return [
            wrapped_path(
                exits[i], anchors[i], snap_obstacle, int(self.sim.memory.side[i]), float(self.sim.memory.arc[i])
            )
            for i in range(exits.shape[0])
        ]


class SocketBackend(PlantBackend):
    """Drive gateway over TCP (protocol in the module docstring); realtime only."""

    name = "socket"
    supports_lockstep = False

    def __init__(
        self,
        cables: int,
        host: str = "127.0.0.1",
        port: int = 47100,
        connect_timeout: float = 10.0,
        measurement_timeout: float = 0.1,
        reconnect_period: float = 1.0,
        on_measurement: Callable[[], None] | None = None,
        token: bytes | None = None,
        takeover: bool = False,
    ) -> None:
        """token: the shared secret (None = load_token() at start); takeover: ask to replace the
        gateway's current controlling client (which is told) instead of being refused."""
        self.cables = cables
        self.token = token
        self.takeover = takeover
        self._sealer: FrameSealer | None = None
        self._opener: FrameOpener | None = None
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
        """TCP connect + protocol v2 handshake (hello, proof, auth, granted); the socket on success."""
        if self.token is None:
            self.token = load_token()
        sock = socket.create_connection((self.host, self.port), timeout=timeout)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            nonce = new_nonce()
            sock.sendall(encode_frame(hello_frame(self.cables, nonce=nonce)))
            reader = sock.makefile("rb")
            frame = decode_frame(self._handshake_line(reader))
            if frame.get("type") == "error":
                raise BackendError(f"socket backend: {self.endpoint} refused: {frame.get('message')}")
            check_hello(frame, self.cables)
            server_nonce = check_server_proof(self.token, frame, nonce)
            c2s, s2c = session_keys(self.token, nonce, server_nonce)
            sealer, opener = FrameSealer(c2s), FrameOpener(s2c)
            sock.sendall(sealer.seal({"type": "auth", "takeover": bool(self.takeover)}))
            reply = opener.open(self._handshake_line(reader))
            if reply.get("type") == "error":
                raise BackendError(f"socket backend: {self.endpoint} refused: {reply.get('message')}")
            if reply.get("type") != "granted":
                raise ProtocolError(f"expected a granted frame, got '{reply.get('type')}'")
        except BaseException:
            sock.close()
            raise
        self.server_info = frame
        sock.settimeout(None)
        self._reader = reader
        with self._send_lock:
            self._sealer, self._opener = sealer, opener
        return sock

    def _handshake_line(self, reader: BinaryIO) -> bytes:
        line = reader.readline(MAX_FRAME_BYTES + 1)
        if not line:
            raise BackendError(f"socket backend: {self.endpoint} closed the connection during the handshake")
        return line

    def start(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        last_error = ""
        while True:
            try:
                self._sock = self._connect(timeout=max(0.1, min(1.0, deadline - time.monotonic())))
                break
            except ProtocolError as exc:
                raise BackendError(f"socket backend: {self.endpoint}: {exc}") from None
            except BackendError as exc:
                if "refused" in str(exc) or "token" in str(exc):
                    raise
                last_error = str(exc)
            except OSError as exc:
                last_error = str(exc)
            if time.monotonic() >= deadline:
                raise BackendError(
                    f"socket backend: cannot connect to the drive gateway at {self.endpoint} within "
                    f"{self.connect_timeout:.1f} s ({last_error}); is it "
                    f"running (e.g. drive_emulator --port {self.port})?"
                )
            time.sleep(0.1)
        self._lost_reason = ""
        self._thread = threading.Thread(target=self._receive_loop, name="drive-gateway-rx", daemon=True)
        self._thread.start()
        while self.read() is None:
            if time.monotonic() >= deadline:
                raise BackendError(
                    f"socket backend: no measurement from {self.endpoint} within {self.connect_timeout:.1f} s"
                )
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
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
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
            opener = self._opener
            if opener is None:
                return
            try:
                frame = opener.open(line)
            except AuthenticationError as exc:
                self.counts["unauthenticated_frames"] += 1
                self._last_protocol_error = str(exc)
                return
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
                frame = command_frame(self._seq, np.asarray(tensions, dtype=float))
                sock.sendall(self._sealer.seal(frame) if self._sealer is not None else encode_frame(frame))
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
            values = {
                "backend.endpoint": self.endpoint,
                "backend.connected": str(ok),
                "backend.health": message,
                "backend.measurements": str(self._count),
                "backend.ack": str(self._ack),
            }
        values.update({f"backend.{k}": str(v) for k, v in sorted(self.counts.items())})
        return values


# ---------------------------------------------------------------------------------------------
# The plant-backend registry: name -> (parameters, factory). The plant node declares every
# backend's parameters (so a params file may carry them whichever backend runs), reads their
# values and calls the chosen factory. A new backend adds its class, its parameter list and one
# entry here; the node does not change.
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BackendParameter:
    """A node parameter of a backend: name, default (its type is the parameter's type), description;
    positive: a number that must be > 0."""

    name: str
    default: Any
    description: str
    positive: bool = False


@dataclass(frozen=True)
class BackendRequest:
    """What a backend factory gets: the scenario, the plant configuration, the timing mode,
    the parameter values {name: value} and the node's measurement callback (realtime drives)."""

    scenario: Scenario
    plant_config: PlantConfig
    mode: str
    values: dict[str, Any]
    on_measurement: Callable[[], None] | None = None


class BackendConfigError(BackendError):
    """A backend parameter is unusable: `parameter` names it (the node reports it as a config error)."""

    def __init__(self, parameter: str, why: str) -> None:
        super().__init__(f"parameter '{parameter}': {why}")
        self.parameter = parameter


def _sim_backend(request: BackendRequest) -> PlantBackend:
    return SimBackend(request.scenario, request.plant_config)


SOCKET_PARAMETERS = (
    BackendParameter("socket.host", "127.0.0.1", "Socket backend: drive gateway host."),
    BackendParameter("socket.port", 47100, "Socket backend: drive gateway TCP port."),
    BackendParameter(
        "socket.connect_timeout",
        10.0,
        "Socket backend: seconds to wait for the gateway and its first measurement at start.",
        True,
    ),
    BackendParameter(
        "socket.measurement_timeout",
        0.1,
        "Socket backend: connection reported lost when no measurement arrived for this long [s].",
        True,
    ),
    BackendParameter(
        "socket.reconnect_period", 1.0, "Socket backend: seconds between reconnection attempts after a loss.", True
    ),
    BackendParameter(
        "socket.token_file",
        "",
        "Socket backend: file with the gateway's shared secret "
        "(empty = $CDPR_GATEWAY_TOKEN_FILE, else $CDPR_GATEWAY_TOKEN).",
    ),
    BackendParameter(
        "socket.takeover",
        False,
        "Socket backend: take control from the gateway's current client (it is told) instead of being refused.",
    ),
)


def _socket_backend(request: BackendRequest) -> PlantBackend:
    v = request.values
    if request.mode == "lockstep":
        raise BackendConfigError(
            "backend",
            "socket drives run on their own clock and cannot do lockstep; "
            "use mode:=realtime with backend:=socket (or backend:=sim for lockstep)",
        )
    port = v["socket.port"]
    if not isinstance(port, int) or not 0 < port < 65536:
        raise BackendConfigError("socket.port", f"must be an integer in 1..65535, got {port!r}")
    try:
        token = load_token(v["socket.token_file"] or None)
    except BackendError as exc:
        raise BackendConfigError("socket.token_file", str(exc)) from None
    return SocketBackend(
        request.scenario.robot.cable_count,
        v["socket.host"],
        port,
        v["socket.connect_timeout"],
        v["socket.measurement_timeout"],
        v["socket.reconnect_period"],
        on_measurement=request.on_measurement,
        token=token,
        takeover=bool(v["socket.takeover"]),
    )


BACKENDS: dict[str, tuple[tuple[BackendParameter, ...], Callable[[BackendRequest], PlantBackend]]] = {
    "sim": ((), _sim_backend),
    "socket": (SOCKET_PARAMETERS, _socket_backend),
}


def backend_parameters() -> list[BackendParameter]:
    """Every registered backend's parameters (declared by the plant node whichever backend runs)."""
    return [param for params, _ in BACKENDS.values() for param in params]


def make_backend(name: str, request: BackendRequest) -> PlantBackend:
    """Backend `name` of the registry (BackendConfigError naming 'backend' for an unknown name)."""
    entry = BACKENDS.get(name)
    if entry is None:
        raise BackendConfigError("backend", f"must be one of {', '.join(BACKENDS)}, got '{name}'")
    return entry[1](request)
