"""The e2e bench's per-tick trace: deadline accounting, what a missed tick is set beside, the stall
probe, the stall trace of a traced ``fly`` and the frozen heap (no flight: synthetic logs)."""

from __future__ import annotations

import gc
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from groundstation.bench.e2e_flight import _deadline_figures
from groundstation.bench.e2e_trace import TraceSession, build_trace
from groundstation.bench.traced_fly import StallTrace
from groundstation.edges.realtime import freeze_heap

RATE_HZ = 120.0
P = 1.0 / RATE_HZ
W = 0.5 * P  # the mocap window at 120 Hz ticks and 120 Hz mocap


def diag(deadline: float, start: float, sent: float, seq: int) -> dict[str, Any]:
    return {
        "t_s": start,
        "deadline_t_s": deadline,
        "sent_t_s": sent,
        "tick_trigger": "mocap",
        "pose_seq": seq,
        "pose_arrival_t_s": start - 1e-4,
        "pose_handled_t_s": start - 5e-5,
    }


def regular(n: int, t0: float = 10.0) -> list[dict[str, Any]]:
    return [diag(t0 + k * P, t0 + k * P, t0 + k * P + 0.0015, k) for k in range(n)]


def test_deadlines_met_inside_their_windows_are_not_missed_though_the_gap_is_long() -> None:
    d = regular(10)
    # Tick 4 early in its window, tick 5 at the end of its own (the clock's fallback): their
    # starts are 2P - epsilon apart, which the gap count takes for a missed tick.
    d[4] = diag(10.0 + 4 * P, 10.0 + 4 * P - 0.9 * W, 10.0 + 4 * P - 0.9 * W + 0.0015, 4)
    d[5] = diag(10.0 + 5 * P, 10.0 + 5 * P + W, 10.0 + 5 * P + W + 0.0015, 5)
    gap = d[5]["t_s"] - d[4]["t_s"]
    assert round(gap / P) - 1 == 1
    figures = _deadline_figures(d, P)
    assert figures["deadlines_missed_in_trial"] == 0
    assert figures["sent_after_deadline_max_ms"] == pytest.approx(1e3 * (W + 0.0015))


def test_a_late_send_and_a_skipped_deadline_are_each_counted() -> None:
    d = regular(10)
    d[3] = diag(10.0 + 3 * P, 10.0 + 3 * P, 10.0 + 3 * P + 1.2 * P, 3)  # sent after the next
    del d[6:8]  # the grid skipped two deadlines
    figures = _deadline_figures(d, P)
    assert figures["deadlines_sent_late"] == 1
    assert figures["deadlines_skipped"] == 2
    assert figures["deadlines_missed_in_trial"] == 3


class FakeLog:
    def __init__(self, topics: dict[str, list[dict[str, Any]]]) -> None:
        self.topics = topics

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.topics.get(name, [])


def trace_of(
    diags: list[dict[str, Any]], session: TraceSession, *, source_gap: bool = False
) -> dict[str, Any]:
    """The trace of ``diags``; the mock published every period (with ``source_gap``, the poses
    of the ticks in ``diags`` only)."""
    poses = [
        {"t_s": d["t_s"], "arrival_t_s": d["pose_arrival_t_s"], "handled_t_s": d["t_s"]}
        for d in diags
    ]
    published = {k: 10.0 + k * P - 5e-4 for k in range(40)}
    if source_gap:
        published = {int(d["pose_seq"]): d["t_s"] - 5e-4 for d in diags}
    log = FakeLog({"/control/diagnostics": diags, "/mocap/quad/pose": poses})
    return build_trace(
        rate_hz=RATE_HZ,
        log=log,  # type: ignore[arg-type]
        body="quad",
        published=published,
        t_start=diags[0]["t_s"],
        t_end=diags[-1]["t_s"],
        session=session,
    )


def stalled_flight() -> tuple[list[dict[str, Any]], float]:
    """Ticks on a 120 Hz grid with a 30 ms stop after tick 20 (3 deadlines skipped)."""
    d = regular(40)
    del d[21:24]
    return d, d[20]["t_s"]


def test_a_stop_lined_up_with_a_garbage_collection_of_fly(tmp_path: Path) -> None:
    d, t_stop = stalled_flight()
    fly_trace = tmp_path / "fly.json"
    fly_trace.write_text(json.dumps({"gc": [[t_stop + 0.002, 0.025, 2, 10]], "log": []}))
    t = trace_of(d, TraceSession(tmp_path, fly_trace))
    assert [m["missed"] for m in t["misses"]] == [3]
    assert t["miss_causes"]["fly_gc"] == 3
    assert t["deadline_miss_causes"]["fly_gc"] == 3
    assert len(t["ticks"]) == len(d) and t["ticks"][21][-1] == 3


def test_the_longest_stall_is_the_cause_and_nothing_found_is_the_loop(tmp_path: Path) -> None:
    d, t_stop = stalled_flight()
    fly_trace = tmp_path / "fly.json"
    fly_trace.write_text(json.dumps({"gc": [[t_stop + 0.002, 0.025, 2, 10]], "log": []}))

    def probe_late(late_s: float) -> TraceSession:
        session = TraceSession(tmp_path, fly_trace)
        session.probe_results = [
            {
                "cpu": 0,
                "priority": 11,
                "wakeups": 1,
                "threshold_s": 0.002,
                "late": [[t_stop, late_s, 2]],
            }
        ]
        return session

    assert trace_of(d, probe_late(0.03))["misses"][0]["cause"] == "machine"
    short = trace_of(d, probe_late(0.003))["misses"][0]
    assert short["cause"] == "fly_gc" and "machine" in short
    nothing = TraceSession(tmp_path, tmp_path / "none.json")
    assert trace_of(d, nothing)["misses"][0]["cause"] == "loop"
    # The mock published nothing in the gap either: the pose was late at the source.
    late_source = trace_of(d, nothing, source_gap=True)
    assert late_source["misses"][0]["cause"] == "source"
    assert late_source["pose_published_gaps_over_1_5_periods"] == 1


def test_another_realtime_process_is_named_and_ours_are_not(tmp_path: Path) -> None:
    d, t_stop = stalled_flight()
    session = TraceSession(tmp_path, tmp_path / "none.json", own_pids={111})
    session.rt_seen = [[t_stop, 111, 10, "ours"], [t_stop + 0.01, 222, 10, "theirs"]]
    t = trace_of(d, session)
    assert t["misses"][0]["cause"] == "foreign_rt"
    assert t["misses"][0]["foreign_rt"] == [222]
    assert t["foreign_rt_processes"] == [(222, "theirs")]


def test_the_stall_trace_records_collections_and_timed_calls() -> None:
    trace = StallTrace()
    gc.callbacks.append(trace.on_gc)
    try:
        gc.collect()
    finally:
        gc.callbacks.remove(trace.on_gc)
    assert trace.gc and trace.gc[-1][2] == 2 and trace.gc[-1][1] >= 0.0
    slow = trace.timed("flush", lambda: time.sleep(0.01))
    slow()
    assert trace.log[0][2] == "flush" and trace.log[0][1] >= 0.009


def test_freeze_heap_puts_the_objects_alive_out_of_the_collectors_reach() -> None:
    try:
        freeze_heap()
        assert gc.get_freeze_count() > 1000
    finally:
        gc.unfreeze()
    assert gc.get_freeze_count() == 0


def test_the_stall_probe_counts_its_wakeups_and_stops_on_sigterm(tmp_path: Path) -> None:
    out = tmp_path / "probe.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation.bench.stall_probe", "--cpu", "0", "--out", str(out)]
    )
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10.0) == 0
    result = json.loads(out.read_text())
    assert result["cpu"] == 0 and result["period_s"] == pytest.approx(1e-3)
    assert result["wakeups"] > 100
    assert all(late > result["threshold_s"] for _, late, _ in result["late"])
