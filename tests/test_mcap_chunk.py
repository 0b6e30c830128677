"""edges/mcap_chunk.chunk_records gives what the mcap library's breakup_chunk gives (records, or
the same exception), on every chunk of a sim log, on compressed chunks, and on chunks whose
records were damaged under a matching CRC (what only a CRC-checked but foreign writer could
leave)."""

from __future__ import annotations

import dataclasses
import io
import random
import zlib
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.records import Chunk, McapRecord
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_chunk import chunk_records
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _chunks(data: bytes) -> list[Chunk]:
    records = StreamReader(io.BytesIO(data), emit_chunks=True).records
    return [r for r in records if isinstance(r, Chunk)]


@pytest.fixture(scope="module")
def sim_chunks(tmp_path_factory: pytest.TempPathFactory) -> list[Chunk]:
    text = (MISSIONS / "takeoff.toml").read_text(encoding="utf-8")
    mission = dataclasses.replace(parse_mission(text, "takeoff"), duration_s=2.0)
    path = tmp_path_factory.mktemp("mcap-chunk") / "t.mcap"
    run_sim(SimSetup(mission, "lqr", 1, PAPER_VEHICLE, ControllersConfig()), path)
    chunks = _chunks(path.read_bytes())
    assert len(chunks) >= 2
    return chunks


def _outcome(read: Callable[[Chunk], list[McapRecord]], chunk: Chunk) -> object:
    """The records read, or the type of the exception raised (what is compared)."""
    try:
        return read(chunk)
    except Exception as exc:
        return type(exc)


def test_every_chunk_of_a_sim_log_reads_as_breakup_chunk(sim_chunks: list[Chunk]) -> None:
    for chunk in sim_chunks:
        got = chunk_records(chunk)
        assert got == breakup_chunk(chunk, validate_crc=True)
        assert len(got) > 0


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4])
def test_compressed_chunks_read_as_breakup_chunk(compression: CompressionType) -> None:
    out = io.BytesIO()
    writer = Writer(out, compression=compression, chunk_size=2048)
    writer.start()
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/t{i}", "json", schema) for i in range(3)]
    for k in range(300):
        data = b'{"k": %d, "pad": "%s"}' % (k, b"x" * (k % 40))
        writer.add_message(channels[k % 3], log_time=k, data=data, publish_time=k, sequence=k)
    writer.finish()
    chunks = _chunks(out.getvalue())
    assert len(chunks) >= 2 and all(c.compression == compression.name.lower() for c in chunks)
    for chunk in chunks:
        assert chunk_records(chunk) == breakup_chunk(chunk, validate_crc=True)


def test_a_crc_mismatch_raises_as_breakup_chunk(sim_chunks: list[Chunk]) -> None:
    chunk = sim_chunks[0]
    data = bytearray(chunk.data)
    data[len(data) // 2] ^= 0x01
    bad = dataclasses.replace(chunk, data=bytes(data))
    with pytest.raises(CRCValidationError):
        chunk_records(bad)
    with pytest.raises(CRCValidationError):
        breakup_chunk(bad, validate_crc=True)


def test_damaged_records_under_a_matching_crc_fail_or_read_as_breakup_chunk(
    sim_chunks: list[Chunk],
) -> None:
    rng = random.Random(20261218)
    outcomes: set[str] = set()
    for _ in range(400):
        chunk = rng.choice(sim_chunks)
        data = bytearray(chunk.data)
        kind = rng.randrange(3)
        at = rng.randrange(len(data))
        if kind == 0:
            del data[at:]  # cut
        elif kind == 1:
            data[at] ^= 1 << rng.randrange(8)  # a flipped bit (a length, an id, a byte of JSON)
        else:
            data[at : at + 8] = rng.randbytes(8)  # a random field
        damaged = dataclasses.replace(
            chunk, data=bytes(data), uncompressed_size=len(data), uncompressed_crc=zlib.crc32(data)
        )
        want = _outcome(lambda c: breakup_chunk(c, validate_crc=True), damaged)
        got = _outcome(chunk_records, damaged)
        assert got == want, (kind, at)
        outcomes.add("raised" if isinstance(want, type) else "read")
    assert outcomes == {"raised", "read"}
