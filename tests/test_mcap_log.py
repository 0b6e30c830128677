"""MCAP log: round trip on a real file, the format readers rely on, truncation, and a writer and
a simulator killed with SIGKILL."""

from __future__ import annotations

import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Attachment, Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from groundstation.analysis.trial import analyze_log
from groundstation.cli.main import main
from groundstation.edges.mcap_log import (
    HAND_OVER_BYTES,
    LOG_FORMAT_VERSION,
    PROFILE,
    SCHEMAS,
    LogWriter,
    read_log,
    schema_for_topic,
    stamp,
)
from groundstation.errors import LogError

REPO = Path(__file__).resolve().parent.parent
META = {
    "run": {"driver": "test", "seed": "7", "log_format_version": LOG_FORMAT_VERSION},
    "mission": {"name": "m", "text": "[mission]\nname = 'm'\n"},
}


def pose_message(t: float, x: float) -> dict[str, object]:
    return {
        "timestamp": stamp(t),
        "frame_id": "world",
        "pose": {
            "position": {"x": x, "y": 2.0 * x, "z": 1.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
        "t_s": t,
    }


def write_sample_log(path: Path, n: int, **kwargs: float) -> list[tuple[str, dict[str, object]]]:
    """A log of ``n`` ticks (pose + estimate each); returns what was written, in order."""
    written: list[tuple[str, dict[str, object]]] = []
    with LogWriter(path, META, **kwargs) as log:  # type: ignore[arg-type]
        for k in range(n):
            t = k / 100.0
            pose = pose_message(t, 0.01 * k)
            est = {
                "t_s": t,
                "p_world_m": [0.01 * k, 0.0, 1.0],
                "v_world_mps": [1.0, 0.0, 0.0],
                "q_world_body": [1.0, 0.0, 0.0, 0.0],
            }
            log.write("/mocap/quad/pose", t, pose)
            log.write("/estimate", t, est)
            written += [("/mocap/quad/pose", pose), ("/estimate", est)]
        log.event(n / 100.0, "end", "done")
    return written


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    written = write_sample_log(path, 300)
    log = read_log(path)
    assert log.complete
    assert log.metadata == META
    assert log.topic("/mocap/quad/pose") == [m for t, m in written if t == "/mocap/quad/pose"]
    assert log.topic("/estimate") == [m for t, m in written if t == "/estimate"]
    (event,) = log.topic("/events")
    assert event["kind"] == "end"
    assert event["message"] == "done"
    assert log.end_t_s == pytest.approx(3.0)
    assert log.topic("/nothing") == []


def test_file_is_standard_mcap_with_json_schemas(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_sample_log(path, 50)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/mocap/quad/pose", "/estimate", "/events"}
        for topic, channel in topics.items():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == schema_for_topic(topic)
            assert json.loads(schema.data) == SCHEMAS[schema.name]
        assert topics["/mocap/quad/pose"].schema_id in summary.schemas
        assert summary.schemas[topics["/mocap/quad/pose"].schema_id].name == "foxglove.PoseInFrame"
        stamps = [m.log_time for _, _, m in reader.iter_messages()]
    assert len(stamps) == 101
    assert stamps == sorted(stamps)


def test_records_are_what_every_reader_expects(tmp_path: Path) -> None:
    # The parts of the format that read_log and Foxglove rely on, whoever's writer made the file.
    path = tmp_path / "a.mcap"
    write_sample_log(path, 50)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == PROFILE
        assert {m.name: m.metadata for m in reader.iter_metadata()} == META
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 101
        assert summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {""}
        seqs: dict[str, list[int]] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert message.publish_time == message.log_time
            seqs.setdefault(channel.topic, []).append(message.sequence)
    assert seqs == {
        "/mocap/quad/pose": list(range(1, 51)),
        "/estimate": list(range(1, 51)),
        "/events": [1],
    }
    # One schema record per schema name, however many channels use it.
    with LogWriter(path, META) as log:
        log.write("/mocap/a/pose", 0.0, pose_message(0.0, 0.0))
        log.write("/mocap/b/pose", 0.0, pose_message(0.0, 0.0))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert [s.name for s in summary.schemas.values()] == ["foxglove.PoseInFrame"]
    assert len(summary.channels) == 2
    raw = read_log(path)
    assert raw.complete and raw.metadata == META
    assert raw.schemas == {
        "/mocap/a/pose": "foxglove.PoseInFrame",
        "/mocap/b/pose": "foxglove.PoseInFrame",
    }


def test_writer_errors_are_log_errors(tmp_path: Path) -> None:
    (tmp_path / "dir.mcap").mkdir()
    with pytest.raises(LogError, match="cannot create log"):
        LogWriter(tmp_path / "dir.mcap", META)
    if Path("/dev/full").exists():  # every write fails with ENOSPC: a full disk
        with pytest.raises(LogError, match="/dev/full"):
            LogWriter("/dev/full", META)


class _FullDisk:
    """Stands in for the SDK writer once the disk is full: every flush and close fails."""

    def __init__(self, writer: object) -> None:
        self.writer = writer

    def flush(self) -> None:
        raise RuntimeError("No space left on device (os error 28)")

    def close(self) -> None:
        raise RuntimeError("No space left on device (os error 28)")


@pytest.mark.parametrize("with_handler", [False, True])
def test_a_full_disk_stops_the_log_once(tmp_path: Path, with_handler: bool) -> None:
    errors: list[LogError] = []
    log = LogWriter(tmp_path / "a.mcap", META, on_error=errors.append if with_handler else None)
    real = log._writer
    log._writer = _FullDisk(real)  # type: ignore[assignment]
    log.write("/estimate", 0.0, {"t_s": 0.0})
    if with_handler:
        log.write("/estimate", 1.0, {"t_s": 1.0})  # the flush fails: handed over, not raised
    else:
        with pytest.raises(LogError, match="logging stopped"):
            log.write("/estimate", 1.0, {"t_s": 1.0})
    for k in range(2, 5):  # dropped: the log stopped
        log.write("/estimate", float(k), {"t_s": float(k)})
    log.close()
    real.close()
    assert [str(e) for e in errors] == (
        [
            f"{tmp_path / 'a.mcap'}: cannot write log (No space left on device (os error 28)): "
            "logging stopped"
        ]
        if with_handler
        else []
    )


def test_a_message_is_logged_as_it_was_when_written(tmp_path: Path) -> None:
    # The writer hands messages to the MCAP library in bursts, but encodes each one at once.
    path = tmp_path / "a.mcap"
    with LogWriter(path, META) as log:
        msg: dict[str, object] = {"t_s": 0.0, "p_world_m": [0.0, 0.0, 0.0]}
        for k in range(3):
            msg["t_s"] = float(k)
            log.write("/estimate", float(k), msg)
    assert [m["t_s"] for m in read_log(path).topic("/estimate")] == [0.0, 1.0, 2.0]


def test_writes_after_close_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    log = LogWriter(path, META)
    log.write("/estimate", 0.0, {"t_s": 0.0})
    log.close()
    log.write("/estimate", 1.0, {"t_s": 1.0})
    log.flush()
    log.close()
    assert read_log(path).topic("/estimate") == [{"t_s": 0.0}]


def test_non_finite_numbers_become_null(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with LogWriter(path, META) as log:
        log.write("/estimate", 0.0, {"t_s": 0.0, "p_world_m": [math.nan, math.inf, 1.0]})
    (msg,) = read_log(path).topic("/estimate")
    assert msg["p_world_m"] == [None, None, 1.0]


def test_unknown_topic_is_refused(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "a.mcap", META) as log, pytest.raises(LogError, match="/nope"):
        log.write("/nope", 0.0, {"t_s": 0.0})


def test_truncated_file_reads_a_prefix(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    written = write_sample_log(full, 2000, chunk_size=4096, flush_interval_s=0.1)
    poses = [m for t, m in written if t == "/mocap/quad/pose"]
    data = full.read_bytes()
    counts = []
    for frac in (0.2, 0.5, 0.8, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        log = read_log(cut)
        assert not log.complete
        assert log.metadata == META
        assert log.metadata_checked and log.damage is None
        got = log.topic("/mocap/quad/pose")
        assert got == poses[: len(got)]
        counts.append(len(got))
    assert 0 < counts[0] < counts[1] < counts[2] < counts[3] < len(poses)


def test_log_writer_flushes_as_it_goes(tmp_path: Path) -> None:
    # What is on disk while the writer is still open (a kill would leave exactly this).
    path = tmp_path / "open.mcap"
    log = LogWriter(path, META, flush_interval_s=0.5)
    try:
        for k in range(400):
            t = k / 100.0
            log.write("/mocap/quad/pose", t, pose_message(t, 0.0))
        got = read_log(path)
        assert not got.complete
        n = len(got.topic("/mocap/quad/pose"))
        # Flushed at least every 0.5 s of log time: all but the last half second is on disk.
        assert 400 - 51 <= n <= 400
        assert got.end_t_s is not None and got.end_t_s >= 3.49
    finally:
        log.close()
    assert read_log(path).complete


def test_a_live_rate_log_has_a_chunk_per_flush_and_small_hand_overs(tmp_path: Path) -> None:
    """The SDK keeps one index entry per chunk until close: at a live flight's rate (~270 kB/s
    here) chunks are finished by the 0.5 s flush, not by filling up; messages still reach the
    SDK in bursts of at most HAND_OVER_BYTES (what a control tick may meet)."""
    path = tmp_path / "rate.mcap"
    pose = pose_message(0.0, 0.0)
    size = len(json.dumps(pose))
    per_tick = 270_000 // (120 * size)  # poses per 120 Hz tick for ~270 kB/s
    log_s, most_waiting = 10.0, 0
    with LogWriter(path, META) as log:
        for k in range(int(log_s * 120)):
            t = k / 120.0
            for _ in range(per_tick):
                log.write("/mocap/quad/pose", t, pose_message(t, 0.0))
            most_waiting = max(most_waiting, log._pending_bytes)
    assert most_waiting < HAND_OVER_BYTES
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    data_bytes = sum(c.chunk_length for c in summary.chunk_indexes)
    assert data_bytes / log_s > 200_000
    # One chunk per 0.5 s flush (and the last one at close): 64 kB chunks would be ~4 per second.
    assert len(summary.chunk_indexes) <= 2 * log_s + 2


# A writer in its own process that logs poses at 100 Hz of log time and then waits to be killed.
# It says "ready" after writing: whatever it wrote is then in the kernel's hands or in its own
# memory, and SIGKILL throws away only the latter.
_CHILD = """
import sys, time
from groundstation.edges.mcap_log import LogWriter, stamp
path, n, chunk_size, flush_interval_s = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
meta = {"run": {"driver": "test", "seed": "7", "log_format_version": sys.argv[5]}}
log = LogWriter(path, meta, chunk_size=chunk_size, flush_interval_s=flush_interval_s)
for k in range(n):
    t = k / 100.0
    log.write("/mocap/quad/pose", t, {"timestamp": stamp(t), "frame_id": "world", "t_s": t, "k": k})
print("ready", flush=True)
time.sleep(60)
"""


def kill_writer_midway(path: Path, n: int, chunk_size: int, flush_interval_s: float) -> None:
    """Run _CHILD, SIGKILL it once it has written ``n`` poses, leave its file at ``path``."""
    args = [str(path), str(n), str(chunk_size), str(flush_interval_s), LOG_FORMAT_VERSION]
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL


@pytest.mark.parametrize(
    ("n", "chunk_size", "flush_interval_s", "at_least"),
    [
        # Flushed every 0.5 s of log time: all but the last half second survives.
        (1234, 64 * 1024, 0.5, 1234 - 50),
        # Never flushed after the metadata, but the writer finishes a chunk whenever it fills
        # (4 kB here, ~45 poses): all but the open chunk survives.
        (1234, 4096, 1e9, 1234 - 60),
        # Killed before the first flush and inside the first chunk: the metadata survives.
        (3, 64 * 1024, 0.5, 0),
    ],
)
def test_writer_killed_with_sigkill_leaves_a_readable_prefix(
    tmp_path: Path, n: int, chunk_size: int, flush_interval_s: float, at_least: int
) -> None:
    path = tmp_path / "killed.mcap"
    kill_writer_midway(path, n, chunk_size, flush_interval_s)
    log = read_log(path)
    assert not log.complete
    assert log.metadata["run"]["driver"] == "test"
    ks = [m["k"] for m in log.topic("/mocap/quad/pose")]
    assert ks == list(range(len(ks)))  # a prefix, in order, nothing garbled
    assert at_least <= len(ks) <= n
    assert log.damage is None  # cut short by the kill, not damaged
    assert log.metadata_checked  # the digest ahead of the metadata was on disk with it


def _cut_sample_log(tmp_path: Path) -> bytes:
    """A sample log with small chunks, cut in half (no data section end, no summary)."""
    full = tmp_path / "full.mcap"
    write_sample_log(full, 400, chunk_size=4096, flush_interval_s=0.1)
    data = full.read_bytes()
    return data[: len(data) // 2]


def _flip(data: bytes, at: int) -> bytes:
    b = bytearray(data)
    b[at] ^= 0x01
    return bytes(b)


def test_altered_metadata_of_a_cut_log_is_damage(tmp_path: Path) -> None:
    cut = _cut_sample_log(tmp_path)
    p = tmp_path / "cut.mcap"
    p.write_bytes(cut)
    log = read_log(p)
    assert not log.complete and log.damage is None and log.metadata_checked
    # One bit of the mission text ("name = 'm'" -> "name = 'l'"): no MCAP CRC covers it here.
    text_at = cut.index(b"name = 'm'") + len("name = '")
    p.write_bytes(_flip(cut, text_at))
    log = read_log(p)
    assert not log.complete and log.damage is not None and not log.metadata_checked
    (problem,) = log.damage.problems
    assert problem.startswith("metadata 'mission' at byte ")
    assert "does not match its digest" in problem
    record_at = int(problem.split("at byte ")[1].split(":")[0])
    assert record_at < text_at < record_at + 100
    assert log.topic("/mocap/quad/pose")  # the messages are still read
    # A damaged digest is damage too, not a log whose metadata may be anything: its data, or its
    # name (which would otherwise make it someone else's attachment).
    digest_at = next(iter(_attachments(cut)))
    data_at = cut.index(b'{"crc32"', digest_at)
    for at in (data_at + 3, digest_at + 40):
        p.write_bytes(_flip(cut, at))
        log = read_log(p)
        assert log.damage is not None and not log.metadata_checked
        (problem,) = log.damage.problems
        assert problem.endswith(f"(attachment at byte {digest_at}): CRC mismatch"), problem


def _attachments(data: bytes) -> dict[int, Attachment]:
    """The attachments of a file's data section by byte offset (read with the mcap library)."""
    stream = io.BytesIO(data)
    records = StreamReader(stream, emit_chunks=True).records
    out = {}
    while True:
        at = stream.tell()
        rec = next(records)
        if isinstance(rec, Chunk):
            return out
        if isinstance(rec, Attachment):
            out[at] = rec


def test_a_closed_log_checks_its_metadata_against_the_digest_too(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    write_sample_log(p, 50)
    data = p.read_bytes()
    (att,) = _attachments(data).values()
    assert att.name == "groundstation.metadata_digest" and att.media_type == "application/json"
    assert set(json.loads(att.data)["crc32"]) == set(META)
    log = read_log(p)
    assert log.complete and log.metadata_checked
    log = read_log(_write(tmp_path / "m.mcap", _flip(data, data.index(b"name = 'm'") + 8)))
    assert not log.complete and log.damage is not None
    assert any("metadata 'mission'" in s and "digest" in s for s in log.damage.problems)


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_a_log_without_a_metadata_digest_reads_with_its_metadata_unchecked(tmp_path: Path) -> None:
    # As groundstation wrote them before the digest (or any MCAP writer): metadata records and
    # chunks. Closed, the data section's CRC checks the metadata; cut short, nothing can.
    full = tmp_path / "old.mcap"
    with open(full, "wb") as f:
        w = Writer(f, chunk_size=2048, compression=CompressionType.NONE, enable_data_crcs=True)
        w.start(profile=PROFILE)
        for name, data in META.items():
            w.add_metadata(name, data)
        schema = w.register_schema(
            "foxglove.PoseInFrame",
            "jsonschema",
            json.dumps(SCHEMAS["foxglove.PoseInFrame"]).encode(),
        )
        channel = w.register_channel("/mocap/quad/pose", "json", schema)
        for k in range(300):
            t_ns = k * 10_000_000
            msg = json.dumps(pose_message(k / 100.0, 0.01 * k)).encode()
            w.add_message(channel, t_ns, msg, t_ns, sequence=k)
        w.finish()
    log = read_log(full)
    assert log.complete and log.metadata == META and log.metadata_checked
    data = full.read_bytes()
    cut = _write(tmp_path / "cut.mcap", data[: len(data) // 2])
    log = read_log(cut)
    assert not log.complete and log.damage is None
    assert log.metadata == META and not log.metadata_checked
    assert 0 < len(log.topic("/mocap/quad/pose")) < 300
    # Altered, it still reads (there is nothing to check it against) and says so.
    log = read_log(_write(cut, _flip(cut.read_bytes(), data.index(b"name = 'm'") + 8)))
    assert log.damage is None and not log.metadata_checked
    assert log.metadata["mission"] != META["mission"]


def test_not_a_log(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"definitely not mcap")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_log(p)
    with pytest.raises(LogError, match="cannot read"):
        read_log(tmp_path / "missing.mcap")


def test_log_without_run_metadata_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    with LogWriter(p, {"other": {"a": "b"}}):
        pass
    with pytest.raises(LogError, match="run"):
        read_log(p)


def test_log_cut_at_the_trial_start_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Killed right after the first trial tick: a reference at mission time 0 but no pose after
    # it, so nothing can be measured. That is a LogError (one line from the CLI), not a crash.
    text = (REPO / "missions" / "fan.toml").read_text(encoding="utf-8")
    meta = {**META, "mission": {"name": "fan", "text": text}}
    path = tmp_path / "cut.mcap"
    with LogWriter(path, meta) as log:
        log.write("/mocap/quad/pose", 0.49, pose_message(0.49, 0.0))
        log.write("/reference", 0.5, {"t_s": 0.5, "mission_t_s": 0.0, "p_world_m": [0, 0, 1]})
    with pytest.raises(LogError, match="nothing to measure"):
        analyze_log(path)
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0]


def test_sim_killed_with_sigkill_leaves_a_readable_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "groundstation",
            "sim",
            "missions/circle.toml",
            "--controller",
            "lqr",
            "--seed",
            "0",
            "--log",
            str(log),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    # The sim runs tens of times faster than real time once started (the 34 s circle takes well
    # under a second of wall time after ~1-2 s of start-up), so wait for what is on disk, not
    # for the clock: metadata first, then ~200 kB of flushed messages (~2 s of flight).
    deadline = time.monotonic() + 60.0
    first_size = None
    try:
        while time.monotonic() < deadline:
            size = log.stat().st_size if log.exists() else 0
            if first_size is None and size > 0:
                first_size = size
            if first_size is not None and size > first_size + 200_000:
                break
            assert proc.poll() is None, "the sim ended before it could be killed"
            time.sleep(0.002)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL

    res = subprocess.run(
        [sys.executable, "-m", "groundstation", "analyze", str(log), "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    (rec,) = json.loads(res.stdout)
    assert rec["complete"] is False
    assert rec["damage"] is None
    assert rec["mission"] == "circle"
    assert rec["controller"] == "lqr"
    start, end = rec["window_s"]
    assert start == pytest.approx(0.0, abs=0.05)
    assert 0.0 < end < 34.1 - 1.0  # ends before the trial's end (duration 34.1 s)
    assert rec["samples"] > 10
    assert rec["rmse_m"] is not None and math.isfinite(rec["rmse_m"])
    # The text report says it is truncated.
    assert main(["analyze", str(log)]) == 0
    assert "truncated" in capsys.readouterr().out
