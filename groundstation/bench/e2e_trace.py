"""The per-tick trace of a bench flight (``e2e --trace FILE``) and what each missed tick lines up
with.

While a traced flight flies (:func:`tracing`): ``fly`` runs under
:mod:`groundstation.bench.traced_fly` (its garbage collections and log flushes), this process
(the mock) records its own garbage collections, and one :mod:`groundstation.bench.stall_probe`
per CPU, at a SCHED_FIFO priority above the flight's, records the stalls of the machine itself.

After it (:func:`build_trace`), one row per trial tick, all on CLOCK_MONOTONIC: the deadline, what
started the tick, its start and send times, the newest pose's sequence number, when the mock
published it, when it reached ``fly``'s zenoh thread and when ``fly``'s loop handled it. Each
gap between two ticks that skipped a deadline is set beside what happened in it:

* ``machine``: a stall probe woke late in the gap (the kernel or the hypervisor did not run a CPU
  above every thread of ours: nothing of ours can cause or avoid it);
* ``foreign_rt``: another user process under SCHED_FIFO/RR (another flight, a test) was running
  within half a second of the gap: at our priority it takes a CPU from ours until it blocks;
* ``fly_gc`` / ``fly_log``: a garbage collection / log flush of ``fly`` longer than a quarter
  period in the gap;
* ``mock_gc`` / ``source``: the mock published no pose for more than 1.5 periods (its own garbage
  collection, or its loop late): the pose the tick waited for was late at the source;
* ``loop``: none of these (``fly``'s loop late for another reason).

A gap can have several; ``cause`` is the one of the longest stall seen (a probe's lateness, a
collection's or a flush's duration); without one, ``source`` (a stalled machine stalls the mock
too, so a gap in its poses is the source's own only when nothing else stopped), then
``foreign_rt`` (its evidence is presence, not a stall), then ``loop``. ``deadline_misses`` does the same
for each deadline whose setpoint left after the next deadline or that the grid skipped (the
bench's ``deadlines_missed_in_trial``), over the time from the previous tick to its send.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.traced_fly import StallTrace
from groundstation.edges.mcap_log import LogData
from groundstation.edges.realtime import DEFAULT_PRIORITY

CAUSES = ("machine", "foreign_rt", "fly_gc", "fly_log", "mock_gc", "source", "loop")
"""Causes of a missed tick (see the module doc for how :func:`build_trace` picks one)."""

RT_WATCH_PERIOD_MS = 500.0
"""How often the RT processes of the machine are listed, ms."""

PROBE_THRESHOLD_MS = 2.0
"""A stall probe's wake-up later than this is recorded, ms."""

TICK_COLUMNS = (
    "deadline_s",
    "trigger",
    "start_s",
    "sent_s",
    "pose_seq",
    "pose_published_s",
    "pose_arrival_s",
    "pose_handled_s",
    "missed_before",
)
"""The columns of the trace's ``ticks`` rows (``missed_before``: deadlines skipped between the
previous tick and this one, as the bench counts them)."""


@dataclass
class TraceSession:
    """What records during one traced flight."""

    work: Path
    fly_trace_path: Path
    mock_trace: StallTrace = field(default_factory=StallTrace)
    probes: list[tuple[int, Path, subprocess.Popen[bytes]]] = field(default_factory=list)
    probe_results: list[dict[str, Any]] = field(default_factory=list)
    own_pids: set[int] = field(default_factory=set)
    """This process, ``fly`` and the probes (not foreign RT processes)."""
    rt_seen: list[list[Any]] = field(default_factory=list)
    """[t_s, pid, priority, command] of the RT processes listed during the flight."""


@contextlib.contextmanager
def tracing(
    work: Path, name: str, realtime: bool, priority: int = DEFAULT_PRIORITY
) -> Iterator[TraceSession]:
    """Record for the body of the ``with`` (probes started, this process's collections traced);
    the probes are always stopped on the way out."""
    session = TraceSession(work, work / f"{name}.fly_trace.json", own_pids={os.getpid()})
    rt_out = work / f"{name}.rt.json"
    watch: subprocess.Popen[bytes] | None = None
    probe_priority = priority + 1 if realtime else 0
    import gc

    try:
        for cpu in sorted(os.sched_getaffinity(0)):
            out = work / f"{name}.probe{cpu}.json"
            argv = [sys.executable, "-m", "groundstation.bench.stall_probe", "--cpu", str(cpu)]
            argv += ["--priority", str(probe_priority)]
            argv += ["--threshold-ms", str(PROBE_THRESHOLD_MS)]
            argv += ["--out", str(out)]
            session.probes.append((cpu, out, subprocess.Popen(argv)))
        rt_argv = [sys.executable, "-m", "groundstation.bench.stall_probe", "--watch-rt"]
        rt_argv += ["--period-ms", str(RT_WATCH_PERIOD_MS), "--out", str(rt_out)]
        watch = subprocess.Popen(rt_argv)
        session.own_pids |= {p.pid for _, _, p in session.probes} | {watch.pid}
        gc.callbacks.append(session.mock_trace.on_gc)
        yield session
    finally:
        with contextlib.suppress(ValueError):
            gc.callbacks.remove(session.mock_trace.on_gc)
        procs = [(out, proc) for _, out, proc in session.probes]
        procs += [] if watch is None else [(rt_out, watch)]
        for _, proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for out, proc in procs:
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            with contextlib.suppress(OSError, ValueError):
                result = json.loads(out.read_text())
                if "rt_processes" in result:
                    session.rt_seen = result["rt_processes"]
                else:
                    session.probe_results.append(result)


def _overlaps(spans: Sequence[Sequence[Any]], t0: float, t1: float, min_s: float) -> list[Any]:
    """The spans ``[start, duration, ...]`` at least ``min_s`` long that overlap [t0, t1]."""
    return [s for s in spans if s[1] >= min_s and s[0] <= t1 and s[0] + s[1] >= t0]


def build_trace(
    *,
    rate_hz: float,
    log: LogData,
    body: str,
    published: dict[int, float],
    t_start: float,
    t_end: float,
    session: TraceSession,
) -> dict[str, Any]:
    """The trace (JSON-able): per-tick rows, the pose stream's gaps, stalls, and each missed
    tick's gap beside what happened in it (see the module doc). ``published``: pose seq -> the
    mock's publish time; ``t_start``..``t_end``: the trial; all CLOCK_MONOTONIC s, as the log."""
    period = 1.0 / rate_hz
    diags = [d for d in log.topic("/control/diagnostics") if t_start <= d["t_s"] <= t_end]
    rows: list[list[Any]] = []
    prev_t: float | None = None
    for d in diags:
        seq = d.get("pose_seq")
        missed = 0 if prev_t is None else max(round((d["t_s"] - prev_t) / period) - 1, 0)
        rows.append(
            [
                d.get("deadline_t_s"),
                d.get("tick_trigger"),
                d["t_s"],
                d.get("sent_t_s"),
                seq,
                published.get(int(seq)) if seq is not None else None,
                d.get("pose_arrival_t_s"),
                d.get("pose_handled_t_s"),
                missed,
            ]
        )
        prev_t = d["t_s"]
    poses = [p for p in log.topic(f"/mocap/{body}/pose") if t_start - 1.0 <= p["t_s"] <= t_end]
    arrivals = sorted(p["arrival_t_s"] for p in poses)
    handled = sorted(p["handled_t_s"] for p in poses)
    pub = sorted(t for t in published.values() if t_start - 1.0 <= t <= t_end)
    fly_trace: dict[str, Any] = {"gc": [], "log": []}
    with contextlib.suppress(OSError, ValueError):
        fly_trace = json.loads(session.fly_trace_path.read_text())
    probe_stalls = [
        [t, late, r["cpu"], steal] for r in session.probe_results for t, late, steal in r["late"]
    ]
    foreign = [r for r in session.rt_seen if r[1] not in session.own_pids]
    half = 0.5e-3 * RT_WATCH_PERIOD_MS

    def attribute(t0: float, t1: float) -> dict[str, Any]:
        found = {
            # A probe's late wake-up spans [its grid time, + lateness]: the stall, as long.
            "machine": [s for s in probe_stalls if s[0] <= t1 and s[0] + s[1] >= t0],
            "foreign_rt": sorted({r[1] for r in foreign if t0 - 2 * half <= r[0] <= t1 + 2 * half}),
            "fly_gc": _overlaps(fly_trace["gc"], t0, t1, 0.25 * period),
            "fly_log": _overlaps(fly_trace["log"], t0, t1, 0.25 * period),
            "mock_gc": _overlaps(session.mock_trace.gc, t0 - period, t1, 0.25 * period),
            "source": _gaps(pub, t0 - period, t1, 1.5 * period),
        }
        stall_s = {
            "machine": [x[1] for x in found["machine"]],
            "fly_gc": [x[1] for x in found["fly_gc"]],
            "fly_log": [x[1] for x in found["fly_log"]],
            "mock_gc": [x[1] for x in found["mock_gc"]],
        }
        longest = {k: max(v) for k, v in stall_s.items() if v}
        later = [c for c in ("source", "foreign_rt") if found[c]]
        cause = max(longest, key=lambda k: longest[k]) if longest else (later or ["loop"])[0]
        return {
            "cause": cause,
            "pose_published_gap_max_s": _max_gap(pub, t0, t1),
            "pose_arrival_gap_max_s": _max_gap(arrivals, t0, t1),
            "pose_handled_gap_max_s": _max_gap(handled, t0, t1),
            **{k: v for k, v in found.items() if v},
        }

    misses = []
    deadline_misses = []
    for i, row in enumerate(rows):
        if i == 0:
            continue
        t0 = rows[i - 1][2]
        if row[-1]:
            misses.append(
                {"previous_tick_s": t0, "tick_s": row[2], "gap_s": row[2] - t0, "missed": row[-1]}
                | attribute(t0, row[2])
            )
        deadline, sent, prev_deadline = row[0], row[3], rows[i - 1][0]
        if deadline is None or sent is None or prev_deadline is None:
            continue
        skipped = max(round((deadline - prev_deadline) / period) - 1, 0)
        late = sent - deadline > period
        if skipped or late:
            deadline_misses.append(
                {
                    "deadline_s": deadline,
                    "sent_after_deadline_s": sent - deadline,
                    "skipped_before": skipped,
                    "late": late,
                    "missed": skipped + int(late),
                }
                | attribute(t0, sent)
            )
    in_trial = [t for t in pub if t_start <= t <= t_end]
    return {
        "rate_hz": rate_hz,
        "clock": "CLOCK_MONOTONIC, s",
        "tick_columns": list(TICK_COLUMNS),
        "ticks": rows,
        "misses": misses,
        "miss_causes": {c: sum(m["missed"] for m in misses if m["cause"] == c) for c in CAUSES},
        "deadline_misses": deadline_misses,
        "deadline_miss_causes": {
            c: sum(m["missed"] for m in deadline_misses if m["cause"] == c) for c in CAUSES
        },
        "pose_published_gaps_over_1_5_periods": len(_gaps(in_trial, t_start, t_end, 1.5 * period)),
        "fly_gc": _gc_summary(fly_trace["gc"], t_start, t_end),
        "fly_heap": {
            k: fly_trace.get(k)
            for k in ("tracked_objects", "frozen_objects", "full_collection_at_exit_s")
        },
        "mock_gc": _gc_summary(session.mock_trace.gc, t_start, t_end),
        "fly_log_max_s": max(
            (s[1] for s in fly_trace["log"] if t_start <= s[0] <= t_end), default=None
        ),
        "machine_stalls": [s for s in probe_stalls if t_start <= s[0] <= t_end],
        "foreign_rt_processes": sorted(
            {(r[1], r[3]) for r in foreign if t_start - 1.0 <= r[0] <= t_end + 1.0}
        ),
        "probes": [
            {k: r[k] for k in ("cpu", "priority", "wakeups", "threshold_s")}
            for r in session.probe_results
        ],
    }


def _gaps(ts: Sequence[float], t0: float, t1: float, min_s: float) -> list[list[float]]:
    """[start, length] of the gaps of at least ``min_s`` between sorted times ``ts`` that
    overlap [t0, t1]."""
    a = np.asarray(ts)
    if a.size < 2:
        return []
    d = np.diff(a)
    idx = np.nonzero((d >= min_s) & (a[1:] >= t0) & (a[:-1] <= t1))[0]
    return [[float(a[k]), float(d[k])] for k in idx]


def _max_gap(ts: Sequence[float], t0: float, t1: float) -> float | None:
    """The longest interval between consecutive times of ``ts`` that overlaps [t0, t1]."""
    g = _gaps(ts, t0, t1, 0.0)
    return max((x[1] for x in g), default=None)


def _gc_summary(spans: Sequence[Sequence[float]], t0: float, t1: float) -> dict[str, Any]:
    inside = [s for s in spans if t0 <= s[0] <= t1]
    per_gen = {
        str(g): {
            "count": sum(1 for s in inside if s[2] == g),
            "max_ms": 1e3 * max((s[1] for s in inside if s[2] == g), default=0.0),
        }
        for g in (0, 1, 2)
    }
    return {"collections": len(inside), "per_generation": per_gen}


def write_trace(path: Path, traces: Sequence[dict[str, Any]]) -> None:
    """The traces of a bench's flights to ``path`` (JSON; ``written``: when, UNIX time s, the
    traces' own times being CLOCK_MONOTONIC)."""
    path.write_text(json.dumps({"written": time.time(), "flights": list(traces)}))
