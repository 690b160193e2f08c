"""Bags without rosbag2: record, inspect, recover and replay rosbag2 bags with rosbags + rclpy.

rosbag2 has no wheels here, so this module does its job with `rosbags` (pure Python, the
Stores.ROS2_JAZZY typestore) and raw rclpy subscriptions:

- record: the CDR bytes exactly as they came over DDS (``raw=True`` subscriptions) are written
  with the receive time of the node clock (sim time when the node uses it). The message
  definitions are embedded, so rosbags' AnyReader, Foxglove and ``ros2 bag`` read the bag without
  any type registration. Only standard interfaces (the typestore's) can be recorded.
- info / play / read_messages: metadata.yaml plus the storage file, as rosbag2 writes them.

Crash safety (SIGKILL, power cut of the process): rosbags writes metadata.yaml only at close,
keeps the MCAP chunk being filled (up to 1 MiB) in memory and the sqlite3 inserts in one
uncommitted transaction. So the recorder checkpoints every ``CHECKPOINT_PERIOD_S``: it closes
the pending MCAP chunk and flushes the file, or commits the sqlite3 transaction. What a killed
recorder leaves behind is then a complete bag minus metadata.yaml (and, for MCAP, minus the
summary and footer, without which rosbags refuses the file: "File end magic is invalid"), losing
at most the last checkpoint period. ``recover_bag`` salvages it: it scans the MCAP records up to
the first truncated one (or lets sqlite roll back its hot journal), rewrites every complete
message into a fresh bag of the same storage with rosbags' Writer (which writes the index,
footer and metadata.yaml), keeps the original file as ``<file>.orig``, and moves the new one in
its place. ``bag info`` and ``read_messages`` recover a bag that has no metadata.yaml.
"""
from __future__ import annotations

import argparse
import shutil
import sqlite3
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterable, Iterator

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter, decompress, get_qos
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader, Sqlite3Writer
from rosbags.typesys import Stores, get_typestore
from rclpy.clock import Clock as RclpyClock, ClockType
from ruamel.yaml import YAML

from .graph_util import DEFAULT_QOS_DEPTH, GraphError, adapted_qos, message_class, normalize_topic

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}
BAG_VERSION = 9
POLL_PERIOD_S = 0.5
# Bounds what a SIGKILL loses; each checkpoint costs one small MCAP chunk or one sqlite commit.
CHECKPOINT_PERIOD_S = 0.25
ORIGINAL_SUFFIX = ".orig"
NS_PER_S = 1_000_000_000
# rmw's "infinite" duration as rosbag2 writes it into offered_qos_profiles.
INFINITE_QOS_TIME = QosTime(2147483647, 4294967295)
# Placeholder hash for a salvaged type the typestore does not know (its definition is kept).
UNKNOWN_RIHS01 = "RIHS01_" + "0" * 64

MCAP_MAGIC = b"\x89MCAP0\r\n"
MCAP_OP_SCHEMA, MCAP_OP_CHANNEL, MCAP_OP_MESSAGE, MCAP_OP_CHUNK = 0x03, 0x04, 0x05, 0x06
MCAP_OP_FOOTER, MCAP_OP_DATA_END = 0x02, 0x0F
MCAP_RECORD_HEADER = 9      # opcode (1) + length (8)
MCAP_MESSAGE_HEADER = 22    # channel id (2) + sequence (4) + log time (8) + publish time (8)


class BagError(ValueError):
    """A bag directory that cannot be written, read or recovered as asked."""


_TYPESTORE = None


def typestore():
    """The ROS 2 Jazzy typestore (standard interfaces), built once."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


# --------------------------------------------------------------------------------------------
# Recording
# --------------------------------------------------------------------------------------------

def _qos_time(duration) -> QosTime:
    ns = duration.nanoseconds
    if ns >= 2**63 - 1:
        return INFINITE_QOS_TIME
    return QosTime(ns // NS_PER_S, ns % NS_PER_S)


def offered_qos(profile) -> Qos:
    """An rclpy QoSProfile (as the graph reports a publisher's) as rosbags' Qos record.

    rclpy's and rosbags' policy enums share rmw's numbering, so the values carry over.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def is_hidden_topic(topic: str) -> bool:
    """ROS hides names with a component starting with '_' (action and service internals)."""
    return any(part.startswith("_") for part in topic.split("/"))


def checkpoint(writer: Writer) -> None:
    """Push what rosbags holds in memory to the file, so a SIGKILL loses only what came after.

    MCAP: close the chunk being filled (rosbags keeps it in memory until 1 MiB) and flush.
    sqlite3: commit the open transaction (rosbags commits only at close).
    """
    storage = writer.storage
    if isinstance(storage, McapWriter):
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
    elif isinstance(storage, Sqlite3Writer):
        storage.conn.commit()


class BagRecorder:
    """Records topics of the live graph into a rosbag2 bag (mcap or sqlite3).

    The caller spins ``node``; the recorder adds two steady-clock timers to it: one re-polls
    the graph every ``poll_period_s`` (topics that appear later are recorded from then on, once
    they have a publisher, with a QoS matching the publishers: latched topics arrive), one
    checkpoints the bag every CHECKPOINT_PERIOD_S. ``topics=None`` records every topic (hidden
    ones only with ``include_hidden``; ``exclude(topic) -> True`` skips one). Each message is
    written with the time of ``clock`` when its callback runs: by default the node's clock, so
    sim time when the node has use_sim_time, wall time otherwise; pass another rclpy Clock to
    choose. Callbacks may run on several threads: writes are serialized by a lock. ``stop()``
    finalizes the bag.
    """

    def __init__(self, node, out_dir: str | Path, topics: list[str] | None = None,
                 storage: str = "mcap", *, clock=None, exclude: Callable[[str], bool] | None = None,
                 include_hidden: bool = False, qos_depth: int = DEFAULT_QOS_DEPTH,
                 poll_period_s: float = POLL_PERIOD_S) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage must be one of {', '.join(STORAGES)}, got '{storage}'")
        if qos_depth < 1:
            raise BagError(f"qos_depth must be >= 1, got {qos_depth}")
        self.path = Path(out_dir)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; a bag is never overwritten")
        self.storage = storage
        self._node = node
        self._clock = clock if clock is not None else node.get_clock()
        self._wanted = None if topics is None else {normalize_topic(t) for t in topics}
        self._exclude = exclude
        self._include_hidden = include_hidden
        self._qos_depth = qos_depth
        self._lock = threading.Lock()
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._subscriptions: dict[str, object] = {}
        self._counts: dict[str, int] = {}
        self._skipped: dict[str, str] = {}
        self._held: list[tuple[object, str, bytes]] = []
        self._closed = False
        self._timers: list = []
        self.poll()
        # Steady clock: with sim time, node-clock timers would stall until the first /clock.
        steady = RclpyClock(clock_type=ClockType.STEADY_TIME)
        self._timers = [node.create_timer(poll_period_s, self.poll, clock=steady),
                        node.create_timer(CHECKPOINT_PERIOD_S, self._checkpoint, clock=steady)]

    # -- what is being recorded ---------------------------------------------------------------
    @property
    def recording(self) -> dict[str, str]:
        """topic -> type of every topic subscribed so far."""
        return dict(self._types)

    @property
    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    @property
    def skipped(self) -> dict[str, str]:
        """topic -> why it is not recorded (non-standard type, several types on one topic)."""
        return dict(self._skipped)

    @property
    def missing(self) -> list[str]:
        """Requested topics that have not shown up in the graph (with a publisher) yet."""
        if self._wanted is None:
            return []
        return sorted(self._wanted - set(self._types) - set(self._skipped))

    def matched(self) -> set[str]:
        """Topics whose subscription has matched at least one publisher. A subscription exists as
        soon as discovery names the topic, but until it has matched, the publisher's messages
        (volatile durability) are not delivered to it: a run started in between loses its first
        periods from the bag."""
        return {t for t, sub in list(self._subscriptions.items()) if sub.get_publisher_count() > 0}

    # -- discovery ----------------------------------------------------------------------------
    def _wants(self, topic: str) -> bool:
        if self._wanted is not None:
            return topic in self._wanted
        if not self._include_hidden and is_hidden_topic(topic):
            return False
        return not (self._exclude is not None and self._exclude(topic))

    def poll(self) -> list[str]:
        """Subscribe to topics that appeared since the last poll; returns their names."""
        added = []
        for topic, types in self._node.get_topic_names_and_types():
            if topic in self._types or topic in self._skipped or not self._wants(topic):
                continue
            # Wait for a publisher: the subscription's QoS is adapted to what publishers offer.
            publishers = self._node.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            if len(types) != 1:
                self._skipped[topic] = f"several types on one topic: {', '.join(types)}"
                continue
            if self._subscribe(topic, types[0], publishers):
                added.append(topic)
        return added

    def _subscribe(self, topic: str, msgtype: str, publishers) -> bool:
        if msgtype not in typestore().types:
            self._skipped[topic] = f"{msgtype} is not a standard interface (not in the typestore)"
            return False
        try:
            cls = message_class(msgtype)
        except GraphError as exc:
            self._skipped[topic] = str(exc)
            return False
        qos = adapted_qos(self._node, topic, self._qos_depth)
        with self._lock:
            if self._closed:
                return False
            connection = self._writer.add_connection(
                topic, msgtype, typestore=typestore(),
                offered_qos_profiles=[offered_qos(p.qos_profile) for p in publishers])
            self._connections[topic] = connection
            self._types[topic] = msgtype
            self._counts[topic] = 0
        self._subscriptions[topic] = self._node.create_subscription(
            cls, topic, lambda data, c=connection, t=topic: self._on_message(c, t, data), qos,
            raw=True)
        return True

    # -- writing ------------------------------------------------------------------------------
    def _on_message(self, connection, topic: str, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            stamp = self._clock.now().nanoseconds
            if stamp == 0:
                # Sim time before the first /clock: hold the message, stamp it with the first
                # non-zero time (dropping it would lose data, stamping it 0 would stretch the bag).
                self._held.append((connection, topic, data))
                return
            self._write_held(stamp)
            self._write(connection, topic, stamp, data)

    def _write(self, connection, topic: str, stamp: int, data: bytes) -> None:
        self._writer.write(connection, stamp, data)
        self._counts[topic] += 1

    def _write_held(self, stamp: int) -> None:
        for connection, topic, data in self._held:
            self._write(connection, topic, stamp, data)
        self._held.clear()

    def _checkpoint(self) -> None:
        with self._lock:
            if not self._closed:
                checkpoint(self._writer)

    def stop(self) -> dict[str, int]:
        """Finalize the bag (index, summary, metadata.yaml); idempotent. Returns counts per topic."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._write_held(0)
                self._writer.close()
        self._release_ros_handles()
        return self.counts

    def _release_ros_handles(self) -> None:
        # After a signal the context is already shut down and destroy_* may raise: the bag is
        # finalized by then, so these are best effort.
        handles = [(self._node.destroy_timer, t) for t in self._timers]
        handles += [(self._node.destroy_subscription, s) for s in self._subscriptions.values()]
        for destroy, handle in handles:
            try:
                destroy(handle)
            except Exception:
                pass
        self._subscriptions.clear()

    def __enter__(self) -> "BagRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


# --------------------------------------------------------------------------------------------
# Recovery
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RecoveryReport:
    """What ``recover_bag`` did to a bag that had no metadata.yaml."""
    storage: str
    messages: int
    topics: dict[str, int]
    original: Path          # the storage file as the crash left it
    dropped_bytes: int      # trailing bytes that formed no complete record (MCAP)


@dataclass
class _SalvagedChannel:
    topic: str
    msgtype: str
    msgdef: str
    serialization_format: str
    qos: list[Qos]


@dataclass
class _Salvage:
    """A crashed storage file read as a stream: channels then their messages, in file order."""
    channels: dict[int, _SalvagedChannel] = field(default_factory=dict)
    dropped_bytes: int = 0


def storage_file(bag_dir: Path) -> Path:
    """The one .mcap / .db3 file of a bag directory."""
    files = sorted(p for p in bag_dir.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())
    if not files:
        raise BagError(f"{bag_dir} holds no .mcap or .db3 file: not a bag")
    if len(files) > 1:
        raise BagError(f"{bag_dir} holds several storage files ({', '.join(p.name for p in files)});"
                       " recovery handles single-file bags only")
    return files[0]


def _mcap_records(buf, start: int, end: int) -> Iterator[tuple[int, memoryview]]:
    """(opcode, payload) of each complete record in buf[start:end] (the inside of a chunk)."""
    pos = start
    while pos + MCAP_RECORD_HEADER <= end:
        opcode = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        payload_end = pos + MCAP_RECORD_HEADER + length
        if payload_end > end:
            return
        yield opcode, buf[pos + MCAP_RECORD_HEADER:payload_end]
        pos = payload_end


def _mcap_file_records(fh, size: int, salvage: _Salvage) -> Iterator[tuple[int, memoryview]]:
    """(opcode, payload) of each complete top-level record, read as a stream.

    Ends at the Data End / Footer record of a closed file, or at the first record the crash cut
    short (its length runs past the end of the file); salvage.dropped_bytes counts the rest.
    """
    pos = len(MCAP_MAGIC)
    fh.seek(pos)
    while True:
        header = fh.read(MCAP_RECORD_HEADER)
        if len(header) < MCAP_RECORD_HEADER:
            break
        opcode = header[0]
        (length,) = struct.unpack_from("<Q", header, 1)
        if opcode in (MCAP_OP_FOOTER, MCAP_OP_DATA_END):
            salvage.dropped_bytes = 0
            return
        if pos + MCAP_RECORD_HEADER + length > size:
            break
        payload = fh.read(length)
        if len(payload) < length:
            break
        yield opcode, memoryview(payload)
        pos += MCAP_RECORD_HEADER + length
    salvage.dropped_bytes = size - pos


def _mcap_string(payload, offset: int) -> tuple[str, int]:
    (length,) = struct.unpack_from("<I", payload, offset)
    start = offset + 4
    return bytes(payload[start:start + length]).decode(), start + length


def _mcap_chunk_records(payload) -> memoryview:
    """The records inside a Chunk record (decompressed when the chunk is compressed)."""
    _, _, uncompressed_size, crc = struct.unpack_from("<QQQI", payload, 0)
    compression, offset = _mcap_string(payload, 28)
    (length,) = struct.unpack_from("<Q", payload, offset)
    records = payload[offset + 8:offset + 8 + length]
    if compression:
        records = memoryview(decompress(bytes(records), compression, uncompressed_size, crc))
    return records


def _salvage_mcap(path: Path, salvage: _Salvage) -> Iterator[tuple[int, int, bytes]]:
    """Yield (channel id, log time, data) of every complete message; fill salvage.channels."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f"{path} is not an MCAP file (bad or missing magic)")
        schemas: dict[int, tuple[str, str]] = {}
        for opcode, payload in _mcap_file_records(fh, size, salvage):
            if opcode == MCAP_OP_CHUNK:
                records = _mcap_chunk_records(payload)
                for op, rec in _mcap_records(records, 0, len(records)):
                    yield from _salvage_mcap_record(op, rec, schemas, salvage)
            else:
                yield from _salvage_mcap_record(opcode, payload, schemas, salvage)


def _salvage_mcap_record(opcode: int, rec, schemas: dict[int, tuple[str, str]],
                         salvage: _Salvage) -> Iterator[tuple[int, int, bytes]]:
    if opcode == MCAP_OP_SCHEMA:
        (schema_id,) = struct.unpack_from("<H", rec, 0)
        name, offset = _mcap_string(rec, 2)
        _, offset = _mcap_string(rec, offset)  # encoding: ros2msg / ros2idl, kept in the text
        (length,) = struct.unpack_from("<I", rec, offset)
        schemas[schema_id] = (name, bytes(rec[offset + 4:offset + 4 + length]).decode())
    elif opcode == MCAP_OP_CHANNEL:
        channel_id, schema_id = struct.unpack_from("<HH", rec, 0)
        topic, offset = _mcap_string(rec, 4)
        encoding, offset = _mcap_string(rec, offset)
        (length,) = struct.unpack_from("<I", rec, offset)
        metadata = bytes(rec[offset + 4:offset + 4 + length])
        msgtype, msgdef = schemas.get(schema_id, ("", ""))
        salvage.channels[channel_id] = _SalvagedChannel(topic, msgtype, msgdef, encoding,
                                                        get_qos(metadata))
    elif opcode == MCAP_OP_MESSAGE:
        channel_id, _, log_time, _ = struct.unpack_from("<HIQQ", rec, 0)
        if channel_id in salvage.channels:
            yield channel_id, log_time, bytes(rec[MCAP_MESSAGE_HEADER:])


def _salvage_sqlite3(path: Path, salvage: _Salvage) -> Iterator[tuple[int, int, bytes]]:
    # Opening read-write and reading once makes sqlite roll back the hot journal a killed
    # writer leaves; rosbags opens the file immutable and would read the torn pages as they are.
    try:
        with sqlite3.connect(path) as conn:
            conn.execute("SELECT count(*) FROM messages").fetchone()
        conn.close()
    except sqlite3.DatabaseError as exc:
        raise BagError(f"{path} is not a readable rosbag2 sqlite3 file: {exc}") from exc
    reader = Sqlite3Reader(path)
    reader.open()
    try:
        for conn in reader.connections:
            salvage.channels[conn.id] = _SalvagedChannel(
                conn.topic, conn.msgtype, conn.msgdef.data, conn.ext.serialization_format,
                list(conn.ext.offered_qos_profiles))
        for conn, timestamp, data in reader.messages(reader.connections):
            yield conn.id, timestamp, bytes(data)
    finally:
        reader.close()


def _add_salvaged_connection(writer: Writer, channel: _SalvagedChannel):
    store = typestore()
    if channel.msgtype in store.types:
        msgdef = channel.msgdef or store.generate_msgdef(channel.msgtype, ros_version=2)[0]
        rihs01 = store.hash_rihs01(channel.msgtype)
    elif channel.msgdef:
        msgdef, rihs01 = channel.msgdef, UNKNOWN_RIHS01
    else:
        return None  # no definition anywhere: such messages could never be read
    return writer.add_connection(channel.topic, channel.msgtype, msgdef=msgdef, rihs01=rihs01,
                                 serialization_format=channel.serialization_format,
                                 offered_qos_profiles=channel.qos)


def _rewrite(messages: Iterable[tuple[int, int, bytes]], salvage: _Salvage, out: Path,
             storage: str) -> dict[str, int]:
    writer = Writer(out, version=BAG_VERSION, storage_plugin=STORAGES[storage])
    writer.open()
    connections: dict[int, object] = {}
    counts: dict[str, int] = {}
    try:
        for channel_id, log_time, data in messages:
            if channel_id not in connections:
                channel = salvage.channels[channel_id]
                connections[channel_id] = _add_salvaged_connection(writer, channel)
                counts.setdefault(channel.topic, 0)
            connection = connections[channel_id]
            if connection is not None:
                writer.write(connection, log_time, data)
                counts[connection.topic] += 1
        for channel_id, channel in salvage.channels.items():  # topics that had no message yet
            if channel_id not in connections:
                connections[channel_id] = _add_salvaged_connection(writer, channel)
                counts.setdefault(channel.topic, 0)
    except BaseException:
        writer.abort()
        raise
    writer.close()
    return counts


def recover_bag(bag_dir: str | Path) -> RecoveryReport | None:
    """Make a bag cut short by SIGKILL readable again; None when it has its metadata.yaml.

    Every complete message in the storage file is kept; the original file is kept beside the
    new one as ``<file>.orig``. Safe to repeat: metadata.yaml is moved in last.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise FileNotFoundError(f"no bag directory {bag_dir}")
    if (bag_dir / "metadata.yaml").exists():
        return None
    original = storage_file(bag_dir)
    storage = STORAGE_SUFFIXES[original.suffix]
    salvage = _Salvage()
    messages = (_salvage_mcap if storage == "mcap" else _salvage_sqlite3)(original, salvage)
    work = bag_dir / ".recovering"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    try:
        out = work / original.stem
        counts = _rewrite(messages, salvage, out, storage)
        kept = original.with_name(original.name + ORIGINAL_SUFFIX)
        original.replace(kept)
        (out / f"{original.stem}{original.suffix}").replace(original)
        (out / "metadata.yaml").replace(bag_dir / "metadata.yaml")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return RecoveryReport(storage=storage, messages=sum(counts.values()), topics=counts,
                          original=kept, dropped_bytes=salvage.dropped_bytes)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSummary:
    name: str
    type: str
    count: int
    serialization_format: str


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str
    files: list[str]
    size_bytes: int
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicSummary]
    ros_distro: str
    recovery: RecoveryReport | None = None

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns


def _load_metadata(bag_dir: Path) -> dict:
    path = bag_dir / "metadata.yaml"
    try:
        return YAML(typ="safe").load(path.read_text())["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError) as exc:
        raise BagError(f"cannot read {path}: {exc}") from exc


def bag_info(bag_dir: str | Path, recover: bool = True) -> BagInfo:
    """Topics, types, counts, storage and time span of a bag (recovering it first if needed)."""
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise FileNotFoundError(f"no bag directory {bag_dir}")
    report = recover_bag(bag_dir) if recover else None
    meta = _load_metadata(bag_dir)
    try:
        return _info_from_metadata(bag_dir, meta, report)
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{bag_dir / 'metadata.yaml'} is not rosbag2 metadata: missing or bad {exc}") from exc


def _info_from_metadata(bag_dir: Path, meta: dict, report: RecoveryReport | None) -> BagInfo:
    files = [Path(p).name for p in meta["relative_file_paths"]]
    count = int(meta["message_count"])
    start = int(meta["starting_time"]["nanoseconds_since_epoch"]) if count else 0
    topics = [TopicSummary(t["topic_metadata"]["name"], t["topic_metadata"]["type"],
                           int(t["message_count"]), t["topic_metadata"]["serialization_format"])
              for t in meta["topics_with_message_count"]]
    return BagInfo(path=bag_dir, storage=meta["storage_identifier"], files=files,
                   size_bytes=sum((bag_dir / f).stat().st_size for f in files if (bag_dir / f).exists()),
                   start_ns=start, end_ns=start + int(meta["duration"]["nanoseconds"]),
                   message_count=count, topics=sorted(topics, key=lambda t: t.name),
                   ros_distro=str(meta.get("ros_distro", "")), recovery=report)


def _format_stamp(ns: int) -> str:
    seconds = ns / NS_PER_S
    return f"{datetime.fromtimestamp(seconds).strftime('%b %d %Y %H:%M:%S.%f')[:-3]} ({seconds:.9f})"


def _format_size(size: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{size} B"
        size /= 1024
    return f"{size} B"


def format_info(info: BagInfo) -> str:
    """The bag summary in the layout of ``ros2 bag info``."""
    lines = [f"Files:             {', '.join(info.files)}",
             f"Bag size:          {_format_size(info.size_bytes)}",
             f"Storage id:        {info.storage}",
             f"ROS Distro:        {info.ros_distro}",
             f"Duration:          {info.duration_ns / NS_PER_S:.9f}s",
             f"Start:             {_format_stamp(info.start_ns)}",
             f"End:               {_format_stamp(info.end_ns)}",
             f"Messages:          {info.message_count}"]
    width = max((len(t.name) for t in info.topics), default=0)
    type_width = max((len(t.type) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(f"{head}Topic: {t.name:<{width}} | Type: {t.type:<{type_width}} | "
                     f"Count: {t.count} | Serialization Format: {t.serialization_format}")
    if not info.topics:
        lines.append("Topic information: ")
    if info.recovery is not None:
        r = info.recovery
        lines.append(f"Recovered:         metadata.yaml was missing (recorder killed); rebuilt from "
                     f"{r.messages} complete messages, {r.dropped_bytes} trailing bytes dropped, "
                     f"original kept as {r.original.name}")
    return "\n".join(lines)


def read_messages(bag_dir: str | Path, topics: Iterable[str] | None = None,
                  recover: bool = True) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time ns, deserialized message)] in log-time order.

    Uses rosbags' AnyReader with the definitions embedded in the bag (no type registration).
    Every requested topic is a key, with an empty list when the bag has none of it;
    ``topics=None`` reads all. A bag without metadata.yaml is recovered first (see recover_bag).
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    bag_dir = Path(bag_dir)
    if recover and bag_dir.is_dir():
        recover_bag(bag_dir)
    wanted = None if topics is None else [normalize_topic(t) for t in topics]
    result: dict[str, list[tuple[int, object]]] = {t: [] for t in (wanted or [])}
    try:
        with AnyReader([bag_dir]) as reader:
            connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for connection, timestamp, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                result.setdefault(connection.topic, []).append((timestamp, msg))
    except (AnyReaderError, ReaderError) as exc:
        raise BagError(f"cannot read bag {bag_dir}: {exc}") from exc
    return result


# --------------------------------------------------------------------------------------------
# Playback
# --------------------------------------------------------------------------------------------

def _playback_qos(recorded: list[Qos], depth: int):
    """RELIABLE (matches reliable and best-effort readers); latched if it was recorded latched."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    latched = bool(recorded) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in recorded)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _clock_message(ns: int):
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    return Clock(clock=Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S))


class _Player:
    """Publishes a bag's raw messages on the wall-clock schedule of their log times / rate."""

    def __init__(self, node, reader: Reader, topics: set[str] | None, rate: float,
                 clock_hz: float | None, depth: int) -> None:
        self.node = node
        self.rate = rate
        self.clock_period = None if clock_hz is None else 1.0 / clock_hz
        self.connections = [c for c in reader.connections
                            if (topics is None or c.topic in topics)
                            and not (clock_hz is not None and c.topic == "/clock")]
        self.publishers: dict[str, object] = {}
        for c in self.connections:
            if c.topic not in self.publishers:
                self.publishers[c.topic] = node.create_publisher(
                    message_class(c.msgtype), c.topic,
                    _playback_qos(list(c.ext.offered_qos_profiles), depth))
        self.clock_pub = None
        if clock_hz is not None:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = node.create_publisher(Clock, "/clock", 10)
        self.counts = {topic: 0 for topic in self.publishers}
        self.last_clock_ns = -1

    def all_publishers(self) -> list:
        return list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else [])

    def publish_clock(self, ns: int) -> None:
        if self.clock_pub is not None and ns > self.last_clock_ns:
            self.clock_pub.publish(_clock_message(ns))
            self.last_clock_ns = ns

    def wait_until(self, wall_target: float, wall_t0: float, bag_t0: int,
                   running: Callable[[], bool]) -> bool:
        """Sleep until wall_target, ticking /clock meanwhile; False if asked to stop."""
        next_tick = time.monotonic()
        while running():
            now = time.monotonic()
            if now >= wall_target:
                return True
            wake = wall_target
            if self.clock_period is not None:
                if now >= next_tick:
                    self.publish_clock(bag_t0 + int((now - wall_t0) * self.rate * NS_PER_S))
                    next_tick = now + self.clock_period
                wake = min(wake, next_tick)
            time.sleep(min(max(wake - now, 0.0), 0.05))
        return False

    def play_once(self, reader: Reader, running: Callable[[], bool]) -> bool:
        wall_t0 = None
        bag_t0 = 0
        for connection, timestamp, data in reader.messages(connections=self.connections):
            if wall_t0 is None:
                wall_t0, bag_t0 = time.monotonic(), timestamp
            target = wall_t0 + (timestamp - bag_t0) / NS_PER_S / self.rate
            if not self.wait_until(target, wall_t0, bag_t0, running):
                return False
            self.publish_clock(timestamp)
            self.publishers[connection.topic].publish(bytes(data))
            self.counts[connection.topic] += 1
        return True


def _sleep_while(running: Callable[[], bool], seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while running() and (left := deadline - time.monotonic()) > 0:
        time.sleep(min(left, 0.05))


def _wait_for_subscribers(publishers: list, minimum: int, timeout_s: float,
                          running: Callable[[], bool]) -> None:
    deadline = time.monotonic() + timeout_s
    while running() and time.monotonic() < deadline:
        if all(p.get_subscription_count() >= minimum for p in publishers):
            return
        time.sleep(0.02)


def play_bag(node, bag_dir: str | Path, *, rate: float = 1.0, clock_hz: float | None = None,
             topics: Iterable[str] | None = None, loop: bool = False, delay_s: float = 0.0,
             wait_for_subscribers_s: float = 0.0, min_subscribers: int = 1,
             qos_depth: int = DEFAULT_QOS_DEPTH,
             running: Callable[[], bool] | None = None) -> dict[str, int]:
    """Publish a bag's recorded bytes with their recorded timing scaled by 1/rate.

    ``clock_hz``: also publish /clock (rosgraph_msgs/Clock) from the bag's log times, before each
    message and at this rate in between (a /clock recorded in the bag is then not replayed).
    ``delay_s`` / ``wait_for_subscribers_s`` give discovery time before the first message (the
    latter ends early once every topic has ``min_subscribers`` subscribers). Stops when
    ``running()`` turns false (default: while the node's context is ok). Returns the messages
    published per topic.
    """
    if not rate > 0:
        raise BagError(f"rate must be > 0, got {rate}")
    if clock_hz is not None and not clock_hz > 0:
        raise BagError(f"clock rate must be > 0 Hz, got {clock_hz}")
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise FileNotFoundError(f"no bag directory {bag_dir}")
    recover_bag(bag_dir)
    running = running or node.context.ok
    wanted = None if topics is None else {normalize_topic(t) for t in topics}
    try:
        reader = Reader(bag_dir)
        reader.open()
    except ReaderError as exc:
        raise BagError(f"cannot read bag {bag_dir}: {exc}") from exc
    try:
        player = _Player(node, reader, wanted, rate, clock_hz, qos_depth)
        if wanted is not None and (unknown := wanted - set(player.publishers)):
            raise BagError(f"topics not in the bag: {', '.join(sorted(unknown))}")
        _sleep_while(running, delay_s)
        _wait_for_subscribers(player.all_publishers(), min_subscribers, wait_for_subscribers_s,
                              running)
        while player.play_once(reader, running) and loop and running():
            pass
    finally:
        reader.close()
    # Reliable delivery of the last messages before the publishers go away with the process.
    for publisher in player.all_publishers():
        try:
            publisher.wait_for_all_acked(_duration(2.0))
        except Exception:  # context shut down by a signal
            pass
    return dict(player.counts)


def _duration(seconds: float):
    from rclpy.duration import Duration
    return Duration(nanoseconds=int(seconds * NS_PER_S))


# --------------------------------------------------------------------------------------------
# Verbs
# --------------------------------------------------------------------------------------------

def _default_bag_name() -> str:
    return datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def _cmd_record(args: argparse.Namespace, extra: list[str]) -> int:
    import re
    from .graph_util import cli_node, spin_until, stop_on_signals
    if args.all == bool(args.topics):
        raise BagError("bag record: give either -a/--all or a list of topics")
    exclude = re.compile(args.exclude).search if args.exclude else None
    out = Path(args.output or _default_bag_name())
    with stop_on_signals() as stop, cli_node("omniguide_bag_record", use_sim_time=args.use_sim_time) as node:
        recorder = BagRecorder(node, out, None if args.all else args.topics, args.storage,
                               exclude=exclude, include_hidden=args.include_hidden,
                               qos_depth=args.qos_depth)
        print(f"[bag record] recording to {out} ({args.storage}); Ctrl-C to stop", file=sys.stderr,
              flush=True)
        start = time.monotonic()
        try:
            spin_until(node, lambda: stop.is_set() or (
                args.duration is not None and time.monotonic() - start >= args.duration))
        finally:
            counts = recorder.stop()
    for topic, count in sorted(counts.items()):
        print(f"{topic}: {count}")
    for topic, reason in sorted(recorder.skipped.items()):
        print(f"[bag record] not recorded {topic}: {reason}", file=sys.stderr)
    for topic in recorder.missing:
        print(f"[bag record] never appeared: {topic}", file=sys.stderr)
    return 0


def _cmd_info(args: argparse.Namespace, extra: list[str]) -> int:
    print(format_info(bag_info(args.bag, recover=not args.no_recover)))
    return 0


def _cmd_recover(args: argparse.Namespace, extra: list[str]) -> int:
    report = recover_bag(args.bag)
    if report is None:
        print(f"{args.bag}: intact (metadata.yaml present), nothing to do")
    else:
        print(f"{args.bag}: recovered {report.messages} messages "
              f"({', '.join(f'{t}: {n}' for t, n in sorted(report.topics.items()))}); "
              f"{report.dropped_bytes} trailing bytes dropped; original kept as {report.original.name}")
    return 0


def _cmd_play(args: argparse.Namespace, extra: list[str]) -> int:
    from .graph_util import cli_node, stop_on_signals
    with stop_on_signals() as stop, cli_node("omniguide_bag_play") as node:
        counts = play_bag(node, args.bag, rate=args.rate,
                          clock_hz=args.clock_hz if args.clock else None, topics=args.topics,
                          loop=args.loop, delay_s=args.delay,
                          wait_for_subscribers_s=args.wait_for_subscribers,
                          min_subscribers=args.min_subscribers,
                          running=lambda: not stop.is_set() and node.context.ok())
    for topic, count in sorted(counts.items()):
        print(f"{topic}: {count}")
    return 0


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``bag record|info|recover|play`` on an argparse subparsers object."""
    bag = subparsers.add_parser("bag", help="record, inspect, recover and play rosbag2 bags")
    verbs = bag.add_subparsers(dest="bag_verb", required=True)

    p = verbs.add_parser("record", help="record topics of the live graph into a bag")
    p.add_argument("topics", nargs="*", help="topics to record")
    p.add_argument("-a", "--all", action="store_true", help="record every topic (re-polled every 0.5 s)")
    p.add_argument("-o", "--output", help="bag directory to create (default: rosbag2_<date>-<time>)")
    p.add_argument("-s", "--storage", choices=sorted(STORAGES), default="mcap")
    p.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    p.add_argument("-e", "--exclude", metavar="REGEX", help="with -a: skip topics matching REGEX")
    p.add_argument("--include-hidden", action="store_true", help="with -a: also hidden topics")
    p.add_argument("--qos-depth", type=int, default=DEFAULT_QOS_DEPTH)
    p.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    p.set_defaults(func=_cmd_record)

    p = verbs.add_parser("info", help="topics, types, counts and time span of a bag")
    p.add_argument("bag")
    p.add_argument("--no-recover", action="store_true",
                   help="do not rebuild a missing metadata.yaml (see 'bag recover')")
    p.set_defaults(func=_cmd_info)

    p = verbs.add_parser("recover", help="make a bag cut short by SIGKILL readable again")
    p.add_argument("bag")
    p.set_defaults(func=_cmd_recover)

    p = verbs.add_parser("play", help="publish a bag with its recorded timing")
    p.add_argument("bag")
    p.add_argument("-r", "--rate", type=_positive_float, default=1.0)
    p.add_argument("--clock", action="store_true", help="publish /clock from the bag's times")
    p.add_argument("--clock-hz", type=_positive_float, default=100.0,
                   help="/clock rate between messages (default 100)")
    p.add_argument("--topics", nargs="+", help="play only these topics")
    p.add_argument("-l", "--loop", action="store_true")
    p.add_argument("-d", "--delay", type=_non_negative_float, default=0.0,
                   help="seconds to wait before the first message (discovery)")
    p.add_argument("--wait-for-subscribers", type=_non_negative_float, default=0.0, metavar="S",
                   help="wait up to S seconds until every topic has --min-subscribers subscribers")
    p.add_argument("--min-subscribers", type=int, default=1, metavar="N")
    p.set_defaults(func=_cmd_play)
    return bag


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (python -m omniguide_cli.bag ...), the same verbs as ./omniguide bag."""
    parser = argparse.ArgumentParser(prog="omniguide")
    add_parser(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(["bag", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args, []) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"omniguide bag: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
