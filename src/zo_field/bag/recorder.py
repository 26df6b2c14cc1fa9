"""Crash-safe rosbag2 recorder: a chunked, zstd-compressed, indexed MCAP file plus
``metadata.yaml``.

The file is a rosbag2 MCAP bag as ``ros2 bag record`` writes it for Jazzy (profile ``ros2``,
schema encoding ``ros2msg``, message encoding ``cdr``, channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, a ``rosbag2`` metadata record holding the
serialised ``metadata.yaml``) that ``ros2 bag``, Foxglove, rosbags' ``AnyReader`` and
``mcap`` read, with message indexes after every chunk and a summary with chunk indexes and
statistics, so readers seek and read in time order.

Crash safety: the open chunk is finished and the file flushed at least every
``flush_interval`` seconds (0.25 s), so a killed recorder loses at most that much; the file
it leaves is a prefix of chunks from which :func:`recover` keeps every complete one. On
:meth:`Recorder.close` (SIGINT, SIGTERM or the end of the run) the summary section and
``metadata.yaml`` are written and the bag is complete.

This module does not import rclpy: it takes serialised CDR bytes.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import io
import itertools
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, MessageIndex, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from zo_msgs_py.convert import TYPESTORE
from zo_msgs_py.qos import LOCKSTEP, Qos

BAG_FILE = "bag.mcap"
#: Name of the attachment holding the scenario YAML the run was made from.
SCENARIO_ATTACHMENT = "scenario.yaml"
METADATA_FILE = "metadata.yaml"
ROSBAG2_VERSION = 9
DEFAULT_FLUSH_INTERVAL = 0.25
#: A chunk is finished when it holds this many bytes, or at the flush interval.
CHUNK_BYTES = 1 << 20
#: libyaml's loader and dumper where PyYAML has them (its wheels do), for ``metadata.yaml``,
#: which holds an entry per topic: a 127-agent bag's (643 topics, 400 kB) loads in 0.14 s
#: instead of 0.75 s and dumps in 0.10 s instead of 0.40 s, the same text.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


class RecorderError(RuntimeError):
    """The bag cannot be written (folder exists, unknown type, closed)."""


#: Exit status of a recording process that stopped because it could not write its bag.
EXIT_BAG_WRITE = 3


class BagWriteError(RecorderError):
    """The operating system refused to write the bag (the disk is full, an I/O error).

    The recorder stops at the first such error: what reached the file stays there, a
    prefix of the bag that :func:`recover` salvages.

    Attributes:
        disk_full: Whether the cause is a full disk (ENOSPC or EDQUOT).
    """

    def __init__(self, message: str, disk_full: bool) -> None:
        super().__init__(message)
        self.disk_full = disk_full


#: A Message record's opcode, content length, channel, sequence, log and publish times
#: (MCAP spec, "Message"); the data follows.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
#: A MessageIndex record's opcode, content length, channel and records' length (MCAP spec,
#: "Message Index"); the (log time, offset) pairs follow.
_INDEX_HEAD = "<BQHI"


class PackedMessageIndex(MessageIndex):
    """mcap's :class:`~mcap.records.MessageIndex`, written in one ``struct`` call instead
    of two small writes per message, the same bytes (a test checks them). Finishing a
    chunk of 60 iterations of the default run's 35 lockstep topics (2 100 entries) took
    1.1-1.4 ms instead of 2.2-2.5 ms (both alternating in one process, 2026-12-21)."""

    def write(self, stream: Any) -> None:
        n = len(self.records)
        stream.write(struct.pack(f"{_INDEX_HEAD}{2 * n}Q", Opcode.MESSAGE_INDEX, 6 + 16 * n,
                                 self.channel_id, 16 * n,
                                 *itertools.chain.from_iterable(self.records)))


class BatchWriter(Writer):
    """mcap's :class:`~mcap.writer.Writer` with :meth:`add_messages`, a batch of messages
    written as ``add_message`` writes them, byte for byte, at a quarter of its cost.

    ``Writer.add_message`` builds a ``Message`` record object and writes it field by
    field (six small writes and a seek back for the length). This packs each record's
    head in one ``struct`` call into the open chunk and keeps the writer's statistics and
    the chunk's message index as ``add_message`` does: :meth:`Recorder.write_many` of an
    iteration's 40 messages went from 226 to 64 µs. It uses the writer's private state,
    so it is written for mcap 1.6.0, the version pyproject.toml pins; a test checks that
    its files equal ``add_message``'s, byte for byte, chunk boundaries included.
    """

    def __init__(self, output: BinaryIO, chunk_size: int, compression: CompressionType) -> None:
        super().__init__(output, use_chunking=True, chunk_size=chunk_size,
                         compression=compression)

    def add_messages(self, messages: Iterable[tuple[int, int, bytes, int, int]]) -> None:
        """Write messages (channel id, log time, data, publish time, sequence) in order.

        Per message only its index entry, its channel's count and its head are made; the
        times, counts and bytes of a run of messages go to the writer's statistics and the
        chunk at once, one ``write`` per run, a run ending where ``add_message`` would
        finish the chunk (its size past the limit): an iteration's 39 messages in about
        56-60 µs instead of 74-80 (mcap 1.6.0: both alternating in one process, 6 rounds
        of 5000 iterations of real CDR, 2026-12-23)."""
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        limit = self._Writer__chunk_size  # type: ignore[attr-defined]
        counts, indices = stats.channel_message_counts, chunk.message_indices
        pack = _MESSAGE_HEAD.pack
        run: list[bytes] = []
        times: list[int] = []
        offset = chunk.record_writer._buffer.tell()
        for channel_id, log_time, data, publish_time, sequence in messages:
            index = indices.get(channel_id)
            if not index:
                index = indices[channel_id] = PackedMessageIndex(channel_id, [])
            index.records.append((log_time, offset))
            counts[channel_id] += 1
            times.append(log_time)
            run.append(pack(_MESSAGE_OPCODE, _MESSAGE_FIELDS + len(data), channel_id, sequence,
                            log_time, publish_time))
            run.append(data)
            offset += _MESSAGE_HEAD.size + len(data)
            if offset > limit:
                self._add_run(stats, chunk, run, times)
                self._Writer__finalize_chunk()  # type: ignore[attr-defined]
                run, times, offset = [], [], chunk.record_writer._buffer.tell()
        if times:
            self._add_run(stats, chunk, run, times)

    @staticmethod
    def _add_run(stats: Any, chunk: Any, run: list[bytes], times: list[int]) -> None:
        """One run of messages into the chunk, as ``add_message`` of each would leave the
        statistics and the chunk (the first message ever, or of a chunk, sets the start)."""
        first, last = min(times), max(times)
        stats.message_start_time = (first if stats.message_count == 0
                                    else min(first, stats.message_start_time))
        stats.message_end_time = max(last, stats.message_end_time)
        stats.message_count += len(times)
        chunk.message_start_time = (first if chunk.num_messages == 0
                                    else min(first, chunk.message_start_time))
        chunk.message_end_time = max(last, chunk.message_end_time)
        chunk.num_messages += len(times)
        chunk.record_writer._buffer.write(b"".join(run))


@dataclass
class _Topic:
    name: str
    msgtype: str
    qos: Qos
    channel_id: int
    count: int = 0


@functools.cache
def message_definition(msgtype: str) -> tuple[str, str]:
    """(ros2msg definition text with dependencies, RIHS01 hash) of a Jazzy type (made once
    per type: a hub of 61 agents registers 313 topics of 8 types).

    Raises:
        RecorderError: If the type is not in the Jazzy typestore.
    """
    try:
        text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
        return text, TYPESTORE.hash_rihs01(msgtype)
    except Exception as exc:  # rosbags raises its own TypesysError subclasses
        raise RecorderError(f"message type {msgtype!r} is not a ROS 2 Jazzy type: {exc}") from exc


@functools.cache
def offered_qos_profiles(qos: Qos) -> str:
    """A channel's ``offered_qos_profiles`` metadata, as rosbag2 writes it (YAML, made once
    per QoS)."""
    return yaml.safe_dump([qos.as_rosbag2()], default_flow_style=False).strip()


@dataclass
class Recorder:
    """Writes one bag folder. Not thread-safe: call from one thread (the executor's).

    Args:
        folder: The bag folder to create; must not exist yet (nothing is overwritten).
        flush_interval: Longest time, in seconds, a written message stays in the buffer.
        attachments: Files stored at the start of the MCAP (name → bytes), e.g. the
            scenario, so that tools can work from the bag alone, even a salvaged one.
    """

    folder: Path
    flush_interval: float = DEFAULT_FLUSH_INTERVAL
    attachments: dict[str, bytes] = field(default_factory=dict)
    _topics: dict[str, _Topic] = field(default_factory=dict)
    _schemas: dict[str, int] = field(default_factory=dict)
    _first: int | None = None
    _last: int = 0
    _last_flush: float = 0.0
    _closed: bool = False
    #: The write error that stopped the recorder, if any.
    failure: BagWriteError | None = None

    def __post_init__(self) -> None:
        self.folder = Path(self.folder)
        if self.folder.exists():
            raise RecorderError(f"bag folder {str(self.folder)!r} exists; not overwriting it")
        self.folder.mkdir(parents=True)
        self._file = open(self.folder / BAG_FILE, "wb")
        self._writer = BatchWriter(self._file, CHUNK_BYTES, CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="zo-formation recorder")
        now = time.time_ns()
        for name, data in self.attachments.items():
            self._writer.add_attachment(create_time=now, log_time=now, name=name,
                                        media_type=_media_type(name), data=data)
        self._file.flush()
        self._last_flush = time.monotonic()
        self._write_metadata()  # a provisional metadata.yaml, rewritten on close

    @property
    def path(self) -> Path:
        return self.folder / BAG_FILE

    def add_topic(self, name: str, msgtype: str, qos: Qos = LOCKSTEP) -> None:
        """Register a topic before its first message (idempotent for the same type)."""
        if self._closed:
            raise RecorderError("recorder is closed")
        if name in self._topics:
            if self._topics[name].msgtype != msgtype:
                raise RecorderError(f"topic {name!r} registered as {self._topics[name].msgtype}, "
                                    f"not {msgtype}")
            return
        if msgtype not in self._schemas:
            text, _ = message_definition(msgtype)
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg", data=text.encode())
        cid = self._writer.register_channel(
            topic=name, message_encoding="cdr", schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": offered_qos_profiles(qos),
                      "topic_type_hash": message_definition(msgtype)[1]})
        self._topics[name] = _Topic(name, msgtype, qos, cid)

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Append one serialised (CDR) message.

        Args:
            topic: A registered topic.
            data: The CDR bytes as received.
            log_time_ns: Receive time (default: now, ns since the epoch).
            publish_time_ns: Publish time (default: the receive time).
        """
        now = time.time_ns() if log_time_ns is None else log_time_ns
        self._append([(topic, data, now)], publish_time_ns)

    def write_many(self, messages: list[tuple[str, bytes, int]]) -> None:
        """Append several messages (topic, CDR bytes, receive time in ns), in order: as
        :meth:`write`, with the publish time equal to the receive time. The hub writes
        each iteration's messages in one call: the same 39 writes one after the other
        cost about 10 % less of its CPU than spread over the iteration."""
        self._append(messages, None)

    def _append(self, messages: list[tuple[str, bytes, int]],
                publish_time_ns: int | None) -> None:
        if self._closed:
            raise RecorderError("recorder is closed")
        topics = self._topics
        batch = []
        for topic, data, now in messages:
            t = topics.get(topic)
            if t is None:
                raise RecorderError(f"topic {topic!r} was not registered")
            batch.append((t.channel_id, now, bytes(data),
                          now if publish_time_ns is None else publish_time_ns, t.count))
            t.count += 1
            if self._first is None or now < self._first:
                self._first = now
            if now > self._last:
                self._last = now
        try:
            self._writer.add_messages(batch)
        except OSError as exc:
            raise self._fail(exc) from exc
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Push buffered bytes to the OS (they survive a SIGKILL of this process)."""
        if not self._closed:
            try:
                self._writer.flush()  # finishes the open chunk and flushes the file
            except OSError as exc:
                raise self._fail(exc) from exc
            self._last_flush = time.monotonic()

    def _fail(self, exc: OSError) -> BagWriteError:
        """Stop at the first write error: no more writes, the file left as it is."""
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        why = "the disk is full" if full else (exc.strerror or str(exc))
        self.failure = BagWriteError(f"cannot write the bag {str(self.path)!r}: {why}", full)
        self._closed = True
        with contextlib.suppress(OSError):
            self._file.close()  # may fail again flushing its buffer: the prefix stays
        return self.failure

    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {t.name: t.count for t in self._topics.values()}

    def close(self, custom_data: dict[str, str] | None = None) -> None:
        """Write the summary and the final ``metadata.yaml``; idempotent.

        Raises:
            BagWriteError: If the file system refuses them (the bag is then salvageable).
        """
        if self._closed:
            return
        try:
            self._writer.add_metadata("rosbag2", {
                "serialized_metadata": yaml.dump(self._metadata(custom_data),
                                                 Dumper=_DUMPER, sort_keys=False),
                "ROS_DISTRO": "jazzy"})
            self._writer.finish()
            self._file.close()
            self._closed = True
            self._write_metadata(custom_data)
        except OSError as exc:
            raise self._fail(exc) from exc

    def _metadata(self, custom_data: dict[str, str] | None = None) -> dict[str, Any]:
        return bag_metadata([(t.name, t.msgtype, t.qos, t.count) for t in self._topics.values()],
                            self._first or 0, self._last, custom_data)

    def _write_metadata(self, custom_data: dict[str, str] | None = None) -> None:
        write_metadata(self.folder, [(t.name, t.msgtype, t.qos, t.count)
                                     for t in self._topics.values()],
                       self._first or 0, self._last, custom_data)


def _media_type(name: str) -> str:
    return "application/yaml" if name.endswith((".yaml", ".yml")) else "application/octet-stream"


def read_attachments(bag: Path) -> dict[str, bytes]:
    """The attachments of ``bag/bag.mcap`` (read record by record: works on truncated files)."""
    path = Path(bag) / BAG_FILE if Path(bag).is_dir() else Path(bag)
    out: dict[str, bytes] = {}
    try:
        with path.open("rb") as f:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Attachment):
                    out[rec.name] = bytes(rec.data)
                elif isinstance(rec, Message):
                    break  # the recorder writes attachments before any message
    except (OSError, McapError, EOFError, ValueError, struct.error):
        pass
    return out


def write_metadata(folder: Path, topics: list[tuple[str, str, Qos, int]], start_ns: int,
                   end_ns: int, custom_data: dict[str, str] | None = None) -> None:
    """Write a rosbag2 (version 9) ``metadata.yaml`` for ``folder/bag.mcap``, atomically."""
    tmp = folder / (METADATA_FILE + ".tmp")
    tmp.write_text(yaml.dump(bag_metadata(topics, start_ns, end_ns, custom_data),
                             Dumper=_DUMPER, sort_keys=False))
    tmp.replace(folder / METADATA_FILE)


def bag_metadata(topics: list[tuple[str, str, Qos, int]], start_ns: int, end_ns: int,
                 custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """The rosbag2 (version 9) metadata of ``bag.mcap``: ``metadata.yaml``'s content."""
    count = sum(c for *_, c in topics)
    duration = max(0, end_ns - start_ns)
    info = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [BAG_FILE],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": [qos.as_rosbag2()],
                                "type_description_hash": message_definition(msgtype)[1]},
             "message_count": n}
            for name, msgtype, qos, n in topics
        ],
        # The file's compression is MCAP's own, per chunk; rosbag2's file or message
        # compression is not used, as with `ros2 bag record -s mcap`.
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": BAG_FILE, "starting_time": {"nanoseconds_since_epoch": start_ns},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": custom_data or None,
        "ros_distro": "jazzy",
    }
    return {"rosbag2_bagfile_information": info}


@dataclass(frozen=True)
class Recovered:
    """What :func:`recover` kept."""

    messages: int
    topics: dict[str, int]
    truncated: bool


def recover(src: Path, dst: Path) -> Recovered:
    """Copy every complete message of a (possibly truncated) bag into a new, valid bag.

    Reads ``src/bag.mcap`` record by record with mcap's stream reader until the data
    ends or is cut off, and writes what it read into the new folder ``dst``.

    Raises:
        RecorderError: If ``src`` has no MCAP file or ``dst`` exists.
    """
    mcap_path = Path(src) / BAG_FILE
    if not mcap_path.exists():
        raise RecorderError(f"no {BAG_FILE} in {str(src)!r}")
    if Path(dst).exists():
        raise RecorderError(f"bag folder {str(dst)!r} exists; not overwriting it")
    data = mcap_path.read_bytes()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    out = Recorder(Path(dst), attachments=read_attachments(Path(src)))
    names: dict[int, str] = {}
    truncated = False
    kept = 0
    qos_by_topic = metadata_qos(Path(src))
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            if isinstance(rec, Attachment):
                continue  # copied above
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                msgtype = schemas[rec.schema_id].name
                out.add_topic(rec.topic, msgtype, qos_by_topic.get(rec.topic, LOCKSTEP))
                names[rec.id] = rec.topic
            elif isinstance(rec, Message) and rec.channel_id in names:
                out.write(names[rec.channel_id], rec.data, rec.log_time, rec.publish_time)
                kept += 1
    except (McapError, EOFError, ValueError, KeyError, AssertionError, struct.error):
        truncated = True
    out.close()
    return Recovered(kept, out.counts(), truncated)


def read_metadata(folder: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag's ``metadata.yaml`` (empty
    when it has none or it does not parse)."""
    try:
        info = yaml.load((Path(folder) / METADATA_FILE).read_text(), Loader=_LOADER)
        found = info["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return {}
    return found if isinstance(found, dict) else {}


def metadata_qos(folder: Path) -> dict[str, Qos]:
    """The offered QoS of each topic in a bag's ``metadata.yaml`` (none: empty).

    Reads both forms rosbag2 writes: a list of mappings (version 9) or a YAML string
    (version 8).
    """
    info = read_metadata(folder)
    out = {}
    for t in info.get("topics_with_message_count") or []:
        meta = t["topic_metadata"]
        profiles = meta.get("offered_qos_profiles") or []
        if isinstance(profiles, str):
            profiles = yaml.safe_load(profiles) or []
        q = profiles[0] if profiles else None
        if isinstance(q, dict):
            out[meta["name"]] = Qos.from_rosbag2(q)
    return out
