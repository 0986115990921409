"""rosbag2 (MCAP) input/output without rclpy: typestore, crash-tolerant writer, readers, bag info.

Bags are rosbag2 directories written with ``rosbags`` (format version 9, MCAP storage): one
``<dir>/<dir name>.mcap`` file plus ``metadata.yaml``. Every channel carries its schema (the full
``ros2msg`` definition with dependencies, as ``ros2 bag record`` writes it), so Foxglove, the
``mcap`` CLI and ``mcap_ros2`` decode the cdpr_msgs types without this workspace installed.

Crash tolerance (verified with rosbags 0.11.9, see tests/test_bag_tools.py):
- rosbags' ``McapWriter`` keeps the current MCAP chunk in memory (``BytesIO``) and writes it only
  when it exceeds 1 MiB or at ``close()``; the summary section, the footer and ``metadata.yaml``
  are written only by ``close()``. A SIGKILL therefore loses up to 1 MiB of messages and leaves a
  file that rosbags' reader refuses (no footer) and no ``metadata.yaml``.
- :class:`BagWriter` closes the pending chunk (a complete Chunk record with its MessageIndex
  records) and flushes the Python file buffer every ``flush_period`` seconds (default 0.5 s)
  and on :meth:`BagWriter.flush`. After a SIGKILL the file holds every message written up to
  the last flush, followed by nothing or a partially written record. The OS page cache keeps
  flushed data across a process kill; power loss is out of scope (no fsync).
- :func:`read_bag` and :func:`bag_info` open complete bags with rosbags' indexed reader and fall
  back to the ``mcap`` library's sequential :class:`mcap.stream_reader.StreamReader` when
  ``metadata.yaml`` is missing or the MCAP file has no footer/summary. The stream reader only
  yields the records of a chunk after the whole chunk record was read, so a truncated tail is
  dropped as a unit. :func:`reindex_bag` rewrites such a bag into a complete one.

Message order of every reader here: by timestamp, ties by topic name, ties within a topic in
write order; identical for the indexed and the recovery path.
"""

from __future__ import annotations

import itertools
import os
import shutil
import struct
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

STORE = Stores.ROS2_JAZZY
MCAP_MAGIC = b"\x89MCAP0\r\n"
CDR_HEADER_SIZE = 4
_STAMP_TYPES = ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")


class BagError(RuntimeError):
    """A bag that cannot be opened or written; the message names the path and the reason."""


# ---- typestore --------------------------------------------------------------------------------
def _source_msg_dir(package: str) -> Path | None:
    """ros2_ws/src/<package>/msg of this workspace (used when the package is not installed)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "ros2_ws" / "src" / package / "msg"
        if candidate.is_dir():
            return candidate
        candidate = parent / package / "msg"
        if parent.name == "src" and candidate.is_dir():
            return candidate
    return None


def msg_directory(package: str) -> Path | None:
    """Directory with ``<package>``'s .msg files: the ament share folder, else the source tree."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # pragma: no cover - ament_index_python is part of every ROS install
        share = None
    else:
        try:
            share = Path(get_package_share_directory(package)) / "msg"
        except (PackageNotFoundError, ValueError, LookupError):
            share = None
    if share is not None and share.is_dir() and any(share.glob("*.msg")):
        return share
    return _source_msg_dir(package)


def register_msg_files(typestore: Typestore, package: str, directory: Path | str | None = None) -> list[str]:
    """Register every ``<directory>/*.msg`` of ``package`` as ``package/msg/<Name>``.

    Returns the registered type names (sorted). Types already in the store are kept as they are.
    """
    folder = Path(directory) if directory is not None else msg_directory(package)
    if folder is None or not folder.is_dir():
        raise BagError(f"no .msg files found for package '{package}' (ament index or source tree)")
    types: dict[str, Any] = {}
    for path in sorted(folder.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), f"{package}/msg/{path.stem}"))
    new = {name: value for name, value in types.items() if name not in typestore.fielddefs}
    typestore.register(new)
    return sorted(types)


def make_typestore(packages: Sequence[str] = ("cdpr_msgs",)) -> Typestore:
    """rosbags typestore of ROS 2 Jazzy plus the types of ``packages`` read from their .msg files."""
    typestore = get_typestore(STORE)
    for package in packages:
        register_msg_files(typestore, package)
    return typestore


def _referenced_types(typestore: Typestore, msgtype: str) -> Iterator[str]:
    for _name, (_kind, detail) in typestore.fielddefs[msgtype][1]:
        inner = detail
        while isinstance(inner, tuple) and len(inner) == 2 and isinstance(inner[0], tuple):
            _kind, inner = inner[0]  # array/sequence: ((nodetype, detail), size)
        if isinstance(inner, str):
            yield inner


def ensure_type(typestore: Typestore, msgtype: str, _depth: int = 0) -> bool:
    """Make ``msgtype`` (and what it references) known to ``typestore``, registering the .msg
    files of its package from the ament index when needed. False when a definition is missing."""
    if _depth > 32:
        return False
    if msgtype not in typestore.fielddefs:
        package, _, _name = msgtype.partition("/")
        try:
            register_msg_files(typestore, package)
        except (BagError, ValueError, KeyError):
            return False
        if msgtype not in typestore.fielddefs:
            return False
    return all(
        ensure_type(typestore, dep, _depth + 1)
        for dep in _referenced_types(typestore, msgtype)
        if dep not in typestore.fielddefs
    )


def register_definition(typestore: Typestore, msgtype: str, msgdef: str) -> bool:
    """Register the types of a full ros2msg definition as embedded in a bag (MSG: sections)."""
    if msgtype in typestore.fielddefs:
        return True
    try:
        types = get_types_from_msg(msgdef, msgtype)
    except Exception:  # noqa: BLE001 - malformed or IDL definition: caller falls back
        return False
    typestore.register({k: v for k, v in types.items() if k not in typestore.fielddefs})
    return msgtype in typestore.fielddefs


def _qos_time(duration: Any) -> Any:
    from rosbags.interfaces import QosTime

    ns = int(getattr(duration, "nanoseconds", 0))
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def qos_from_profile(profile: Any) -> Any:
    """rclpy QoSProfile (e.g. of an endpoint from get_publishers_info_by_topic) -> rosbags Qos
    (the policies' integer values are the same rmw enums in both)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability

    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        _qos_time(profile.deadline),
        _qos_time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        _qos_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def replay_qos(offered: Sequence[Any], default: Any) -> Any:
    """Publisher QoSProfile to replay a topic recorded with ``offered`` (rosbags Qos): reliable /
    transient-local only when every recorded publisher offered it (what ros2 bag play does), the
    history depth of ``default`` (DDS discovery does not carry the publishers' depth: it is
    recorded as 0); ``default`` when the bag recorded none."""
    if not offered:
        return default
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(q.reliability.name == "RELIABLE" for q in offered)
    latched = all(q.durability.name == "TRANSIENT_LOCAL" for q in offered)
    return QoSProfile(
        history=default.history,
        depth=default.depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def leading_stamp(typestore: Typestore, msgtype: str) -> bool:
    """True when the first field of ``msgtype`` is a std_msgs/Header or builtin_interfaces/Time,
    i.e. when :func:`cdr_leading_stamp_ns` reads its stamp."""
    fields = typestore.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    _name, (_kind, detail) = fields[1][0]
    return detail in _STAMP_TYPES


def cdr_leading_stamp_ns(raw: bytes | memoryview) -> int:
    """Stamp [ns] of a CDR message whose first field is a Header or Time (sec int32, nanosec
    uint32 right after the 4-byte encapsulation header); no deserialisation."""
    if len(raw) < CDR_HEADER_SIZE + 8:
        raise ValueError("CDR message too short for a stamp")
    endian = "<" if raw[1] & 1 else ">"
    sec, nanosec = struct.unpack_from(endian + "iI", raw, CDR_HEADER_SIZE)
    return sec * 1_000_000_000 + nanosec


# ---- writer ---------------------------------------------------------------------------------
class BagWriter:
    """rosbag2 v9 MCAP writer taking raw CDR bytes; connections are added per (topic, type) on
    first use; the pending chunk is flushed to disk every ``flush_period`` seconds.

    Use as a context manager or call :meth:`close`; after a crash the bag is still readable with
    :func:`read_bag` up to the last flush.
    """

    def __init__(
        self,
        path: Path | str,
        typestore: Typestore | None = None,
        flush_period: float = 0.5,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.typestore = typestore if typestore is not None else make_typestore()
        self.flush_period = float(flush_period)
        self.counts: dict[tuple[str, str], int] = {}
        self._connections: dict[tuple[str, str], Any] = {}
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(str(key), str(value))
        try:
            self._writer.open()
        except Exception as exc:
            raise BagError(f"cannot create bag {self.path}: {exc}") from exc
        self._last_flush = time.monotonic()
        self.closed = False

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}.mcap"

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Any] = ()) -> Any:
        """Add the connection (topic, msgtype) with its embedded definition and the publishers'
        QoS (rosbags Qos, see :func:`qos_from_profile`; metadata.yaml offered_qos_profiles as
        rosbag2 writes them); idempotent."""
        key = (topic, msgtype)
        if key not in self._connections:
            if not ensure_type(self.typestore, msgtype):
                raise BagError(
                    f"no message definition for type '{msgtype}' (topic {topic}); "
                    "install its package or register its .msg files"
                )
            self._connections[key] = self._writer.add_connection(
                topic, msgtype, typestore=self.typestore, offered_qos_profiles=list(offered_qos)
            )
            self.counts[key] = 0
        return self._connections[key]

    def write(self, topic: str, msgtype: str, t_ns: int, raw: bytes | memoryview) -> None:
        """Write one serialized (CDR) message with timestamp ``t_ns`` [ns]."""
        if self.closed:
            raise BagError(f"bag {self.path} is closed")
        connection = self.add_topic(topic, msgtype)
        self._writer.write(connection, int(t_ns), bytes(raw))
        self.counts[(topic, msgtype)] += 1
        if self.flush_period >= 0 and time.monotonic() - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Write the pending MCAP chunk as a complete Chunk record and flush the file buffer.

        Relies on rosbags' McapWriter internals (``chunk``, ``close_chunk``, ``bio``; checked
        for rosbags 0.11.9); with another storage it only flushes what the storage exposes.
        """
        self._last_flush = time.monotonic()
        storage = getattr(self._writer, "storage", None)
        if storage is None:
            return
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and getattr(chunk, "msgs", None) and hasattr(storage, "close_chunk"):
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None and hasattr(bio, "flush"):
            bio.flush()

    def close(self) -> None:
        """Write the summary, footer and metadata.yaml (idempotent)."""
        if self.closed:
            return
        self.closed = True
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *_exc: Any) -> None:
        self.close()


# ---- reading --------------------------------------------------------------------------------
class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    t_ns: int
    raw: bytes


@dataclass(frozen=True)
class BagConnection:
    topic: str
    msgtype: str
    msgdef: str
    encoding: str = "ros2msg"
    offered_qos: tuple = ()  # rosbags Qos of the publishers when recorded (metadata.yaml offered_qos_profiles)


@dataclass
class _OpenBag:
    storage: str
    files: list[Path]
    complete: bool
    connections: list[BagConnection]
    messages: Iterable[BagMessage]
    ros_distro: str = ""


def _mcap_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"bag {path} does not exist")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"bag {path}: no metadata.yaml and no .mcap file")
    return files


def _has_footer(path: Path) -> bool:
    size = path.stat().st_size
    if size < 37 + 8:
        return False
    with path.open("rb") as handle:
        handle.seek(-8, os.SEEK_END)
        return handle.read(8) == MCAP_MAGIC


def _canonical_order(messages: Iterable[BagMessage]) -> Iterator[BagMessage]:
    """Time-ordered stream -> ties in time sorted by topic (stable)."""
    for _t, group in itertools.groupby(messages, key=lambda m: m.t_ns):
        yield from sorted(group, key=lambda m: m.topic)


def _open_indexed(path: Path, topics: set[str] | None) -> _OpenBag:
    reader = Reader(path)
    reader.open()
    connections = [
        BagConnection(
            c.topic,
            c.msgtype,
            c.msgdef.data,
            "ros2idl" if c.msgdef.format.name == "IDL" else "ros2msg",
            tuple(getattr(c.ext, "offered_qos_profiles", None) or ()),
        )
        for c in reader.connections
    ]
    selected = [c for c in reader.connections if topics is None or c.topic in topics]
    storages = getattr(reader.storage, "storages", [])
    files = [Path(s.path) for s in storages if getattr(s, "path", None) is not None]
    distro = str(reader.ros_distro or "")

    def generate() -> Iterator[BagMessage]:
        try:
            if selected:
                for conn, t_ns, raw in reader.messages(connections=selected):
                    yield BagMessage(conn.topic, conn.msgtype, t_ns, bytes(raw))
        finally:
            reader.close()

    storage = "sqlite3" if any(p.suffix == ".db3" for p in files) else "mcap"
    # rosbags reads split bags file by file: merge them in memory (our recorder writes one file)
    stream: Iterable[BagMessage] = generate()
    if len(files) > 1:
        stream = sorted(stream, key=lambda m: m.t_ns)
    return _OpenBag(storage, files, True, connections, _canonical_order(stream), distro)


def _scan_mcap(file: Path, topics: set[str] | None) -> tuple[list[BagConnection], list[BagMessage], bool]:
    """Sequential read of one MCAP file; stops cleanly at a truncated tail.

    Returns (connections, messages in file order, complete: footer reached)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, BagConnection] = {}
    messages: list[BagMessage] = []
    complete = False
    with file.open("rb") as handle:
        try:
            for record in StreamReader(handle, record_size_limit=1 << 31).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    channels[record.id] = BagConnection(
                        record.topic,
                        schema.name if schema else "",
                        schema.data.decode("utf-8", "replace") if schema else "",
                        schema.encoding if schema else "",
                    )
                elif isinstance(record, Message):
                    conn = channels.get(record.channel_id)
                    if conn is not None and (topics is None or conn.topic in topics):
                        messages.append(BagMessage(conn.topic, conn.msgtype, record.log_time, bytes(record.data)))
                elif isinstance(record, Footer):
                    complete = True
        except (McapError, struct.error, EOFError, ValueError, MemoryError):
            complete = False  # truncated tail (crash): keep everything read before it
    return list({(c.topic, c.msgtype): c for c in channels.values()}.values()), messages, complete


def _open_recovery(path: Path, topics: set[str] | None) -> _OpenBag:
    connections: dict[tuple[str, str], BagConnection] = {}
    messages: list[BagMessage] = []
    complete = (path / "metadata.yaml").exists() if path.is_dir() else True
    files = _mcap_files(path)
    for file in files:
        conns, msgs, file_complete = _scan_mcap(file, topics)
        complete = complete and file_complete
        for conn in conns:
            connections.setdefault((conn.topic, conn.msgtype), conn)
        messages.extend(msgs)
    messages.sort(key=lambda m: (m.t_ns, m.topic))  # stable: write order within a topic
    return _OpenBag("mcap", files, complete, list(connections.values()), messages)


def _open(path: Path | str, topics: Iterable[str] | None = None) -> _OpenBag:
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    if path.is_dir() and (path / "metadata.yaml").exists():
        try:
            files = list(path.glob("*.mcap"))
            if all(_has_footer(f) for f in files):
                return _open_indexed(path, wanted)
        except (ReaderError, OSError, KeyError, ValueError):
            pass
    return _open_recovery(path, wanted)


def bag_connections(path: Path | str) -> list[BagConnection]:
    """Connections (topic, type, embedded definition) of a bag."""
    opened = _open(path, topics=())
    list(opened.messages)  # closes the reader
    return opened.connections


def read_bag(path: Path | str, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield (topic, msgtype, t_ns, raw CDR bytes) of a bag directory (or a bare .mcap file),
    optionally only of ``topics``; tolerates bags left behind by a killed recorder."""
    yield from _open(path, topics).messages


def bag_typestore(path: Path | str, typestore: Typestore | None = None) -> Typestore:
    """Typestore able to decode every connection of the bag: cdpr_msgs from its .msg files, the
    Jazzy store, the ament index and finally the definitions embedded in the bag."""
    store = typestore if typestore is not None else make_typestore()
    for conn in bag_connections(path):
        if not ensure_type(store, conn.msgtype) and conn.encoding == "ros2msg":
            register_definition(store, conn.msgtype, conn.msgdef)
    return store


def read_messages(
    path: Path | str, topics: Iterable[str] | None = None, typestore: Typestore | None = None
) -> Iterator[tuple[str, str, int, Any]]:
    """Yield (topic, msgtype, t_ns, message) with messages deserialised by the rosbags typestore
    (dataclass-like objects; arrays as numpy arrays)."""
    store = bag_typestore(path, typestore)
    for topic, msgtype, t_ns, raw in read_bag(path, topics):
        yield topic, msgtype, t_ns, store.deserialize_cdr(raw, msgtype)


# ---- info -----------------------------------------------------------------------------------
@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def frequency(self) -> float | None:
        """Mean rate [Hz] = (count - 1) / (last - first); None with fewer than 2 messages."""
        if self.count < 2 or self.last_ns is None or self.first_ns is None or self.last_ns <= self.first_ns:
            return None
        return (self.count - 1) * 1e9 / (self.last_ns - self.first_ns)


@dataclass
class BagInfo:
    path: Path
    storage: str
    files: list[Path]
    size_bytes: int
    complete: bool
    topics: list[TopicInfo] = field(default_factory=list)
    ros_distro: str = ""

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics)

    @property
    def start_ns(self) -> int | None:
        firsts = [t.first_ns for t in self.topics if t.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [t.last_ns for t in self.topics if t.last_ns is not None]
        return max(lasts) if lasts else None

    @property
    def duration_ns(self) -> int:
        return (self.end_ns - self.start_ns) if self.start_ns is not None else 0

    def topic(self, name: str) -> TopicInfo:
        return next(t for t in self.topics if t.name == name)


def bag_info(path: Path | str) -> BagInfo:
    """Duration, start/end, per-topic count/type/frequency, computed from the messages (so a
    recovered bag without metadata.yaml gets the same report)."""
    path = Path(path)
    opened = _open(path)
    topics = {(c.topic, c.msgtype): TopicInfo(c.topic, c.msgtype) for c in opened.connections}
    for msg in opened.messages:
        info = topics.setdefault((msg.topic, msg.msgtype), TopicInfo(msg.topic, msg.msgtype))
        info.count += 1
        info.first_ns = msg.t_ns if info.first_ns is None else min(info.first_ns, msg.t_ns)
        info.last_ns = msg.t_ns if info.last_ns is None else max(info.last_ns, msg.t_ns)
    size = sum(f.stat().st_size for f in opened.files if f.exists())
    return BagInfo(
        path,
        opened.storage,
        opened.files,
        size,
        opened.complete,
        sorted(topics.values(), key=lambda t: t.name),
        opened.ros_distro,
    )


def _format_time(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    stamp = time.strftime("%b %d %Y %H:%M:%S", time.gmtime(t_ns // 1_000_000_000))
    return f"{stamp}.{t_ns % 1_000_000_000:09d} ({t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d})"


def _format_size(size: int) -> str:
    value = float(size)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.1f} {unit}" if unit != "B" else f"{size} B"
        value /= 1024
    return f"{size} B"  # pragma: no cover


def format_bag_info(info: BagInfo) -> str:
    """Text like ``ros2 bag info`` plus per-topic frequency and the recovery state."""
    duration = info.duration_ns
    lines = [
        f"Files:             {', '.join(f.name for f in info.files)}",
        f"Bag size:          {_format_size(info.size_bytes)}",
        f"Storage id:        {info.storage}",
        f"Complete:          {'yes' if info.complete else 'no (recovered from the MCAP data; run `bag reindex`)'}",
        f"Duration:          {duration // 1_000_000_000}.{duration % 1_000_000_000:09d}s",
        f"Start:             {_format_time(info.start_ns)}",
        f"End:               {_format_time(info.end_ns)}",
        f"Messages:          {info.message_count}",
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    type_width = max((len(t.msgtype) for t in info.topics), default=0)
    for i, topic in enumerate(info.topics):
        rate = f"{topic.frequency:.2f} Hz" if topic.frequency is not None else "-"
        prefix = "Topic information: " if i == 0 else " " * 19
        lines.append(
            f"{prefix}Topic: {topic.name:<{width}} | Type: {topic.msgtype:<{type_width}} | "
            f"Count: {topic.count} | Frequency: {rate} | Serialization Format: cdr"
        )
    if not info.topics:
        lines.append("Topic information: (none)")
    return "\n".join(lines)


# ---- repair ---------------------------------------------------------------------------------
def reindex_bag(path: Path | str, typestore: Typestore | None = None) -> BagInfo:
    """Rewrite a bag left without metadata.yaml/summary (killed recorder) into a complete bag in
    place, keeping every recovered message, its timestamp and the embedded definitions."""
    path = Path(path)
    opened = _open_recovery(path, None)
    store = typestore if typestore is not None else make_typestore()
    for conn in opened.connections:
        if not ensure_type(store, conn.msgtype) and conn.encoding == "ros2msg":
            register_definition(store, conn.msgtype, conn.msgdef)
    staging_root = path.parent / f".{path.name}.reindex"
    if staging_root.exists():
        shutil.rmtree(staging_root)
    staging_root.mkdir()
    staged = staging_root / path.name
    try:
        with BagWriter(staged, store, flush_period=-1) as writer:
            for conn in opened.connections:
                writer.add_topic(conn.topic, conn.msgtype)
            for msg in opened.messages:
                writer.write(*msg)
        for old in opened.files:
            old.unlink()
        (path / "metadata.yaml").unlink(missing_ok=True)
        for new in staged.iterdir():
            shutil.move(str(new), str(path / new.name))
    finally:
        shutil.rmtree(staging_root, ignore_errors=True)
    return bag_info(path)
