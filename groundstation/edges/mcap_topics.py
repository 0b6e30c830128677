"""One topic's messages as read from an MCAP log: log times at once, bytes and JSON when first
read.

A closed, intact log (every CRC matched, the message indexes count every message the
statistics count) is read through its message indexes: a topic's log times come from them,
and its message records are parsed (by the ``mcap`` library's ``Message.read``, at the offsets
the indexes give in the CRC-checked chunk bytes) only when its messages are first read, so a
reader of a few topics parses only theirs. Any other log is read record by record and its
messages' bytes are kept as read.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from operator import itemgetter
from pathlib import Path
from typing import Any

import orjson

from groundstation.edges.mcap_chunk import PARSE_ERRORS, IndexMismatch, message_data_at
from groundstation.errors import LogError


class TopicRecords:
    """One topic's messages in file order: their log times, and their JSON decoded on first use."""

    def __init__(self, topic: str, path: Path) -> None:
        self.topic = topic
        self.path = path
        self.log_time_ns: list[int] = []
        """MCAP log time of each message, ns."""
        self.data: list[bytes] = []
        """Each message's bytes (where read record by record; see :meth:`add_indexed`)."""
        self._indexed: list[tuple[int, bytes, list[tuple[int, int]]]] = []
        """(channel id, a chunk's CRC-checked records, (log time ns, offset) of each message)."""
        self._messages: list[dict[str, Any]] | None = None

    def add_indexed(self, channel_id: int, records: bytes, index: list[tuple[int, int]]) -> None:
        """One chunk's messages of this topic by their index (file order), parsed when first
        read: ``records`` is the chunk's records, ``index`` each message's log time and offset."""
        self.log_time_ns.extend(map(itemgetter(0), index))
        self._indexed.append((channel_id, records, index))

    def _read_indexed(self) -> None:
        for channel_id, records, index in self._indexed:
            try:
                self.data.extend(message_data_at(records, channel_id, index))
            except IndexMismatch as exc:
                raise self._index_error(str(exc)) from None
            except PARSE_ERRORS as exc:
                raise self._index_error(f"unreadable ({type(exc).__name__})") from None
        self._indexed = []

    def _index_error(self, what: str) -> LogError:
        return LogError(
            f"{self.path}: a message of {self.topic} as its index gives it: {what}, although "
            "every CRC matches: not written by groundstation"
        )

    @property
    def messages(self) -> list[dict[str, Any]]:
        """Decoded JSON of each message; a message that is not JSON raises LogError."""
        if self._messages is None:
            if self._indexed:
                self._read_indexed()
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


class TopicMessages(Mapping[str, list[dict[str, Any]]]):
    """Decoded messages per topic, each topic decoded when first read."""

    def __init__(self, topics: Mapping[str, TopicRecords]) -> None:
        self._topics = topics

    def __getitem__(self, topic: str) -> list[dict[str, Any]]:
        return self._topics[topic].messages

    def __iter__(self) -> Iterator[str]:
        return iter(self._topics)

    def __len__(self) -> int:
        return len(self._topics)
