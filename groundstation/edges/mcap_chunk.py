"""MCAP records parsed by the ``mcap`` library's record readers from bytes in memory: a chunk's
records, and the message and message index records at the offsets an index gives.

:func:`chunk_records` is ``mcap.stream_reader.breakup_chunk(chunk, validate_crc=True)``: the
library decompresses the chunk and checks its CRC (``get_chunk_data_stream``), and each record is
parsed by the library's own reader (``Message.read``, ``Channel.read``, ``Schema.read``;
``MessageIndex.read`` for :func:`message_index_at`). Only the stream those readers pull fields
from differs: the library's ``ReadDataStream`` reads every field through a file object and keeps
a running CRC (for the data section's check, which is done once over the file's bytes instead),
which is most of the cost of reading a log; :class:`_BufferStream` reads the same fields by
offset from the bytes. It fails as ``ReadDataStream`` does: a number past the end raises
``EndOfFile`` (nothing left) or ``struct.error`` (a short number), bytes past the end
``EndOfFile``, a short byte string is returned short.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, MessageIndex, Schema
from mcap.stream_reader import get_chunk_data_stream

PARSE_ERRORS = (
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

_Unpack = Callable[[bytes, int], tuple[int]]
_U16: _Unpack = struct.Struct("<H").unpack_from
_U32: _Unpack = struct.Struct("<I").unpack_from
_U64: _Unpack = struct.Struct("<Q").unpack_from
_MESSAGE, _CHANNEL, _SCHEMA = int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)
_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)


class _BufferStream(ReadDataStream):
    """``ReadDataStream``'s reads, from a bytes object by offset (no file object, no CRC)."""

    __slots__ = ("_buf", "count")
    count: int  # a slot, not the base class's property: read once per field

    def __init__(self, buf: bytes) -> None:  # no super().__init__: there is no file object
        self._buf = buf
        self.count = 0

    def read(self, length: int) -> bytes:
        if length == 0:
            return b""
        if length > sys.maxsize:
            raise OverflowError("a length beyond what Python can index")  # as BytesIO.read
        start = self.count
        data = self._buf[start:] if length < 0 else self._buf[start : start + length]
        if not data:
            raise EndOfFile()
        self.count = start + len(data)
        return data

    def read1(self) -> int:
        pos = self.count
        if pos >= len(self._buf):
            raise EndOfFile()
        self.count = pos + 1
        return self._buf[pos]

    def read2(self) -> int:
        pos = self.count
        try:
            value = _U16(self._buf, pos)[0]
        except struct.error as exc:
            raise self._past_end(pos, exc) from None
        self.count = pos + 2
        return value

    def read4(self) -> int:
        pos = self.count
        try:
            value = _U32(self._buf, pos)[0]
        except struct.error as exc:
            raise self._past_end(pos, exc) from None
        self.count = pos + 4
        return value

    def read8(self) -> int:
        pos = self.count
        try:
            value = _U64(self._buf, pos)[0]
        except struct.error as exc:
            raise self._past_end(pos, exc) from None
        self.count = pos + 8
        return value

    def _past_end(self, pos: int, exc: struct.error) -> Exception:
        """What ``ReadDataStream`` raises for a number read at ``pos``: nothing left there is
        the end of the file, a few bytes are a short number."""
        return EndOfFile() if pos >= len(self._buf) else exc

    def read_prefixed_string(self) -> str:
        return str(self.read(self.read4()), "utf-8")

    def checksum(self) -> int:
        raise RuntimeError("a chunk's records carry no CRC: the chunk's CRC is checked whole")


def chunk_records(chunk: Chunk) -> list[McapRecord]:
    """The chunk's channels, schemas and messages in file order (other records skipped), as
    ``breakup_chunk(chunk, validate_crc=True)`` gives them; raises ``CRCValidationError`` if
    the chunk's CRC does not match, the library's parse errors if a record does not parse."""
    return records_of(chunk_data(chunk))


def records_of(data: bytes) -> list[McapRecord]:
    """The channels, schemas and messages of a chunk's records (its CRC-checked bytes)."""
    size = len(data)
    stream = _BufferStream(data)
    records: list[McapRecord] = []
    append = records.append
    read_message = Message.read
    while stream.count < size:
        opcode = stream.read1()
        length = stream.read8()
        if opcode == _MESSAGE:
            append(read_message(stream, length))
        elif opcode == _CHANNEL:
            append(Channel.read(stream))
        elif opcode == _SCHEMA:
            append(Schema.read(stream))
        else:
            stream.read(length)
    return records


def chunk_data(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed and CRC-checked by the library (``CRCValidationError``
    if the CRC does not match)."""
    checked, size = get_chunk_data_stream(chunk, validate_crc=True)
    return checked.read(size)


def message_index_at(buf: bytes, offset: int) -> MessageIndex | None:
    """The message index record at byte ``offset`` of ``buf`` (parsed by the library's
    ``MessageIndex.read``); None if another record is there, or one that does not parse or does
    not fill its length."""
    stream = _BufferStream(buf)
    stream.count = offset
    try:
        if stream.read1() != _MESSAGE_INDEX:
            return None
        end = stream.read8()
        end += stream.count
        index = MessageIndex.read(stream)
    except PARSE_ERRORS:
        return None
    return index if stream.count == end else None


class IndexMismatch(ValueError):
    """A message index entry that does not point at its message."""


def message_data_at(records: bytes, channel_id: int, index: list[tuple[int, int]]) -> list[bytes]:
    """The data of the messages a chunk's message index gives (log time ns, offset in the
    chunk's records), each record parsed by the library's ``Message.read``; IndexMismatch where
    no message record of that channel and log time is, the library's parse errors where one
    does not parse."""
    stream = _BufferStream(records)
    read_message = Message.read
    out: list[bytes] = []
    for log_time, at in index:
        stream.count = at
        if stream.read1() != _MESSAGE:
            raise IndexMismatch(f"no message record at byte {at} of its chunk's records")
        m = read_message(stream, stream.read8())
        if m.channel_id != channel_id or m.log_time != log_time:
            raise IndexMismatch(f"another message at byte {at} of its chunk's records")
        out.append(m.data)
    return out
