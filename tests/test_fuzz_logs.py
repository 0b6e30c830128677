"""The log reader under generated damage (hypothesis driving the bench's generator and checks):
every damaged copy of a short sim log is refused with one line, read as incomplete or damaged
with nothing but the original's messages in order, or read complete and identical; never a
traceback, a hang or a silently wrong read. And the reader bugs the bench found."""

from __future__ import annotations

import dataclasses
import io
import random
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Chunk, Footer, McapRecord, Metadata
from mcap.stream_reader import StreamReader

from groundstation.bench.fuzz import REPO
from groundstation.bench.fuzz_logs import (
    Mutant,
    Original,
    _in_order,
    check_read,
    classify_log,
    fuzz_logs,
    make_original,
    messages_of,
    mutate_log,
)
from groundstation.edges.mcap_log import read_log

ACCEPTABLE = ("ok", "refused", "metadata_unchecked")


@pytest.fixture(scope="module")
def orig(tmp_path_factory: pytest.TempPathFactory) -> Original:
    return make_original(tmp_path_factory.mktemp("fuzz-logs"), REPO)


@pytest.fixture(scope="module")
def mutant_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz-logs-mutant") / "mutant.mcap"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rng=st.randoms(use_true_random=False))
def test_any_damaged_copy_is_refused_reported_or_identical(
    orig: Original, mutant_path: Path, rng: random.Random
) -> None:
    mutant = mutate_log(orig.data, rng)
    outcome, detail = classify_log(orig, mutant, mutant_path)
    assert outcome in ACCEPTABLE, (mutant.what, detail)


def test_bench_generator_finds_no_failure_on_a_small_run() -> None:
    counts = fuzz_logs(300, 7, None)
    assert counts.inputs == 300
    assert counts.failures == 0, counts.examples
    # The generator reaches every kind of read.
    assert counts.refused > 0 and counts.ok > 0
    assert counts.incomplete > 0 and counts.damaged > 0


def test_the_checks_can_fail(orig: Original, mutant_path: Path) -> None:
    mutant_path.write_bytes(orig.data)
    log = read_log(mutant_path)
    got = messages_of(log)
    assert check_read(orig, log, got, cut=False) is None
    topic = "/estimate"
    t_ns, msg = orig.messages[topic][3]
    other = {**orig.messages, topic: [*orig.messages[topic]]}
    other[topic][3] = (t_ns, {**msg, "zz": 1})
    assert check_read(dataclasses.replace(orig, messages=other), log, got, cut=False) == (
        "complete, but the messages differ"
    )
    assert _in_order([(1, "a"), (3, "c")], [(1, "a"), (2, "b"), (3, "c")])
    assert not _in_order([(1, "a"), (1, "a")], [(1, "a"), (2, "b")])  # repeated
    assert not _in_order([(3, "c"), (1, "a")], [(1, "a"), (2, "b"), (3, "c")])  # reordered
    assert not _in_order([(9, "z")], [(1, "a")])  # never written


def _records(data: bytes) -> list[tuple[int, McapRecord]]:
    """(byte offset, record) of a whole file, chunks unopened."""
    stream = io.BytesIO(data)
    records = StreamReader(stream, emit_chunks=True).records
    out = []
    while True:
        at = stream.tell()
        try:
            out.append((at, next(records)))
        except StopIteration:
            return out


def _huge_length(data: bytearray, at: int) -> None:
    """Overwrite the length field of the record at ``at`` (after its opcode byte)."""
    struct.pack_into("<Q", data, at + 1, 2**62)


def test_a_closed_log_read_past_a_damaged_summary_does_not_count_an_unread_tail_as_zero(
    orig: Original, tmp_path: Path
) -> None:
    # Found by the bench: a damaged summary sends the reader through the records from the start;
    # where a chunk's length was damaged to more than the file it stopped as at a killed
    # writer's open chunk, and said "0 messages lost" of a closed file it had barely read.
    recs = _records(orig.data)
    chunk_at = next(at for at, r in recs if isinstance(r, Chunk))
    footer = next(r for _, r in recs if isinstance(r, Footer))
    assert isinstance(footer, Footer)
    b = bytearray(orig.data)
    _huge_length(b, chunk_at)
    b[footer.summary_start + 20] ^= 0x10
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert not log.complete and log.damage is not None
    assert log.damage.messages_lost is None
    assert any("before the footer" in s for s in log.damage.problems), log.damage.problems
    outcome, detail = classify_log(orig, Mutant(bytes(b), "test", cut=False), tmp_path / "c.mcap")
    assert outcome == "ok" and detail == "damaged"


def test_a_damaged_record_length_is_not_taken_for_a_cut(orig: Original, tmp_path: Path) -> None:
    # Found by the bench: a metadata record (not a chunk) longer than the file, in a copy whose
    # end is gone, read as "cut short, not damaged".
    recs = _records(orig.data)
    last_metadata_at = max(at for at, r in recs if isinstance(r, Metadata))
    b = bytearray(orig.data)
    _huge_length(b, last_metadata_at)
    b[-600:] = bytes(600)  # the footer and the closing magic
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert not log.complete and log.damage is not None
    assert log.damage.messages_lost is None
    assert any(f"unreadable from byte {last_metadata_at}" in s for s in log.damage.problems)


def test_a_killed_writers_open_chunk_is_still_a_cut(orig: Original, tmp_path: Path) -> None:
    # The other side of the fix above: a chunk longer than what is left is a cut, not damage.
    recs = _records(orig.data)
    chunks = [at for at, r in recs if isinstance(r, Chunk)]
    b = bytearray(orig.data[: chunks[2] + 1000])
    _huge_length(b, chunks[2])
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert not log.complete and log.damage is None
    got = messages_of(log)
    assert 0 < sum(len(m) for m in got.values()) < orig.message_count
    assert check_read(orig, log, got, cut=True) is None


def test_a_length_beyond_what_python_can_index_is_damage(orig: Original, tmp_path: Path) -> None:
    # Found by the bench: a chunk's records length of 2**64 - 1 raised OverflowError.
    recs = _records(orig.data)
    chunk_at = [at for at, r in recs if isinstance(r, Chunk)][1]
    b = bytearray(orig.data)
    # opcode, length, start and end time, uncompressed size and CRC, "" compression: 41 bytes
    struct.pack_into("<Q", b, chunk_at + 41, 2**64 - 1)
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert not log.complete and log.damage is not None
    assert any(f"chunk at byte {chunk_at}" in s for s in log.damage.problems)


def test_a_damaged_summary_does_not_rename_what_the_data_section_holds(
    orig: Original, tmp_path: Path
) -> None:
    # Found by the bench (a KeyError in the analysis): read past a damaged summary, the
    # summary's copy of a channel, with another schema id, replaced the checked one.
    recs = _records(orig.data)
    footer = recs[-1][1]
    assert isinstance(footer, Footer)
    summary_channels = [
        at for at, r in recs if isinstance(r, Channel) and at > footer.summary_start
    ]
    p0 = tmp_path / "o.mcap"
    p0.write_bytes(orig.data)
    want = read_log(p0).schemas
    b = bytearray(orig.data)
    at = summary_channels[1]
    (schema_id,) = struct.unpack_from("<H", b, at + 11)  # opcode, length, channel id
    struct.pack_into("<H", b, at + 11, schema_id + 1)
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert not log.complete and log.damage is not None
    assert log.schemas == want


def test_a_record_that_fits_but_does_not_parse_is_damage(orig: Original, tmp_path: Path) -> None:
    # Found by the bench: a metadata record whose name length was damaged read on to the end
    # of a copy whose footer was gone, and was taken for a cut.
    recs = _records(orig.data)
    at = max(a for a, r in recs if isinstance(r, Metadata))
    b = bytearray(orig.data)
    struct.pack_into("<I", b, at + 9, 2**32 - 16)  # the name's length
    b[-600:] = bytes(600)
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert not log.complete and log.damage is not None
    assert log.damage.messages_lost is None
    assert any(f"unreadable from byte {at}" in s for s in log.damage.problems)
