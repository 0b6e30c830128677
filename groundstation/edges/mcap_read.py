"""An MCAP file read and checked with the ``mcap`` library: messages per topic, metadata, and
whether the file is whole.

Every byte that reaches a reader is checked by a CRC the writer computed: the footer's summary
CRC, the data section's CRC (it covers the metadata records), and each chunk's CRC. MCAP has no
other check of metadata, so a file cut short (no data section end) could not tell altered
metadata from the original: the groundstation writer puts a digest of its metadata records
(:func:`metadata_digest`, in a CRC-checked attachment) before them, and every metadata record is
checked against it; a log without it (written before the digest existed) reads with
``metadata_checked`` false when it is cut short. A closed,
intact file is read through its summary (chunk by chunk at the offsets the chunk index gives,
without parsing the message indexes); a file without a usable summary (a writer killed, a copy
cut short, a damaged footer) is read record by record from the start and is never complete.

Three outcomes, never a fourth:

- ``complete``: closed and every CRC matches; what is read is what was written;
- incomplete (``complete`` false, ``damage`` None): the file ends early, as a killed writer
  leaves it (its open chunk has a placeholder length); everything up to the last finished chunk
  is read, and nothing in it is damaged;
- damaged (``damage`` set, ``complete`` false): a CRC does not match, a metadata record does not
  match its digest, or a record cannot be parsed where the file does not end; the damaged chunks
  are skipped (so a trial is read with a gap), and :class:`LogDamage` says where and how many
  messages were lost.

Fleet logs (one MCAP for N vehicles) hold each vehicle's channels under ``/<name>``
(``/quad2/estimate``, ``/quad2/mocap/quad2/pose``) beside fleet-level ones (``/events``,
``/formation/separation``); ``edges/fleet_log.py`` names the vehicles and gives one vehicle's
view, a :class:`LogData` (``vehicle`` set) whose channels are un-prefixed, exactly as that
vehicle's own single-vehicle log would hold them.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import (
    MAGIC_SIZE,
    CRCValidationError,
    StreamReader,
    breakup_chunk,
    read_magic,
)
from mcap.summary import Summary

from groundstation.errors import LogError

_PARSE_ERRORS = (
    McapError,
    struct.error,
    ValueError,
    UnicodeDecodeError,
    IndexError,
    KeyError,
    OverflowError,
)
"""What the mcap library raises on bytes that are not a valid record (OverflowError: a length
field beyond what Python can index)."""

_CRC_SIZE = 4
"""Bytes of a CRC field (the footer's summary CRC, the last field of an attachment)."""
_RECORD_HEADER_SIZE = 9
"""A record's opcode (1 byte) and length (8 bytes)."""

METADATA_DIGEST_ATTACHMENT = "groundstation.metadata_digest"
"""Name of the attachment that holds :func:`metadata_digest` of a log's metadata records."""
METADATA_DIGEST_MEDIA_TYPE = "application/json"


def _metadata_crc(name: str, data: Mapping[str, str]) -> int:
    """CRC-32 of one metadata record's name and pairs, keys sorted (the order the SDK writes
    them in is its own)."""
    return zlib.crc32(orjson.dumps([name, dict(data)], option=orjson.OPT_SORT_KEYS))


def metadata_digest(records: Mapping[str, Mapping[str, str]]) -> bytes:
    """The digest attachment's data: JSON ``{"crc32": {name: CRC-32 of the record}}``."""
    return orjson.dumps({"crc32": {name: _metadata_crc(name, d) for name, d in records.items()}})


def _parse_digest(data: bytes) -> dict[str, int] | None:
    """The CRC per record name of a digest attachment, or None if it is not one."""
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError:
        return None
    crcs = doc.get("crc32") if isinstance(doc, dict) else None
    if not isinstance(crcs, dict) or not all(
        isinstance(v, int) and not isinstance(v, bool) for v in crcs.values()
    ):
        return None
    return crcs


def _record_size(record: McapRecord) -> int:
    builder = RecordBuilder()
    record.write(builder)
    return builder.count


_FOOTER_SIZE = _record_size(Footer(summary_start=0, summary_offset_start=0, summary_crc=0))
_DATA_END_SIZE = _record_size(DataEnd(data_section_crc=0))


@dataclass(frozen=True)
class LogDamage:
    """What in a log cannot be trusted: where it is damaged and what was lost."""

    problems: tuple[str, ...]
    """One line each, with the byte offset and, where known, the log-time range (s)."""
    messages_lost: int | None
    """Messages written but not read (None where the file cannot tell)."""

    def describe(self) -> str:
        """One line: the problems and the loss."""
        lost = "unknown" if self.messages_lost is None else str(self.messages_lost)
        return f"{'; '.join(self.problems)} ({lost} messages lost)"

    def as_json(self) -> dict[str, Any]:
        """The ``damage`` record of ``analyze --json`` and the report."""
        return {"problems": list(self.problems), "messages_lost": self.messages_lost}


class TopicRecords:
    """One topic's messages in file order: their log times, and their JSON decoded on first use."""

    def __init__(self, topic: str, path: Path) -> None:
        self.topic = topic
        self.path = path
        self.log_time_ns: list[int] = []
        """MCAP log time of each message, ns."""
        self.data: list[bytes] = []
        self._messages: list[dict[str, Any]] | None = None

    @property
    def messages(self) -> list[dict[str, Any]]:
        """Decoded JSON of each message; a message that is not JSON raises LogError."""
        if self._messages is None:
            self._messages = _decode_all(self.data, self.topic, self.path)
            self.data = []
        return self._messages

    def __len__(self) -> int:
        return len(self.log_time_ns)


def _decode_all(datas: list[bytes], topic: str, path: Path) -> list[dict[str, Any]]:
    """JSON of many messages in one orjson call (one per message only to name a failure)."""
    try:
        out = orjson.loads(b"[" + b",".join(datas) + b"]")
        if isinstance(out, list) and len(out) == len(datas):
            return out
    except orjson.JSONDecodeError:
        pass
    decoded, bad = [], 0
    for d in datas:
        try:
            decoded.append(orjson.loads(d))
        except orjson.JSONDecodeError:
            bad += 1
    if bad == 0:
        return decoded
    raise LogError(
        f"{path}: {bad} of {len(datas)} messages on {topic} are not JSON although their chunk's "
        "CRC matches: not written by groundstation"
    )


class _Messages(Mapping[str, list[dict[str, Any]]]):
    """Decoded messages per topic, each topic decoded when first read."""

    def __init__(self, topics: Mapping[str, TopicRecords]) -> None:
        self._topics = topics

    def __getitem__(self, topic: str) -> list[dict[str, Any]]:
        return self._topics[topic].messages

    def __iter__(self) -> Iterator[str]:
        return iter(self._topics)

    def __len__(self) -> int:
        return len(self._topics)


@dataclass(frozen=True)
class LogData:
    """A log read back: messages per topic (in file order), metadata, and whether it is whole."""

    path: Path
    """The file."""
    topics: dict[str, TopicRecords]
    """Messages per topic, topics in order of first message."""
    schemas: dict[str, str]
    """Schema name per topic."""
    metadata: dict[str, dict[str, str]]
    """Metadata records by name."""
    complete: bool
    """True if the file was closed and every CRC matches (never true for a damaged file)."""
    end_t_s: float | None
    """Log time of the last message read, s (None if there is none)."""
    damage: LogDamage | None
    """What is damaged and what was lost (None if nothing read is damaged)."""
    metadata_checked: bool
    """True if every metadata record read was checked against what was written (by the data
    section's CRC or by the writer's digest); false for a log cut short that has no digest
    (written before it existed): metadata unchecked, it may differ from what was written."""
    vehicle: str | None = None
    """The vehicle of a fleet log this is the view of (``edges/fleet_log.py``), None for the
    whole file."""

    @property
    def messages(self) -> Mapping[str, list[dict[str, Any]]]:
        """Decoded messages per topic."""
        return _Messages(self.topics)

    def topic(self, name: str) -> list[dict[str, Any]]:
        """Messages of one topic (empty if absent)."""
        rec = self.topics.get(name)
        return rec.messages if rec is not None else []

    def merged(self) -> list[tuple[float, str, dict[str, Any]]]:
        """Every message as (log time s, topic, message), ordered by log time (stable)."""
        out: list[tuple[float, str, dict[str, Any]]] = []
        for name, rec in self.topics.items():
            out.extend(
                (ns / 1e9, name, m) for ns, m in zip(rec.log_time_ns, rec.messages, strict=True)
            )
        out.sort(key=lambda r: r[0])
        return out


def _has_magic(buf: bytes, offset: int) -> bool:
    try:
        return read_magic(ReadDataStream(io.BytesIO(buf[offset : offset + MAGIC_SIZE])))
    except (InvalidMagic, *_PARSE_ERRORS):
        return False


def _span(start_ns: int, end_ns: int) -> str:
    return f"log t {start_ns / 1e9:.3f}-{end_ns / 1e9:.3f} s"


class _Reading:
    """The state of reading one file."""

    def __init__(self, path: Path, buf: bytes) -> None:
        self.path = path
        self.buf = buf
        self.stream = io.BytesIO(buf)
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        self.by_channel: dict[int, TopicRecords] = {}
        self.topics: dict[str, TopicRecords] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.metadata_at: dict[str, int] = {}
        """Byte offset of each metadata record read."""
        self.digest: dict[str, int] | None = None
        self.digest_at = 0
        self.data_section_checked = False
        """Whether the data section's CRC (which covers the metadata) matched."""
        self.past_metadata = False
        """Whether the file goes on past its metadata (a chunk, or the data section's end)."""
        self.problems: list[str] = []
        self.messages_read = 0
        self.lost = 0
        self.lost_unknown = False
        self.orphans = 0
        self.last_ns: int | None = None

    def records_from(self, offset: int) -> Iterator[McapRecord]:
        """Records from byte ``offset`` on, chunks whole (parsed by the mcap library)."""
        self.stream.seek(offset)
        reader = StreamReader(
            self.stream, skip_magic=True, emit_chunks=True, record_size_limit=len(self.buf)
        )
        return reader.records

    def record_at(self, offset: int) -> McapRecord | None:
        """The record at byte ``offset``, or None if none parses there."""
        if not 0 <= offset < len(self.buf):
            return None
        try:
            return next(self.records_from(offset))
        except (StopIteration, *_PARSE_ERRORS):
            return None

    def chunk(self, chunk: Chunk, where: str) -> bool:
        """The messages of one chunk into their topics; False (and a problem) if it is damaged."""
        if chunk.uncompressed_crc == 0:
            self.problems.append(f"{where}: no CRC, cannot be checked")
            return False
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except CRCValidationError:
            self.problems.append(f"{where}: CRC mismatch")
            return False
        except _PARSE_ERRORS as exc:
            self.problems.append(f"{where}: unreadable ({type(exc).__name__})")
            return False
        for rec in records:
            if type(rec) is Message:
                topic = self.by_channel.get(rec.channel_id)
                if topic is None:
                    topic = self.topic_of(rec.channel_id)
                    if topic is None:
                        self.orphans += 1
                        continue
                topic.log_time_ns.append(rec.log_time)
                topic.data.append(rec.data)
                self.messages_read += 1
                self.last_ns = rec.log_time
            elif isinstance(rec, Channel):
                self.channels[rec.id] = rec
            elif isinstance(rec, Schema):
                self.schemas[rec.id] = rec
        return True

    def topic_of(self, channel_id: int) -> TopicRecords | None:
        ch = self.channels.get(channel_id)
        if ch is None:
            return None
        rec = self.topics.get(ch.topic)
        if rec is None:
            rec = self.topics[ch.topic] = TopicRecords(ch.topic, self.path)
        self.by_channel[channel_id] = rec
        return rec

    def with_summary(self) -> bool:
        """Read a closed file through its summary; False if it has no usable one (a problem
        says why where the file is closed but its summary or footer is damaged)."""
        buf = self.buf
        footer_at = len(buf) - MAGIC_SIZE - _FOOTER_SIZE
        footer = self.record_at(footer_at) if footer_at > MAGIC_SIZE else None
        if not isinstance(footer, Footer) or footer.summary_start == 0:
            return False
        if not _has_magic(buf, len(buf) - MAGIC_SIZE):
            self.problems.append(f"closing magic (byte {len(buf) - MAGIC_SIZE}): damaged")
            return False
        if footer.summary_crc == 0:
            self.problems.append("summary without a CRC: cannot be checked")
            return False
        if zlib.crc32(buf[footer.summary_start : len(buf) - MAGIC_SIZE - _CRC_SIZE]) != (
            footer.summary_crc
        ):
            self.problems.append(
                f"summary section (bytes {footer.summary_start}-{len(buf)}): CRC mismatch"
            )
            return False
        self.stream.seek(0)  # the reader checks the magic where the stream stands
        try:
            summary = SeekingReader(self.stream, record_size_limit=len(buf)).get_summary()
        except _PARSE_ERRORS as exc:
            self.problems.append(f"summary section: unreadable ({type(exc).__name__})")
            return False
        if summary is None:
            return False
        self.check_data_section(footer.summary_start - _DATA_END_SIZE)
        self.channels.update(summary.channels)
        self.schemas.update(summary.schemas)
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            self.indexed_chunk(index)
        self.past_metadata = True
        for ai in summary.attachment_indexes:
            rec = self.record_at(ai.offset)
            if isinstance(rec, Attachment) and rec.name == ai.name:
                self.attachment(rec, ai.offset)
            else:
                self.problems.append(f"attachment {ai.name!r} at byte {ai.offset}: unreadable")
        for mi in summary.metadata_indexes:
            rec = self.record_at(mi.offset)
            if isinstance(rec, Metadata) and rec.name == mi.name:
                self.metadata[rec.name] = dict(rec.metadata)
                self.metadata_at[rec.name] = mi.offset
            else:
                self.problems.append(f"metadata {mi.name!r} at byte {mi.offset}: unreadable")
        self.check_counts(summary)
        return True

    def check_data_section(self, data_end_at: int) -> None:
        data_end = self.record_at(data_end_at)
        if not isinstance(data_end, DataEnd):
            self.problems.append(f"data section end (byte {data_end_at}): unreadable")
        elif data_end.data_section_crc == 0:
            self.problems.append("data section without a CRC: metadata cannot be checked")
        elif zlib.crc32(self.buf[:data_end_at]) != data_end.data_section_crc:
            self.problems.append(f"data section (bytes 0-{data_end_at}): CRC mismatch")
        else:
            self.data_section_checked = True

    def attachment(self, rec: Attachment, at: int) -> None:
        """Check the CRC of ``rec`` (at byte ``at``); keep the metadata digest if it is one.

        Every attachment's CRC is checked, not only the digest's: a damaged name would
        otherwise turn the digest into someone else's attachment, and the metadata unchecked.
        """
        digest = rec.name == METADATA_DIGEST_ATTACHMENT
        where = f"{'metadata digest' if digest else repr(rec.name)} (attachment at byte {at})"
        length = int.from_bytes(self.buf[at + 1 : at + _RECORD_HEADER_SIZE], "little")
        body = self.buf[at + _RECORD_HEADER_SIZE : at + _RECORD_HEADER_SIZE + length]
        crc = int.from_bytes(body[-_CRC_SIZE:], "little")
        if crc == 0:
            self.problems.append(f"{where}: no CRC, cannot be checked")
        elif zlib.crc32(body[:-_CRC_SIZE]) != crc:
            self.problems.append(f"{where}: CRC mismatch")
        elif not digest:
            return
        elif (crcs := _parse_digest(rec.data)) is None:
            self.problems.append(f"{where}: not a digest")
        else:
            self.digest, self.digest_at = crcs, at

    def check_metadata(self, closed: bool) -> bool:
        """Check every metadata record against the digest (a problem for each that does not
        match); whether the metadata read is what was written."""
        if self.digest is None:
            return self.data_section_checked
        matches = True
        for name, data in self.metadata.items():
            want = self.digest.get(name)
            at = self.metadata_at.get(name, 0)
            if want is None:
                self.problems.append(f"metadata {name!r} at byte {at}: not in the metadata digest")
                matches = False
            elif _metadata_crc(name, data) != want:
                self.problems.append(
                    f"metadata {name!r} at byte {at}: does not match its digest (byte "
                    f"{self.digest_at}): altered"
                )
                matches = False
        if closed or self.past_metadata:
            # Not a cut inside the metadata records: a record the digest names was lost.
            for name in self.digest.keys() - self.metadata.keys():
                self.problems.append(f"metadata {name!r} (in the digest): not found")
        return matches

    def indexed_chunk(self, index: ChunkIndex) -> None:
        at = index.chunk_start_offset
        where = f"chunk at byte {at} ({_span(index.message_start_time, index.message_end_time)})"
        rec = self.record_at(at)
        if not isinstance(rec, Chunk):
            self.problems.append(f"{where}: unreadable")
        else:
            self.chunk(rec, where)

    def check_counts(self, summary: Summary) -> None:
        stats = summary.statistics
        if stats is None:
            self.problems.append("summary without statistics: message count cannot be checked")
            self.lost_unknown = True
            return
        missing = stats.message_count - self.messages_read
        if missing > 0 and not self.problems:
            self.problems.append(f"{missing} of {stats.message_count} messages not found")
        elif missing < 0:
            self.problems.append(
                f"{self.messages_read} messages read where the summary counts {stats.message_count}"
            )
        self.lost = max(missing, 0)

    def linear(self) -> bool:
        """Read record by record from the start; True if a footer closed the file."""
        stream = self.stream
        stream.seek(0)
        records = StreamReader(
            stream, emit_chunks=True, validate_crcs=True, record_size_limit=len(self.buf)
        ).records
        lost_chunk: int | None = None
        closed = data_end = False
        while True:
            start = stream.tell()
            try:
                rec = next(records)
            except StopIteration:
                break
            except RecordLengthLimitExceeded:
                # A chunk longer than the file is a killed writer's open chunk (cut short);
                # another record that long is a damaged length.
                if self.buf[start] != Opcode.CHUNK:
                    self.problems.append(f"unreadable from byte {start} of {len(self.buf)}")
                    self.lost_unknown = True
                break
            except CRCValidationError:
                self.problems.append(f"data section (bytes 0-{start}): CRC mismatch")
                break
            except _PARSE_ERRORS as exc:
                if stream.tell() < len(self.buf) or not self.cut_at(start):
                    self.problems.append(
                        f"unreadable from byte {start} of {len(self.buf)} ({type(exc).__name__})"
                    )
                    self.lost_unknown = True
                break
            if lost_chunk is not None and not isinstance(rec, MessageIndex):
                self.lose(lost_chunk)
                lost_chunk = None
            if isinstance(rec, Chunk):
                self.past_metadata = True
                span = _span(rec.message_start_time, rec.message_end_time)
                if not self.chunk(rec, f"chunk at byte {start} ({span})"):
                    lost_chunk = 0
            elif isinstance(rec, MessageIndex):
                if lost_chunk is not None:
                    lost_chunk += len(rec.records)
            elif data_end and isinstance(rec, Metadata | Channel | Schema | Attachment):
                # The summary's copies, unchecked on this path (its CRC failed or could not be
                # found): the data section's, checked, are the ones read.
                continue
            elif isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
                self.metadata_at[rec.name] = start
            elif isinstance(rec, Attachment):
                self.attachment(rec, start)
            elif isinstance(rec, Channel):
                self.channels[rec.id] = rec
            elif isinstance(rec, Schema):
                self.schemas[rec.id] = rec
            elif isinstance(rec, DataEnd):
                data_end = self.past_metadata = True
                if rec.data_section_crc == 0:
                    self.problems.append("data section without a CRC: metadata cannot be checked")
                else:
                    self.data_section_checked = True  # the stream reader checked it
            elif isinstance(rec, Footer):
                closed = True
                break
        if lost_chunk is not None:
            self.lose(lost_chunk)
        n = len(self.buf)
        if (
            not closed
            and not self.lost_unknown
            and n > MAGIC_SIZE
            and _has_magic(self.buf, n - MAGIC_SIZE)
        ):
            # Its writer closed it: records that stop before the footer are damage, not a cut,
            # and the messages of the rest of the file cannot be counted.
            self.problems.append(f"unreadable from byte {start} of {n}, before the footer")
            self.lost_unknown = True
        if closed:
            end = stream.tell()
            if not data_end:
                self.problems.append("no data section end: the data section cannot be checked")
            tail = self.buf[end:]
            if len(tail) < MAGIC_SIZE and tail == self.buf[: len(tail)]:
                closed = False  # cut inside the closing magic: every record is there, unclosed
            elif end + MAGIC_SIZE != len(self.buf) or not _has_magic(self.buf, end):
                self.problems.append(f"bytes {end}-{len(self.buf)} after the footer: damaged")
        return closed

    def cut_at(self, start: int) -> bool:
        """Whether the end of the file cuts the record at byte ``start`` (its opcode and length,
        or the length it declares, reach past the last byte): a record that fits but does not
        parse is damaged."""
        header = self.buf[start + 1 : start + 9]
        return len(header) < 8 or start + 9 + int.from_bytes(header, "little") > len(self.buf)

    def lose(self, n: int) -> None:
        """Count the messages of a damaged chunk (0: its message indexes were lost too)."""
        self.lost += n
        if n == 0:
            self.lost_unknown = True

    def result(self, closed: bool) -> LogData:
        metadata_checked = self.check_metadata(closed)
        if self.orphans:
            self.problems.append(f"{self.orphans} messages on channels whose record was lost")
            self.lost += self.orphans
        damage = None
        if self.problems:
            damage = LogDamage(
                problems=tuple(self.problems),
                messages_lost=None if self.lost_unknown else self.lost,
            )
        topics = {name: rec for name, rec in self.topics.items() if rec.log_time_ns}
        schema_names = {sid: s.name for sid, s in self.schemas.items()}
        return LogData(
            path=self.path,
            topics=topics,
            schemas={ch.topic: schema_names.get(ch.schema_id, "") for ch in self.channels.values()},
            metadata=self.metadata,
            complete=closed and damage is None,
            end_t_s=None if self.last_ns is None else self.last_ns / 1e9,
            damage=damage,
            metadata_checked=metadata_checked and damage is None,
        )


def read_mcap(path: str | Path) -> LogData:
    """Read and check a whole MCAP file (closed, cut short, or damaged: see the module).

    A file that cannot be read, or that does not start with the MCAP magic, raises LogError.
    """
    p = Path(path)
    try:
        buf = p.read_bytes()
    except OSError as exc:
        raise LogError(f"{p}: cannot read log ({exc.strerror or exc})") from None
    if not _has_magic(buf, 0):
        raise LogError(
            f"{p}: not an MCAP file (bad magic); expected a .mcap log written by groundstation"
        )
    reading = _Reading(p, buf)
    if reading.with_summary():
        return reading.result(closed=True)
    return reading.result(closed=reading.linear())
