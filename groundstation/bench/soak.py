"""Load and soak benches of the live stack against the mock (``groundstation bench --only soak``).

Both fly a circle with the real ``groundstation fly`` (a subprocess, dashboard served, no
browser) against the mock vehicle in this process, with the set-up of
:mod:`groundstation.bench.e2e_flight` (:func:`~groundstation.bench.e2e_flight.mock_and_fly`), and
sample ``fly`` from outside (``/proc``) every few seconds:

* **load** (:func:`bench_load`): mocap at 1 kHz while CPU hogs (``python -c "while True:
  pass"`` at normal priority, as many as the host has cores by default two) run for the whole
  flight. Figures: missed control ticks (``fly``'s own count, and gaps in the log's trial; count
  and fraction of the deadlines; target < 0.1 %), step latency (newest pose's arrival in ``fly``
  -> setpoint sent, ``fly``'s figure), end to end pose publish (the mock's zenoh ``put``) ->
  setpoint sent (``fly``'s log) and -> setpoint arrival at the mock, p50/p99 over the trial.
* **soak** (:func:`bench_soak`): a long flight (default 30 min) at the lab's 120 Hz mocap.
  Figures: resident memory of ``fly``, of its dashboard process and of this process (the mock),
  as the least-squares slope over the second half of the trial (MB per 10 min); threads and
  file descriptors of ``fly``; the kernel's queues of ``fly``'s sockets (MAVLink UDP, zenoh TCP:
  a receive queue that grows is a process that does not keep up), maximum and last; step
  latency p50/p99 (``fly``'s) and pose publish -> setpoint arrival at the mock p50/p99 over the
  whole flight, kept in fixed memory (the last 4096 publish times, a quantile sketch) so that
  the bench's own recording does not grow the mock's memory.

Both report the 1-min load average sampled with every ``/proc`` sample (mean and maximum): on a
shared host the other processes' load is part of what the figures measure.

What the service does not expose from outside: the dashboard's snapshot queue is a bounded
``multiprocessing`` queue (8 entries, a full queue drops the snapshot and counts it in the
process), and the log writer's pending buffer is handed over at each chunk or flush interval;
neither can grow without bound, and neither is readable from another process, so the bench
reads the queues the kernel keeps for ``fly``'s sockets instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import socket
import tempfile
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.e2e_flight import (
    Progress,
    RunSpec,
    _analyze,
    _Recorder,
    bench_fly_command,
    bench_mission_text,
    fly_result,
    mock_and_fly,
)
from groundstation.bench.figures import ms_or_none, percentile_or_none
from groundstation.bench.proc_watch import (
    ProcSample,
    cpu_hogs,
    cpu_seconds,
    least_squares_slope,
    rss_slope_mb_per_10min,
    sample,
)
from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.edges.mavlink.px4_vehicle_side import AttitudeTargetIn
from groundstation.edges.mcap_log import read_log
from groundstation.edges.ports import free_port
from groundstation.edges.realtime import realtime_permitted
from groundstation.errors import BenchError, UsageError
from groundstation.live.stats import QuantileSketch
from groundstation.mock.service import MockHooks, MockMocapConfig

MISSED_TICKS_TARGET = 1e-3
"""Load bench target: missed control ticks below 0.1 % of the deadlines."""

_LAP_S = 2.0 * math.pi * 1.0 / 0.5
"""One lap of the bench circle (radius 1 m at 0.5 m/s), s."""
_CIRCLE_OVERHEAD_S = 1.0 + 2.0 * 3.0
"""start_s + 2 ramp_s of the bench circle, s."""


def circle_mission_text(name: str, rate_hz: float, trial_s: float) -> str:
    """A circle (radius 1 m at 1 m, 0.5 m/s) of about ``trial_s`` s, no simulated disturbance."""
    laps = max(0.05, (trial_s - _CIRCLE_OVERHEAD_S) / _LAP_S)
    return bench_mission_text(
        name,
        "circle",
        rate_hz,
        f"""[circle]
center_m = [0.0, 0.0]
radius_m = 1.0
height_m = 1.0
speed_mps = 0.5
laps = {laps:.6f}
ramp_s = 3.0
start_s = 1.0
""",
    )


def set_mocap_rate(mocap_toml: Path, rate_hz: float) -> None:
    """Calibrate the gate of a copied mocap.toml for a ``rate_hz`` stream (expected rate, and
    80 % of it as the minimum), as a lab with that mocap would."""
    text = mocap_toml.read_text()
    for key, value in (("expected_rate_hz", rate_hz), ("min_rate_hz", 0.8 * rate_hz)):
        text, n = re.subn(rf"^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", text, flags=re.M)
        if n != 1:
            raise BenchError(f"{mocap_toml}: no single [gate] {key} to set")
    mocap_toml.write_text(text)


# ---- one flight -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SoakFlight:
    """One flight of this bench."""

    name: str
    trial_s: float
    """Length of the circle trial, s."""
    rate_hz: float
    """Control rate, Hz."""
    mocap_rate_hz: float
    """The mock's pose rate, Hz (the copied mocap.toml's gate is set to it)."""
    hogs: int
    """CPU hogs run during the whole flight."""
    record_latency: bool
    """Keep every pose's publish time and every setpoint's arrival (memory grows with the
    flight: the load bench only)."""
    sample_every_s: float
    """Period of the /proc samples, s."""


class _BoundedLatency:
    """Pose publish -> setpoint arrival at the mock, in fixed memory (the soak's hooks): the
    last ``keep`` publish times by pose sequence, and a quantile sketch of the latencies."""

    def __init__(self, keep: int = 4096) -> None:
        self._published: OrderedDict[int, float] = OrderedDict()
        self._keep = keep
        self.latency_s = QuantileSketch()
        self.unmatched = 0
        """Setpoints whose pose was not among the last ``keep`` published (or had no tag)."""

    def on_mocap(self, seq: int, t_pub: float, _t_source: float) -> None:
        self._published[seq] = t_pub
        if len(self._published) > self._keep:
            self._published.popitem(last=False)

    def on_target(self, t_arrival: float, msg: AttitudeTargetIn) -> None:
        t_pub = self._published.get(round(msg.t_boot_s * 1e3))
        if t_pub is None:
            self.unmatched += 1
        else:
            self.latency_s.add(t_arrival - t_pub)


async def _fly(
    spec: SoakFlight,
    *,
    cal_dir: Path,
    work: Path,
    controller: str,
    realtime: bool,
    progress: Progress | None,
) -> dict[str, Any]:
    gs_port = free_port()
    rec = _Recorder() if spec.record_latency else _BoundedLatency()
    cmd, log_path = bench_fly_command(
        work,
        spec.name,
        circle_mission_text(spec.name, spec.rate_hz, spec.trial_s),
        cal_dir=cal_dir,
        gs_port=gs_port,
        controller=controller,
        realtime=realtime,
        extra=["--dashboard-port", str(free_port(socket.SOCK_STREAM))],
    )
    timeout_s = spec.trial_s + 180.0
    samples: list[ProcSample] = []
    load_1min: list[float] = []
    with cpu_hogs(spec.hogs) as hogs:
        t_hogs = time.monotonic()
        async with mock_and_fly(
            cmd,
            cal_dir=cal_dir,
            gs_port=gs_port,
            hooks=MockHooks(on_mocap_published=rec.on_mocap, on_attitude_target=rec.on_target),
            realtime=realtime,
            mocap=MockMocapConfig(rate_hz=spec.mocap_rate_hz),
        ) as flight:
            proc = flight.proc
            talk = asyncio.ensure_future(proc.communicate())
            try:
                t_end = time.monotonic() + timeout_s
                next_progress = time.monotonic() + 60.0
                while not talk.done():
                    if time.monotonic() > t_end:
                        raise BenchError(
                            f"bench flight {spec.name}: fly did not finish in {timeout_s:.0f} s"
                        )
                    s = sample(proc.pid, log_path)
                    if s is not None:
                        samples.append(s)
                        load_1min.append(os.getloadavg()[0])
                        if progress is not None and s.t_s >= next_progress:
                            next_progress = s.t_s + 60.0
                            progress(_progress_line(spec, samples))
                    await asyncio.wait({talk}, timeout=spec.sample_every_s)
                out, err = talk.result()
            finally:
                if proc.returncode is None:
                    proc.kill()
                    with contextlib.suppress(Exception):
                        await talk
        hog_cpu = [cpu_seconds(h.pid) for h in hogs]
        hog_wall = time.monotonic() - t_hogs
    return {
        "spec": asdict(spec),
        "exit_code": proc.returncode,
        "summary": fly_result(spec.name, proc, out, err),
        "samples": samples,
        "load_1min": load_1min,
        "rec": rec,
        "log_path": log_path,
        "mock_mocap_timing": flight.mocap_timing,
        "hog_cpu_fraction": [None if c is None else c / hog_wall for c in hog_cpu],
    }


@contextlib.contextmanager
def _flown(
    spec: SoakFlight,
    *,
    calibration: str | Path | None,
    controller: str,
    realtime: bool | None,
    progress: Progress | None,
) -> Iterator[dict[str, Any]]:
    """Fly ``spec`` in a temporary directory (a calibration copy with the gate set to the mocap
    rate); the run (:func:`_fly`, plus ``realtime`` and ``t0``) while its files still exist."""
    use_rt = realtime_permitted() if realtime is None else realtime
    if progress is not None:
        progress(
            f"bench {spec.name}: {spec.trial_s:g} s circle, mocap {spec.mocap_rate_hz:g} Hz, "
            f"control {spec.rate_hz:g} Hz, {spec.hogs} CPU hogs, sample every "
            f"{spec.sample_every_s:g} s, {'SCHED_FIFO' if use_rt else 'normal priority'}"
        )
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"gs-{spec.name}-") as tmp:
        work = Path(tmp)
        src = Path(calibration) if calibration is not None else Path("calibration")
        cal_dir = make_calibration_dir(
            work / "calibration", zenoh_port=free_port(socket.SOCK_STREAM), source=src
        )
        set_mocap_rate(cal_dir / "mocap.toml", spec.mocap_rate_hz)
        run = asyncio.run(
            _fly(
                spec,
                cal_dir=cal_dir,
                work=work,
                controller=controller,
                realtime=use_rt,
                progress=progress,
            )
        )
        run["realtime"] = use_rt
        run["t0"] = t0
        yield run


def _common(run: dict[str, Any], controller: str, faults: list[str]) -> dict[str, Any]:
    """The figures both benches report first."""
    spec = run["spec"]
    loads = run["load_1min"]
    return {
        "controller": controller,
        "realtime": run["realtime"],
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "load_1min_during_run": (
            {"mean": float(np.mean(loads)), "max": float(np.max(loads))} if loads else None
        ),
        "trial_s": spec["trial_s"],
        "rate_hz": spec["rate_hz"],
        "mocap_rate_hz": spec["mocap_rate_hz"],
        "wall_time_s": time.monotonic() - run["t0"],
        "exit_code": run["exit_code"],
        "failsafe_events": faults,
    }


def _progress_line(spec: SoakFlight, samples: Sequence[ProcSample]) -> str:
    s = samples[-1]
    return (
        f"bench {spec.name}: {s.t_s - samples[0].t_s:.0f} s since fly started (trial "
        f"{spec.trial_s:.0f} s), fly RSS "
        f"{s.fly_rss_kb / 1024:.1f} MiB, dashboard {s.dashboard_rss_kb / 1024:.1f} MiB, mock "
        f"{s.mock_rss_kb / 1024:.1f} MiB, fly socket queues rx/tx {s.fly_socket_rx_bytes}/"
        f"{s.fly_socket_tx_bytes} B, log {s.log_bytes / 1e6:.1f} MB"
    )


def _trial_window(log_path: Path) -> tuple[float, float, list[str]]:
    events = read_log(log_path).topic("/events")
    starts = [e["t_s"] for e in events if e["kind"] == "trial_start"]
    ends = [e["t_s"] for e in events if e["kind"] == "trial_end"]
    if not starts:
        raise BenchError(f"{log_path}: the bench flight never started its trial")
    faults = [
        e["message"] for e in events if e["kind"] == "fsm" and e["message"].startswith("fault")
    ]
    return starts[0], (ends[0] if ends else math.inf), faults


# ---- the two benches ------------------------------------------------------------------------


def bench_load(
    *,
    duration_s: float = 60.0,
    hogs: int = 2,
    mocap_rate_hz: float = 1000.0,
    rate_hz: float = 30.0,
    calibration: str | Path | None = None,
    controller: str = "tube-mpc",
    realtime: bool | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly a ``duration_s`` circle with mocap at ``mocap_rate_hz`` and ``hogs`` CPU hogs; the
    missed-tick count and fraction, step and end-to-end latency p50/p99 (JSON-able)."""
    if duration_s < 10.0 or hogs < 0:
        raise UsageError(f"load: duration {duration_s} s, {hogs} hogs: need >= 10 s and >= 0 hogs")
    spec = SoakFlight("bench_load", duration_s, rate_hz, mocap_rate_hz, hogs, True, 2.0)
    with _flown(
        spec, calibration=calibration, controller=controller, realtime=realtime, progress=progress
    ) as run:
        log_path: Path = run["log_path"]
        summary = run["summary"]
        a = _analyze(RunSpec(rate_hz, "mocap", 0), log_path, run["rec"], summary)
        t_start, t_end, faults = _trial_window(log_path)
        rec: _Recorder = run["rec"]
        to_sent = [
            d["sent_t_s"] - rec.published[int(d["pose_seq"])]
            for d in read_log(log_path).topic("/control/diagnostics")
            if t_start <= d["t_s"] <= t_end
            and d.get("pose_seq") is not None
            and int(d["pose_seq"]) in rec.published
        ]
    missed = a["missed_ticks_in_trial"]
    deadlines = a["trial_ticks"] + missed
    fly_missed = summary.get("missed_ticks", 0)
    fly_deadlines = summary.get("ticks", 0) + fly_missed
    fraction = missed / deadlines if deadlines else None
    return {
        **_common(run, controller, faults),
        "mock_mocap_period_jitter_p99_ms": run["mock_mocap_timing"]["jitter_p99_ms"],
        "hogs": hogs,
        "hog_cpu_fraction": run["hog_cpu_fraction"],
        "trial_ticks": a["trial_ticks"],
        "missed_ticks_in_trial": missed,
        "missed_fraction_in_trial": fraction,
        "missed_ticks_whole_run": fly_missed,
        "missed_fraction_whole_run": fly_missed / fly_deadlines if fly_deadlines else None,
        "missed_target_fraction": MISSED_TICKS_TARGET,
        "missed_target_met": fraction is not None and fraction < MISSED_TICKS_TARGET,
        "step_latency_p50_ms": ms_or_none(summary.get("step_latency_p50_s")),
        "step_latency_p99_ms": ms_or_none(summary.get("step_latency_p99_s")),
        "e2e_publish_to_sent_samples": len(to_sent),
        "e2e_publish_to_sent_p50_ms": ms_or_none(percentile_or_none(to_sent, 50)),
        "e2e_publish_to_sent_p99_ms": ms_or_none(percentile_or_none(to_sent, 99)),
        "e2e_publish_to_mock_samples": a["paired_setpoints"],
        "e2e_publish_to_mock_p50_ms": a["latency_p50_ms"],
        "e2e_publish_to_mock_p99_ms": a["latency_p99_ms"],
        "period_jitter_p50_ms": a["period_jitter_p50_ms"],
        "period_jitter_p99_ms": a["period_jitter_p99_ms"],
        "pose_triggered_fraction": a["pose_triggered_fraction"],
        "stages_p99_ms": a["stages_p99_ms"],
        "fly_summary": summary,
    }


def bench_soak(
    *,
    duration_s: float = 1800.0,
    mocap_rate_hz: float = 120.0,
    rate_hz: float = 30.0,
    sample_every_s: float = 5.0,
    calibration: str | Path | None = None,
    controller: str = "tube-mpc",
    realtime: bool | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly a ``duration_s`` circle (repeated laps) sampling memory, threads, descriptors and
    socket queues every ``sample_every_s``; slopes over the second half of the trial."""
    if not 60.0 <= duration_s <= 3500.0:
        raise UsageError(
            f"soak: duration {duration_s} s: must be in [60, 3500] (a mission is at most an hour)"
        )
    spec = SoakFlight("bench_soak", duration_s, rate_hz, mocap_rate_hz, 0, False, sample_every_s)
    with _flown(
        spec, calibration=calibration, controller=controller, realtime=realtime, progress=progress
    ) as run:
        t_start, t_end, faults = _trial_window(run["log_path"])
    samples: list[ProcSample] = run["samples"]
    t_end = min(t_end, samples[-1].t_s) if samples else t_end
    in_trial = [s for s in samples if t_start <= s.t_s <= t_end]
    if len(in_trial) < 4:
        raise BenchError(f"bench soak: {len(in_trial)} samples in the trial: too few for a slope")
    t = [s.t_s for s in in_trial]

    def slope(field: str) -> float | None:
        return rss_slope_mb_per_10min(t, [getattr(s, field) for s in in_trial], t_start, t_end)

    def span(field: str) -> dict[str, int]:
        xs = [getattr(s, field) for s in in_trial]
        return {"first": xs[0], "last": xs[-1], "max": max(xs)}

    summary = run["summary"]
    fly_missed = summary.get("missed_ticks", 0)
    rec: _BoundedLatency = run["rec"]
    return {
        **_common(run, controller, faults),
        "trial_flown_s": t_end - t_start,
        "samples_in_trial": len(in_trial),
        "fly_rss_slope_mb_per_10min": slope("fly_rss_kb"),
        "dashboard_rss_slope_mb_per_10min": slope("dashboard_rss_kb"),
        "mock_rss_slope_mb_per_10min": slope("mock_rss_kb"),
        "fly_rss_kb": span("fly_rss_kb"),
        "dashboard_rss_kb": span("dashboard_rss_kb"),
        "mock_rss_kb": span("mock_rss_kb"),
        "fly_threads": span("fly_threads"),
        "fly_fds": span("fly_fds"),
        "fly_socket_rx_bytes": span("fly_socket_rx_bytes"),
        "fly_socket_tx_bytes": span("fly_socket_tx_bytes"),
        "mock_socket_rx_bytes": span("mock_socket_rx_bytes"),
        "log_mb_per_10min": (
            None
            if (v := least_squares_slope(t, [s.log_bytes for s in in_trial])) is None
            else v * 600.0 / 1e6
        ),
        "missed_ticks_whole_run": fly_missed,
        "ticks_whole_run": summary.get("ticks"),
        "step_latency_p50_ms": ms_or_none(summary.get("step_latency_p50_s")),
        "step_latency_p99_ms": ms_or_none(summary.get("step_latency_p99_s")),
        # Whole flight (take-off and landing too), in fixed memory: the soak keeps no pose list.
        "e2e_publish_to_mock_samples": rec.latency_s.count,
        "e2e_publish_to_mock_unmatched": rec.unmatched,
        "e2e_publish_to_mock_p50_ms": ms_or_none(rec.latency_s.percentile(50)),
        "e2e_publish_to_mock_p99_ms": ms_or_none(rec.latency_s.percentile(99)),
        "samples": [asdict(s) for s in samples],
    }


def format_load(r: dict[str, Any]) -> str:
    """A few human-readable lines of :func:`bench_load`'s result."""

    def f(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f}"

    hog = ", ".join("n/a" if c is None else f"{100 * c:.0f} %" for c in r["hog_cpu_fraction"])
    frac = r["missed_fraction_in_trial"]
    return "\n".join(
        [
            f"load: {r['controller']} at {r['rate_hz']:g} Hz, mocap {r['mocap_rate_hz']:g} Hz, "
            f"{r['trial_s']:g} s circle, {r['hogs']} CPU hogs (CPU {hog or 'none'}), "
            f"{'SCHED_FIFO' if r['realtime'] else 'normal priority'} on {r['cpu_count']} CPUs:",
            f"  missed ticks in the trial {r['missed_ticks_in_trial']} of "
            f"{r['trial_ticks'] + r['missed_ticks_in_trial']} deadlines "
            f"({'n/a' if frac is None else f'{100 * frac:.3f} %'}; target < "
            f"{100 * r['missed_target_fraction']:.1f} %: {'met' if r['missed_target_met'] else 'NOT met'})"
            f", whole run (fly's count) {r['missed_ticks_whole_run']}",
            f"  step latency p50/p99 {f(r['step_latency_p50_ms'])}/{f(r['step_latency_p99_ms'])} ms;"
            f" pose publish -> setpoint sent p50/p99 {f(r['e2e_publish_to_sent_p50_ms'])}/"
            f"{f(r['e2e_publish_to_sent_p99_ms'])} ms over {r['e2e_publish_to_sent_samples']}, "
            f"-> at the mock {f(r['e2e_publish_to_mock_p50_ms'])}/{f(r['e2e_publish_to_mock_p99_ms'])} ms",
            f"  period jitter p50/p99 {f(r['period_jitter_p50_ms'])}/{f(r['period_jitter_p99_ms'])} ms"
            f"; {_load_text(r)}"
            + (f"; ended early: {r['failsafe_events'][-1]}" if r["exit_code"] != 0 else ""),
        ]
    )


def format_soak(r: dict[str, Any]) -> str:
    """A few human-readable lines of :func:`bench_soak`'s result."""

    def f(x: float | None) -> str:
        return "n/a" if x is None else f"{x:+.2f}"

    def ms(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f}"

    def kb(d: dict[str, int]) -> str:
        return f"{d['first'] / 1024:.1f} -> {d['last'] / 1024:.1f} MiB (max {d['max'] / 1024:.1f})"

    return "\n".join(
        [
            f"soak: {r['controller']} at {r['rate_hz']:g} Hz, mocap {r['mocap_rate_hz']:g} Hz, "
            f"{r['trial_flown_s']:.0f} s of circles, {r['samples_in_trial']} samples:",
            f"  RSS slope over the second half, MB per 10 min: fly {f(r['fly_rss_slope_mb_per_10min'])}"
            f", dashboard {f(r['dashboard_rss_slope_mb_per_10min'])}, mock "
            f"{f(r['mock_rss_slope_mb_per_10min'])}",
            f"  fly {kb(r['fly_rss_kb'])}, dashboard {kb(r['dashboard_rss_kb'])}, mock {kb(r['mock_rss_kb'])}",
            f"  fly threads max {r['fly_threads']['max']} (last {r['fly_threads']['last']}), fds max "
            f"{r['fly_fds']['max']} (last {r['fly_fds']['last']}); socket queues max: fly rx "
            f"{r['fly_socket_rx_bytes']['max']} B, tx {r['fly_socket_tx_bytes']['max']} B, mock rx "
            f"{r['mock_socket_rx_bytes']['max']} B; log {r['log_mb_per_10min'] or 0.0:.1f} MB per 10 min",
            f"  missed ticks (whole run) {r['missed_ticks_whole_run']} of {r['ticks_whole_run']} ticks"
            f"; step latency p50/p99 {ms(r['step_latency_p50_ms'])}/{ms(r['step_latency_p99_ms'])}"
            f" ms; pose publish -> at the mock p50/p99 {ms(r['e2e_publish_to_mock_p50_ms'])}/"
            f"{ms(r['e2e_publish_to_mock_p99_ms'])} ms; {_load_text(r)}"
            + (f"; ended early: {r['failsafe_events'][-1]}" if r["exit_code"] != 0 else ""),
        ]
    )


def _load_text(r: dict[str, Any]) -> str:
    load = r["load_1min_during_run"]
    if load is None:
        return "load average n/a"
    return f"1-min load average during the run mean {load['mean']:.1f}, max {load['max']:.1f}"


def bench_load_and_soak(
    *,
    load_s: float,
    soak_s: float,
    hogs: int,
    calibration: str | Path | None,
    progress: Callable[[str], None] | None,
) -> dict[str, Any]:
    """Both parts (a part with length 0 is skipped)."""
    out: dict[str, Any] = {}
    if load_s > 0:
        out["load"] = bench_load(
            duration_s=load_s, hogs=hogs, calibration=calibration, progress=progress
        )
    if soak_s > 0:
        out["soak"] = bench_soak(duration_s=soak_s, calibration=calibration, progress=progress)
    return out


def format_load_and_soak(r: dict[str, Any]) -> str:
    """Human-readable lines of :func:`bench_load_and_soak`'s result."""
    parts = []
    if "load" in r:
        parts.append(format_load(r["load"]))
    if "soak" in r:
        parts.append(format_soak(r["soak"]))
    return "\n".join(parts)
