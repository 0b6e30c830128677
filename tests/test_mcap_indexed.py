"""A closed, intact log is read through its message indexes (each topic's messages parsed when
first read) and reads as the mcap library's own reader reads it; a log whose indexes cannot be
used is read record by record with the same result; an index that points elsewhere under
matching CRCs is refused when its topic is read."""

from __future__ import annotations

import io
from pathlib import Path

import orjson
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from groundstation.edges.mcap_chunk import chunk_data, message_index_at
from groundstation.edges.mcap_read import LogData, read_mcap
from groundstation.edges.mcap_topics import TopicRecords
from groundstation.errors import LogError

TOPICS = ("/a", "/b", "/c")


def _write(path: Path, index_types: IndexType, compression: CompressionType) -> None:
    with path.open("wb") as f:
        writer = Writer(
            f,
            chunk_size=4096,
            compression=compression,
            index_types=index_types,
            enable_data_crcs=True,
        )
        writer.start()
        schema = writer.register_schema("s", "jsonschema", b"{}")
        channels = [writer.register_channel(t, "json", schema) for t in TOPICS]
        for k in range(600):
            # /c only from the middle on: a topic that first appears in a later chunk
            ch = channels[k % 2] if k < 300 else channels[k % 3]
            data = orjson.dumps({"k": k, "pad": "x" * (k % 50)})
            writer.add_message(ch, log_time=10 * k, data=data, publish_time=k, sequence=k)
        writer.finish()


def _library_read(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Messages per topic in file order, topics in order of first message, as the library's
    reader gives them."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def _as_read(log: LogData) -> dict[str, list[tuple[int, bytes]]]:
    return {
        topic: [(t, orjson.dumps(m)) for t, m in zip(rec.log_time_ns, rec.messages, strict=True)]
        for topic, rec in log.topics.items()
    }


@pytest.mark.parametrize(
    ("index_types", "indexed"), [(IndexType.ALL, True), (IndexType.ALL & ~IndexType.MESSAGE, False)]
)
@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
def test_a_closed_log_reads_as_the_library_reads_it(
    tmp_path: Path, index_types: IndexType, indexed: bool, compression: CompressionType
) -> None:
    path = tmp_path / "t.mcap"
    _write(path, index_types, compression)
    log = read_mcap(path)
    assert log.complete and log.damage is None and log.metadata_checked
    # Read through the indexes: nothing parsed yet but the log times.
    assert all((not rec.data) == indexed for rec in log.topics.values())
    want = _library_read(path)
    assert list(log.topics) == list(want) == ["/a", "/b", "/c"]
    assert _as_read(log) == want
    assert log.end_t_s == pytest.approx(10 * 599 / 1e9, abs=1e-12)


def test_an_index_pointing_elsewhere_is_refused_when_its_topic_is_read(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    _write(path, IndexType.ALL, CompressionType.NONE)
    buf = path.read_bytes()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ids = {ch.topic: cid for cid, ch in summary.channels.items()}
    index = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    chunk = next(
        StreamReader(
            io.BytesIO(buf[index.chunk_start_offset :]), skip_magic=True, emit_chunks=True
        ).records
    )
    assert isinstance(chunk, Chunk)
    records = chunk_data(chunk)
    entries = {}
    for cid, at in index.message_index_offsets.items():
        mi = message_index_at(buf, at)
        assert mi is not None and mi.channel_id == cid
        entries[cid] = mi.records
    a, b = entries[ids["/a"]], entries[ids["/b"]]

    def read(channel_id: int, entries: list[tuple[int, int]]) -> list[dict[str, object]]:
        rec = TopicRecords("/a", path)
        rec.add_indexed(channel_id, records, entries)
        return rec.messages

    assert [m["k"] for m in read(ids["/a"], a)] == [t // 10 for t, _ in a]
    with pytest.raises(LogError, match="as its index gives it: another message at byte"):
        read(ids["/a"], [a[0], (a[1][0], b[1][1])])  # /b's message under /a's index
    with pytest.raises(LogError, match="as its index gives it: another message at byte"):
        read(ids["/a"], [(a[0][0] + 1, a[0][1])])  # another log time
    with pytest.raises(LogError, match="as its index gives it: no message record at byte"):
        read(ids["/a"], [(a[0][0], a[0][1] + 1)])  # inside a record, not at one
    with pytest.raises(LogError, match=r"as its index gives it: unreadable \(EndOfFile\)"):
        read(ids["/a"], [(a[0][0], len(records))])  # past the chunk's records
