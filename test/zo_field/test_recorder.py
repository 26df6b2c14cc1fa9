"""The crash-safe MCAP recorder and salvage of a truncated bag."""

from __future__ import annotations

import io
import random
import shutil
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from zo_field.bag.recorder import (
    BAG_FILE,
    BagWriteError,
    BatchWriter,
    Recorder,
    RecorderError,
    bag_metadata,
    read_metadata,
    recover,
    write_metadata,
)
from zo_msgs_py import convert, topics
from zo_msgs_py.qos import LOCKSTEP

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _bag(folder: Path, k_total: int = 50) -> list[int]:
    """Write a bag of poses and clocks; return the file size after each message."""
    rec = Recorder(folder)
    rec.add_topic(topics.pose(0), topics.POSE_TYPE)
    rec.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
    ends = []
    for k in range(k_total):
        rec.write(topics.pose(0), convert.encode_point([k, 1.0], k, 10**8),
                  log_time_ns=1_000 + k)
        rec.flush()
        ends.append(rec.path.stat().st_size)
        rec.write(topics.CLOCK, convert.encode_clock(k, 10**8),
                  log_time_ns=1_000 + k)
        rec.flush()
        ends.append(rec.path.stat().st_size)
    rec.close()
    return ends


def test_bag_reads_with_anyreader_and_mcap(tmp_path: Path) -> None:
    _bag(tmp_path / "b")
    with AnyReader([tmp_path / "b"], default_typestore=TYPESTORE) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {"/agent_0/pose": 50, "/clock": 50}
        con, _, raw = next(iter(reader.messages()))
        assert reader.deserialize(raw, con.msgtype).header.frame_id == "world"
    with (tmp_path / "b" / BAG_FILE).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 100
        schema = next(iter(summary.schemas.values()))
        assert schema.encoding == "ros2msg"
        assert next(iter(summary.channels.values())).message_encoding == "cdr"


def test_existing_folder_is_never_overwritten(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    with pytest.raises(RecorderError, match="exists; not overwriting"):
        Recorder(tmp_path / "b")


def test_unknown_type_and_topic_are_refused(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "b")
    with pytest.raises(RecorderError, match="not a ROS 2 Jazzy type"):
        rec.add_topic("/x", "my_msgs/msg/Secret")
    with pytest.raises(RecorderError, match="was not registered"):
        rec.write("/y", b"")
    rec.close()


def test_recover_keeps_every_complete_chunk_at_any_cut(tmp_path: Path) -> None:
    """Each flush finishes a chunk (here one message each): what a cut keeps is every
    message of every chunk that ends before it."""
    _bag(tmp_path / "full")
    with (tmp_path / "full" / BAG_FILE).open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 100
    ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    data = (tmp_path / "full" / BAG_FILE).read_bytes()
    for cut in (ends[0] - 1, ends[0], ends[7] + 5, ends[40], ends[-1] + 3, len(data) - 10):
        src = tmp_path / f"cut{cut}"
        src.mkdir()
        (src / BAG_FILE).write_bytes(data[:cut])
        shutil.copy(tmp_path / "full" / "metadata.yaml", src / "metadata.yaml")
        got = recover(src, tmp_path / f"rec{cut}")
        complete = sum(1 for e in ends if e <= cut)
        assert got.messages == complete, cut
        with AnyReader([tmp_path / f"rec{cut}"], default_typestore=TYPESTORE) as reader:
            assert sum(1 for _ in reader.messages()) == complete


def test_a_full_disk_stops_the_recorder_with_one_named_error(tmp_path: Path, monkeypatch) -> None:
    rec = Recorder(tmp_path / "b")
    rec.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
    rec.write(topics.CLOCK, convert.encode_clock(0, 10**8))
    rec.flush()
    written = rec.path.stat().st_size
    real_flush = rec._file.flush

    def full() -> None:  # what a write to a full file system raises
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec._file, "flush", full)
    rec.write(topics.CLOCK, convert.encode_clock(1, 10**8))
    with pytest.raises(BagWriteError, match="the disk is full") as err:
        rec.flush()
    assert err.value.disk_full and rec.failure is err.value
    with pytest.raises(RecorderError, match="closed"):
        rec.write(topics.CLOCK, convert.encode_clock(2, 10**8))  # stopped for good
    rec.close()  # nothing more to do; does not raise
    monkeypatch.setattr(rec._file, "flush", real_flush)
    assert rec.path.stat().st_size >= written  # what reached the file stays
    got = recover(tmp_path / "b", tmp_path / "r")
    assert got.messages >= 1


def test_bag_is_chunked_compressed_indexed_like_ros2_bag_record(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "b")
    rec.add_topic(topics.pose(0), topics.POSE_TYPE)
    for k in range(200):  # written out of time order: the index gives time order back
        rec.write(topics.pose(0), convert.encode_point([k, 1.0], k, 10**8),
                  log_time_ns=10_000 + (k * 37) % 200)
        if k % 50 == 49:
            rec.flush()
    rec.close({"iterations": "200"})
    with (tmp_path / "b" / BAG_FILE).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert len(summary.chunk_indexes) == 4
        assert all(c.compression == "zstd" and c.message_index_offsets
                   for c in summary.chunk_indexes)
        assert sum(c.uncompressed_size for c in summary.chunk_indexes) > 2 * sum(
            c.compressed_size for c in summary.chunk_indexes)
        channel = next(iter(summary.channels.values()))
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        assert "offered_qos_profiles" in channel.metadata
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(times) and len(times) == 200
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["rosbag2"]["ROS_DISTRO"] == "jazzy"
    embedded = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    on_disk = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())
    assert embedded == on_disk
    assert on_disk["rosbag2_bagfile_information"]["message_count"] == 200


def test_an_unclosed_bag_lacks_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    """What a SIGKILL leaves: the file as it is, never closed."""
    rec = Recorder(tmp_path / "b")
    rec.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
    times = []
    t_end = time.monotonic() + 0.8
    k = 0
    while time.monotonic() < t_end:
        times.append(time.time_ns())
        rec.write(topics.CLOCK, convert.encode_clock(k, 10**8), log_time_ns=times[-1])
        k += 1
        time.sleep(0.005)
    killed = tmp_path / "killed"
    killed.mkdir()
    shutil.copy(rec.path, killed / BAG_FILE)  # before close: the bytes a kill would leave
    got = recover(killed, tmp_path / "r")
    kept = times[got.messages - 1]
    assert (times[-1] - kept) / 1e9 <= rec.flush_interval + 0.05
    rec.close()


def _written(batched: bool, chunk_size: int) -> bytes:
    """The same messages through BatchWriter.add_messages or mcap's own add_message."""
    out = io.BytesIO()
    writer = BatchWriter(out, chunk_size, CompressionType.ZSTD)
    writer.start(profile="ros2", library="test")
    schema = writer.register_schema(name="s", encoding="ros2msg", data=b"x")
    channels = [writer.register_channel(topic=f"/t{c}", message_encoding="cdr",
                                        schema_id=schema) for c in range(5)]
    rng = random.Random(7)
    for k in range(400):
        batch = [(c, 10**18 + 1000 * k + rng.randrange(-1500, 1500),  # not in time order
                  rng.randbytes(rng.randrange(0, 300)), 10**18 + k, k)
                 for c in channels if rng.random() < 0.8]
        if batched:
            writer.add_messages(batch)
        else:
            for message in batch:
                writer.add_message(*message)
        if k % 37 == 0:
            writer.flush()
    writer.finish()
    return out.getvalue()


@pytest.mark.parametrize("chunk_size", [1 << 20, 2000])  # 2000: chunks end mid-batch too
def test_batch_writer_writes_what_mcaps_add_message_writes_byte_for_byte(
        chunk_size: int) -> None:
    """It uses mcap's private state for speed: this holds it to mcap's own output (the
    pinned mcap 1.6.0), statistics, indexes and chunk boundaries included."""
    batched = _written(True, chunk_size)
    assert batched == _written(False, chunk_size)
    summary = make_reader(io.BytesIO(batched)).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == sum(
        1 for _ in make_reader(io.BytesIO(batched)).iter_messages())
    assert len(summary.chunk_indexes) > (20 if chunk_size == 2000 else 5)


@pytest.mark.parametrize("entries", [0, 1, 60])
def test_the_packed_message_index_is_mcaps_own_record(entries: int) -> None:
    from mcap.data_stream import RecordBuilder
    from mcap.records import MessageIndex

    from zo_field.bag.recorder import PackedMessageIndex
    records = [(10**18 + 7 * i, 113 * i) for i in range(entries)]
    ours, theirs = RecordBuilder(), RecordBuilder()
    PackedMessageIndex(3, records).write(ours)
    MessageIndex(3, records).write(theirs)
    assert ours.end() == theirs.end()


def test_metadata_round_trip_and_unreadable_metadata(tmp_path: Path) -> None:
    """``metadata.yaml`` written (libyaml's dumper) reads back (libyaml's loader) as written,
    the same text PyYAML's own dumper gives; a missing or broken file reads as empty."""
    topics_ = [(f"/agent_{i}/pose", "geometry_msgs/msg/PoseStamped", LOCKSTEP, i)
               for i in range(50)]
    write_metadata(tmp_path, topics_, 10, 2_000_000_000, {"mode": "lockstep"})
    text = (tmp_path / "metadata.yaml").read_text()
    want = bag_metadata(topics_, 10, 2_000_000_000, {"mode": "lockstep"})
    assert text == yaml.safe_dump(want, sort_keys=False)
    assert read_metadata(tmp_path) == want["rosbag2_bagfile_information"]
    assert read_metadata(tmp_path / "absent") == {}
    (tmp_path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    assert read_metadata(tmp_path) == {}
    (tmp_path / "metadata.yaml").write_text("- a list, not a mapping\n")
    assert read_metadata(tmp_path) == {}
