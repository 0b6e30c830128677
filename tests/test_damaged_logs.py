"""Damaged logs are never silently wrong: every damaged copy of a sim log (cut short, one bit
flipped, a 4 KiB block zeroed) is either reported (LogError, incomplete or damaged) or reads
exactly as the original, messages and metrics alike; none is complete with other numbers."""

from __future__ import annotations

import functools
import json
import random
import tempfile
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from groundstation.analysis.trial import analyze_log
from groundstation.cli.main import main
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import LogData, read_log
from groundstation.errors import LogError
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
SEED = 20261217
TRUNCATIONS = 90
BIT_FLIPS = 150
ZEROED_BLOCKS = 40
BLOCK = 4096


@functools.cache
def original() -> bytes:
    """A short takeoff flown in the fast sim, with small chunks (many chunk boundaries)."""
    text = (MISSIONS / "takeoff.toml").read_text().replace("duration_s = 12.0", "duration_s = 3.0")
    setup = SimSetup(parse_mission(text, "takeoff"), "lqr", 1, PAPER_VEHICLE, ControllersConfig())
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.mcap"
        run_sim(setup, p)
        return p.read_bytes()


def messages(log: LogData) -> dict[str, list[dict[str, Any]]]:
    return {topic: log.topic(topic) for topic in log.topics}


def metrics(path: Path) -> dict[str, Any]:
    rec = analyze_log(path).as_json()
    del rec["log"]
    return rec


def mutants() -> list[tuple[str, bytes]]:
    data = original()
    rng = random.Random(SEED)
    n = len(data)
    out: list[tuple[str, bytes]] = []
    # Cuts anywhere, and at the last bytes (footer, closing magic) where summaries live.
    cuts = sorted({*rng.sample(range(8, n), TRUNCATIONS - 10), *range(n - 10, n)})
    out += [(f"cut at {c} of {n}", data[:c]) for c in cuts]
    # One flipped bit: anywhere, and a third of them in the summary and footer.
    summary_from = n - 4096
    for k in range(BIT_FLIPS):
        at = rng.randrange(summary_from, n) if k % 3 == 0 else rng.randrange(n)
        bit = rng.randrange(8)
        b = bytearray(data)
        b[at] ^= 1 << bit
        out.append((f"bit {bit} of byte {at} flipped", bytes(b)))
    for _ in range(ZEROED_BLOCKS):
        at = rng.randrange(0, n - BLOCK)
        b = bytearray(data)
        b[at : at + BLOCK] = bytes(BLOCK)
        out.append((f"bytes {at}-{at + BLOCK} zeroed", bytes(b)))
    return out


def test_the_original_reads_complete(tmp_path: Path) -> None:
    p = tmp_path / "orig.mcap"
    p.write_bytes(original())
    log = read_log(p)
    assert log.complete and log.damage is None
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert len(summary.chunk_indexes) >= 3  # damage can land in, between and after chunks
    assert sum(len(r) for r in log.topics.values()) == summary.statistics.message_count


def test_every_damaged_copy_is_reported_or_reads_identically(tmp_path: Path) -> None:
    orig = tmp_path / "orig.mcap"
    orig.write_bytes(original())
    want_log = read_log(orig)
    want_messages = messages(want_log)
    want_metrics = metrics(orig)
    seen = {"error": 0, "incomplete": 0, "damaged": 0, "identical": 0}
    cases = mutants()
    assert len(cases) >= 250
    p = tmp_path / "mutant.mcap"
    for what, data in cases:
        p.write_bytes(data)
        try:
            log = read_log(p)
        except LogError:
            seen["error"] += 1
            continue
        got = messages(log)
        if log.complete:
            assert log.damage is None, what
            assert got == want_messages, what
            assert log.metadata == want_log.metadata, what
            assert metrics(p) == want_metrics, what
            seen["identical"] += 1
            continue
        seen["damaged" if log.damage is not None else "incomplete"] += 1
        if log.damage is None:
            # Cut short but not damaged: what was read is the start of what was written.
            for topic, msgs in got.items():
                assert msgs == want_messages[topic][: len(msgs)], (what, topic)
        else:
            assert log.damage.problems, what
        try:
            rec = analyze_log(p).as_json()
        except LogError:
            continue
        assert rec["complete"] is False, what
        assert (rec["damage"] is not None) == (log.damage is not None), what
    # Every byte of the file is under a CRC: no damaged copy passes as whole. The cuts read as
    # incomplete; the flips and zeroed blocks as damaged, or cut short where a record's length
    # was hit.
    assert seen["identical"] == 0, seen
    assert seen["incomplete"] >= TRUNCATIONS - 10 and seen["damaged"] >= BIT_FLIPS, seen


def _zero_a_chunk(data: bytes, path: Path, which: int) -> tuple[bytes, int]:
    """``data`` with the middle of chunk ``which`` zeroed, and how many messages that chunk holds."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        idx = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[which]
        count = sum(
            1
            for _, _, m in reader.iter_messages(log_time_order=False)
            if idx.message_start_time <= m.log_time <= idx.message_end_time
        )
    mid = idx.chunk_start_offset + idx.chunk_length // 2
    b = bytearray(data)
    b[mid : mid + 64] = bytes(64)
    return bytes(b), count


def test_a_zeroed_chunk_says_where_and_how_many_messages_were_lost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    orig = tmp_path / "orig.mcap"
    orig.write_bytes(original())
    data, in_chunk = _zero_a_chunk(original(), orig, 1)
    p = tmp_path / "damaged.mcap"
    p.write_bytes(data)
    log = read_log(p)
    assert not log.complete
    assert log.damage is not None
    assert any("chunk at byte" in s and "CRC mismatch" in s for s in log.damage.problems)
    total = sum(len(r) for r in read_log(orig).topics.values())
    assert log.damage.messages_lost == total - sum(len(r) for r in log.topics.values())
    assert 0 < log.damage.messages_lost <= in_chunk

    assert main(["analyze", str(p), "--json"]) == 0
    (rec,) = json.loads(capsys.readouterr().out)
    assert rec["complete"] is False
    assert rec["damage"]["messages_lost"] == log.damage.messages_lost
    assert any("CRC mismatch" in s for s in rec["damage"]["problems"])
    assert main(["analyze", str(p)]) == 0
    assert "DAMAGED" in capsys.readouterr().out

    out = tmp_path / "report"
    assert main(["analyze", str(orig), str(p), "--report", str(out), "--no-figures"]) == 0
    capsys.readouterr()
    md = (out / "report.md").read_text(encoding="utf-8")
    assert f"{p}: damaged" in md
    doc = json.loads((out / "report.json").read_text(encoding="utf-8"))
    damaged = [t for t in doc["trials"] if t["damage"] is not None]
    assert [t["log"] for t in damaged] == [str(p)]
    # The damaged log's trial is listed but not averaged: one complete trial in the table.
    (row,) = doc["tables"]["takeoff"]
    assert row["complete"] == 1 and row["excluded"] == 1


def test_a_flipped_metadata_bit_is_damage(tmp_path: Path) -> None:
    # Metadata records have no CRC of their own: the data section's CRC covers them.
    data = original()
    at = data.index(b"duration_s = 3.0") + len("duration_s = ")
    b = bytearray(data)
    b[at] ^= 0x04  # 3 -> 7: another mission, other metrics
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(b))
    log = read_log(p)
    assert "duration_s = 7.0" in log.metadata["mission"]["text"]
    assert not log.complete
    assert log.damage is not None
    assert any("data section" in s for s in log.damage.problems)
    assert analyze_log(p).as_json()["damage"] is not None
