"""End-to-end timing of the live stack: mock mocap -> zenoh -> ``fly`` -> MAVLink -> mock PX4.

:func:`bench_end_to_end` flies hover trials with the real ``groundstation fly`` (a subprocess)
against the mock vehicle, which runs in this process so that its hooks see both ends:

* **latency**: ``MockHooks.on_mocap_published`` stamps each pose as it leaves the mock's zenoh
  publisher (monotonic clock, after ``put`` returned); ``fly --tag-setpoints`` carries the
  sequence number of the newest pose in every SET_ATTITUDE_TARGET (``time_boot_ms``), and
  ``MockHooks.on_attitude_target`` stamps its arrival. Latency = arrival - publish of that pose,
  over the setpoints of the trial (both processes read the same CLOCK_MONOTONIC).
* **stages** (from the flight's log, same clock): publish -> zenoh callback in ``fly`` ->
  the asyncio loop -> tick start -> setpoint sent -> arrival at the mock.
* **period jitter**: |tick-to-tick period - nominal| of the trial's ticks (log).
* **missed ticks**: deadlines without a tick in the trial (``fly``'s own count, and gaps in the
  log longer than 1.5 periods).

With ``realtime`` (default: when the OS permits it) this process and ``fly`` run under
SCHED_FIFO, as a lab would run the ground station; without it, figures on a loaded host
measure the OS scheduler as much as the code (see groundstation/edges/realtime.py).

Also here: :func:`make_calibration_dir` (a copy of a calibration directory with its own zenoh
port, for benches and the end-to-end tests) and :func:`free_port`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import re
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mocap_config import load_mocap_config
from groundstation.edges.mavlink.px4_vehicle_side import AttitudeTargetIn, VehicleLinkConfig
from groundstation.edges.mcap_log import read_log
from groundstation.edges.realtime import (
    realtime_permitted,
    set_policy_all_threads,
    to_normal_priority,
)
from groundstation.errors import BenchError, UsageError
from groundstation.mock.service import MockConfig, MockHooks, MockVehicleService

Progress = Callable[[str], None]

REPO_CALIBRATION = Path(__file__).resolve().parents[2] / "calibration"
"""The repository's calibration directory (the default is ./calibration, as for every command)."""


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that is free now (UDP by default; ``socket.SOCK_STREAM`` for TCP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_calibration_dir(dst: Path, *, zenoh_port: int, source: Path | None = None) -> Path:
    """Copy ``source``/*.toml (default ./calibration) to ``dst`` with mocap.toml's zenoh
    ``listen`` endpoint moved to 127.0.0.1:``zenoh_port``; returns ``dst``."""
    src = source if source is not None else Path("calibration")
    mocap = src / "mocap.toml"
    if not mocap.exists():
        raise UsageError(f"{mocap}: missing: the bench needs a mocap calibration to copy")
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.glob("*.toml"):
        shutil.copy(f, dst / f.name)
    text = mocap.read_text()
    section = re.search(r"^\[zenoh\]\s*$(.*?)(?=^\[|\Z)", text, flags=re.M | re.S)
    if section is None:
        raise UsageError(f"{mocap}: no [zenoh] table to point at a private port")
    body = section.group(1)
    new_body, n = re.subn(
        r"^listen\s*=.*$", f'listen = ["tcp/127.0.0.1:{zenoh_port}"]', body, flags=re.M
    )
    if n == 0:
        new_body = f'listen = ["tcp/127.0.0.1:{zenoh_port}"]\n' + body
    (dst / "mocap.toml").write_text(text[: section.start(1)] + new_body + text[section.end(1) :])
    return dst


def hover_mission_text(name: str, rate_hz: float, duration_s: float) -> str:
    """A hover trial at (0, 0, 1) m without simulated disturbance (a ``fan`` trial, no fan)."""
    return f"""[mission]
name = "{name}"
kind = "fan"
rate_hz = {rate_hz}
yaw_deg = 0.0
duration_s = {duration_s}

[geofence]
min_m = [-1.8, -1.8, 0.0]
max_m = [1.8, 1.8, 2.0]

[disturbance]
paper_sigma = false

[fan]
hover_m = [0.0, 0.0, 1.0]
"""


def _pct(xs: Sequence[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(xs), q)) if len(xs) else None


def _ms(x: float | None) -> float | None:
    return None if x is None else 1e3 * x


@dataclass
class _Recorder:
    """What the mock's hooks saw (called on the mock's loop)."""

    published: dict[int, float] = field(default_factory=dict)
    arrivals: list[tuple[float, int]] = field(default_factory=list)

    def on_mocap(self, seq: int, t_pub: float, _t_source: float) -> None:
        self.published[seq] = t_pub

    def on_target(self, t_arrival: float, msg: AttitudeTargetIn) -> None:
        self.arrivals.append((t_arrival, round(msg.t_boot_s * 1e3)))


@dataclass(frozen=True)
class RunSpec:
    """One bench flight."""

    rate_hz: float
    """Control rate, Hz."""
    tick_source: str
    """"mocap" or "clock"."""
    ticks: int
    """Trial ticks to fly (the trial lasts ticks / rate_hz + 1 s)."""
    dashboard: str = "off"
    """"off" (``fly --no-dashboard``), "idle" (dashboard served, no client) or "browser" (a
    headless Chromium holds the dashboard open during the trial)."""


async def _fly_once(
    spec: RunSpec,
    *,
    cal_dir: Path,
    work: Path,
    controller: str,
    realtime: bool,
    timeout_s: float,
) -> dict[str, Any]:
    gs_port = free_port()
    duration = spec.ticks / spec.rate_hz + 1.0
    name = f"bench_{int(spec.rate_hz)}hz_{spec.tick_source}_{spec.dashboard}"
    mission = work / f"{name}.toml"
    mission.write_text(hover_mission_text(name, spec.rate_hz, duration))
    log_path = work / f"{name}.mcap"
    cal = load_calibration(str(cal_dir))
    rec = _Recorder()
    mock = MockVehicleService(
        MockConfig(
            link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=gs_port),
            params=cal.params,
            controllers=cal.controllers,
            mocap_config=load_mocap_config(cal_dir / "mocap.toml"),
        ),
        hooks=MockHooks(on_mocap_published=rec.on_mocap, on_attitude_target=rec.on_target),
    )
    await mock.start()
    if realtime:
        # After the mock's set-up (numba may compile its physics on a fresh machine: seconds of
        # CPU that must not run at RT priority), like fly --realtime.
        set_policy_all_threads(os.SCHED_FIFO, 10)
    cmd = [
        sys.executable,
        "-m",
        "groundstation",
        "fly",
        str(mission),
        "--controller",
        controller,
        "--calibration",
        str(cal_dir),
        "--vehicle",
        f"udpin://127.0.0.1:{gs_port}",
        "--log",
        str(log_path),
        "--json",
        "--tag-setpoints",
        "--tick-source",
        spec.tick_source,
    ]
    dashboard_port = free_port(socket.SOCK_STREAM)
    if spec.dashboard == "off":
        cmd.append("--no-dashboard")
    else:
        cmd += ["--dashboard-port", str(dashboard_port)]
    if realtime:
        cmd.append("--realtime")
    proc = await asyncio.create_subprocess_exec(
        *cmd,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        # Not the bench's SCHED_FIFO: fly raises itself (--realtime) after its set-up.
        preexec_fn=to_normal_priority if realtime else None,
    )
    browser: asyncio.subprocess.Process | None = None
    browser_connected_t: float | None = None
    try:
        if spec.dashboard == "browser":
            browser, browser_connected_t = await _open_browser(
                f"http://127.0.0.1:{dashboard_port}", proc, name
            )
        out, err = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        proc.kill()
        _, err = await proc.communicate()
        tail = err.decode(errors="replace").strip().splitlines()[-3:]
        raise BenchError(
            f"bench flight {name}: fly did not finish in {timeout_s:.0f} s; its last lines: "
            + " | ".join(tail)
        ) from None
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        if browser is not None:
            await _close_browser(browser)
        mocap_timing = mock.status()["mocap_timing"]
        await mock.stop()
        if realtime:
            set_policy_all_threads(os.SCHED_OTHER, 0)
    text = out.decode()
    if proc.returncode not in (0, 2) or "{" not in text:
        # 2 = the flight ended early (a failsafe): its figures are still figures.
        tail = err.decode(errors="replace").strip().splitlines()[-15:]
        raise BenchError(f"bench flight {name}: fly exited {proc.returncode}:\n" + "\n".join(tail))
    summary = json.loads(text[text.index("{") :])
    result = _analyze(spec, log_path, rec, summary, t_from=browser_connected_t)
    result["dashboard"] = spec.dashboard
    if spec.dashboard == "browser" and result["trial_ticks"] < spec.ticks // 2:
        raise BenchError(
            f"bench flight {name}: the browser connected too late: {result['trial_ticks']} of "
            f"{spec.ticks} trial ticks with it"
        )
    result["exit_code"] = proc.returncode
    result["failsafe_events"] = [
        e["message"]
        for e in read_log(log_path).topic("/events")
        if e["kind"] == "fsm" and e["message"].startswith("fault")
    ]
    # The source's own period jitter (the mock's publisher): what mocap-started ticks inherit.
    result["mock_mocap_period_jitter_p99_ms"] = mocap_timing["jitter_p99_ms"]
    return result


def _analyze(
    spec: RunSpec,
    log_path: Path,
    rec: _Recorder,
    summary: dict[str, Any],
    *,
    t_from: float | None = None,
) -> dict[str, Any]:
    """Figures over the trial window (from ``t_from`` if later: a browser's connection)."""
    log = read_log(log_path)
    events = log.topic("/events")
    starts = [e["t_s"] for e in events if e["kind"] == "trial_start"]
    if not starts:
        raise BenchError(f"{log_path}: the bench flight never started its trial")
    t_start = starts[0] if t_from is None else max(starts[0], t_from)
    ends = [e["t_s"] for e in events if e["kind"] == "trial_end"]
    t_end = ends[0] if ends else float(log.end_t_s or t_start)
    lat = [
        t_arr - rec.published[seq]
        for t_arr, seq in rec.arrivals
        if t_start <= t_arr <= t_end and seq in rec.published
    ]
    diags = [d for d in log.topic("/control/diagnostics") if t_start <= d["t_s"] <= t_end]
    t_tick = np.array([d["t_s"] for d in diags])
    period = 1.0 / spec.rate_hz
    periods = np.diff(t_tick)
    jitter = np.abs(periods - period)
    gaps_missed = int(np.sum(np.maximum(np.round(periods / period) - 1.0, 0.0)))
    arrival_by_seq: dict[int, float] = {}
    for t_arr, tag in rec.arrivals:
        arrival_by_seq.setdefault(tag, t_arr)
    stages: dict[str, list[float]] = {
        "publish_to_zenoh_callback": [],
        "zenoh_callback_to_loop": [],
        "loop_to_tick_start": [],
        "tick_start_to_sent": [],
        "sent_to_mock_arrival": [],
    }
    for d in diags:
        seq = int(d["pose_seq"]) if d.get("pose_seq") is not None else -1
        if seq not in rec.published or d.get("pose_arrival_t_s") is None:
            continue
        stages["publish_to_zenoh_callback"].append(d["pose_arrival_t_s"] - rec.published[seq])
        stages["zenoh_callback_to_loop"].append(d["pose_handled_t_s"] - d["pose_arrival_t_s"])
        stages["loop_to_tick_start"].append(d["t_s"] - d["pose_handled_t_s"])
        stages["tick_start_to_sent"].append(d["sent_t_s"] - d["t_s"])
        arr = arrival_by_seq.get(seq)
        if arr is not None and arr >= d["sent_t_s"]:
            stages["sent_to_mock_arrival"].append(arr - d["sent_t_s"])
    triggers = [d.get("tick_trigger", "") for d in diags]
    return {
        "rate_hz": spec.rate_hz,
        "tick_source": spec.tick_source,
        "trial_start_t_s": starts[0],
        "window_start_t_s": t_start,
        "browser_connected_t_s": t_from,
        "trial_ticks": len(diags),
        "paired_setpoints": len(lat),
        "latency_p50_ms": _ms(_pct(lat, 50)),
        "latency_p99_ms": _ms(_pct(lat, 99)),
        "latency_max_ms": _ms(max(lat)) if lat else None,
        "period_jitter_p50_ms": _ms(_pct(list(jitter), 50)),
        "period_jitter_p99_ms": _ms(_pct(list(jitter), 99)),
        "period_jitter_max_ms": _ms(float(jitter.max())) if jitter.size else None,
        "missed_ticks_in_trial": gaps_missed,
        "missed_ticks_whole_run": summary.get("missed_ticks"),
        "pose_triggered_fraction": (triggers.count("mocap") / len(triggers)) if triggers else None,
        "stages_p50_ms": {k: _ms(_pct(v, 50)) for k, v in stages.items()},
        "stages_p99_ms": {k: _ms(_pct(v, 99)) for k, v in stages.items()},
        "fly_summary": summary,
    }


async def _wait_for_tcp(port: int, proc: asyncio.subprocess.Process, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.returncode is not None:
            raise BenchError(f"fly exited {proc.returncode} before its dashboard came up")
        try:
            _, writer = await asyncio.open_connection("127.0.0.1", port)
        except OSError:
            await asyncio.sleep(0.2)
            continue
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()
        return
    raise BenchError(f"the dashboard on port {port} did not come up in {timeout_s:.0f} s")


async def _open_browser(
    url: str, fly: asyncio.subprocess.Process, name: str
) -> tuple[asyncio.subprocess.Process, float]:
    """Start the headless browser on ``url`` (normal priority); returns it and the monotonic
    time its viser client was connected."""
    await _wait_for_tcp(int(url.rsplit(":", 1)[1]), fly, 60.0)
    browser = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "groundstation.bench.headless_browser",
        url,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        preexec_fn=to_normal_priority,
    )
    assert browser.stdout is not None
    try:
        line = await asyncio.wait_for(browser.stdout.readline(), 120.0)
    except TimeoutError:
        line = b""
    text = line.decode().strip()
    if not text.startswith("connected "):
        await _close_browser(browser)
        err = b"" if browser.stderr is None else await browser.stderr.read()
        raise BenchError(
            f"bench flight {name}: the headless browser did not connect to {url}: "
            + (err.decode(errors="replace").strip().splitlines() or ["no output"])[-1]
        )
    return browser, float(text.split()[1])


async def _close_browser(browser: asyncio.subprocess.Process) -> None:
    if browser.returncode is None and browser.stdin is not None:
        browser.stdin.close()
    try:
        await asyncio.wait_for(browser.wait(), 20.0)
    except TimeoutError:
        browser.kill()
        await browser.wait()


async def _bench(
    specs: Sequence[RunSpec],
    cal_dir: Path,
    work: Path,
    controller: str,
    realtime: bool,
    progress: Progress | None,
    *,
    keep_going: bool = False,
) -> list[dict[str, Any]]:
    """Fly ``specs`` in order; with ``keep_going`` a failed flight is recorded (``error``) and the
    next one flown, else the failure propagates."""
    runs: list[dict[str, Any]] = []
    for spec in specs:
        if progress is not None:
            dash = "" if spec.dashboard == "off" else f", dashboard {spec.dashboard}"
            progress(
                f"bench: {spec.ticks} ticks at {spec.rate_hz:g} Hz on the {spec.tick_source}{dash}"
            )
        timeout = spec.ticks / spec.rate_hz + 90.0
        try:
            runs.append(
                await _fly_once(
                    spec,
                    cal_dir=cal_dir,
                    work=work,
                    controller=controller,
                    realtime=realtime,
                    timeout_s=timeout,
                )
            )
        except BenchError as exc:
            if not keep_going:
                raise
            if progress is not None:
                progress(f"bench: flight failed, going on: {exc}")
            runs.append({"dashboard": spec.dashboard, "error": str(exc)})
    return runs


def bench_end_to_end(
    *,
    calibration: str | Path | None = None,
    ticks: int = 1000,
    rates_hz: Sequence[float] = (30.0, 60.0, 120.0),
    tick_sources: Sequence[str] = ("mocap", "clock"),
    controller: str = "lqr",
    realtime: bool | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly the bench flights and return the figures (JSON-able).

    At the first rate every tick source is flown (latency and jitter at 30 Hz for both);
    the other rates fly the first tick source (the highest rate without missed ticks).
    ``realtime`` None = SCHED_FIFO when permitted. Takes about ``ticks / rate + 15`` s a flight.
    """
    if ticks < 1:
        raise UsageError(f"ticks = {ticks}: must be >= 1")
    if not rates_hz or not tick_sources:
        raise UsageError("rates_hz and tick_sources must not be empty")
    use_rt = realtime_permitted() if realtime is None else realtime
    src = Path(calibration) if calibration is not None else Path("calibration")
    specs = [RunSpec(rates_hz[0], ts, ticks) for ts in tick_sources]
    specs += [RunSpec(r, tick_sources[0], ticks) for r in rates_hz[1:]]
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="gs-bench-e2e-") as tmp:
        work = Path(tmp)
        cal_dir = make_calibration_dir(
            work / "calibration", zenoh_port=free_port(socket.SOCK_STREAM), source=src
        )
        runs = asyncio.run(_bench(specs, cal_dir, work, controller, use_rt, progress))
    first = [r for r in runs if r["rate_hz"] == rates_hz[0]]
    sustained = [
        r["rate_hz"]
        for r in runs
        if r["tick_source"] == tick_sources[0]
        and r["missed_ticks_in_trial"] == 0
        and r["exit_code"] == 0
    ]
    return {
        "controller": controller,
        "realtime": use_rt,
        "load_average": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "wall_time_s": time.monotonic() - t0,
        "at_first_rate": {r["tick_source"]: r for r in first},
        "highest_rate_without_missed_ticks_hz": max(sustained) if sustained else None,
        "rates_without_missed_ticks_hz": sorted(sustained),
        "runs": runs,
    }


def bench_dashboard_cost(
    *,
    calibration: str | Path | None = None,
    pairs: int = 3,
    ticks: int = 900,
    rate_hz: float = 30.0,
    controller: str = "tube-mpc",
    realtime: bool | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """What a connected browser costs the control loop: flights with the dashboard served and
    no client ("idle") alternate with flights where a headless Chromium holds it open
    ("browser"), ``pairs`` of each, so that drifts in the machine's load hit both conditions.

    Figures per condition: the median over its flights of the tick-period jitter p99 and of
    the latency p50/p99; and the median of the paired differences (browser - idle).
    """
    from groundstation.bench.headless_browser import CHROMIUM, MISSING_BROWSER

    if pairs < 1 or ticks < 100:
        raise UsageError(f"pairs = {pairs}, ticks = {ticks}: need pairs >= 1 and ticks >= 100")
    if not CHROMIUM.exists():
        raise UsageError(f"bench --only dashboard: {MISSING_BROWSER}")
    use_rt = realtime_permitted() if realtime is None else realtime
    src = Path(calibration) if calibration is not None else Path("calibration")
    specs = [
        RunSpec(rate_hz, "mocap", ticks, dashboard)
        for _ in range(pairs)
        for dashboard in ("idle", "browser")
    ]
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="gs-bench-dash-") as tmp:
        work = Path(tmp)
        cal_dir = make_calibration_dir(
            work / "calibration", zenoh_port=free_port(socket.SOCK_STREAM), source=src
        )
        runs = asyncio.run(
            _bench(specs, cal_dir, work, controller, use_rt, progress, keep_going=True)
        )
    flown = [r for r in runs if "error" not in r]
    for cond in ("idle", "browser"):
        if not any(r["dashboard"] == cond for r in flown):
            errors = [r["error"] for r in runs if r["dashboard"] == cond]
            raise BenchError(f"bench dashboard: no {cond} flight succeeded; first: {errors[0]}")

    def med(cond: str, key: str) -> float | None:
        xs = [r[key] for r in flown if r["dashboard"] == cond and r[key] is not None]
        return float(np.median(xs)) if xs else None

    # Pairs in flight order (idle, browser), both flown.
    diffs = [
        b["period_jitter_p99_ms"] - i["period_jitter_p99_ms"]
        for i, b in zip(runs[0::2], runs[1::2], strict=True)
        if "error" not in i
        and "error" not in b
        and b["period_jitter_p99_ms"] is not None
        and i["period_jitter_p99_ms"] is not None
    ]
    conditions = {
        cond: {
            "flights": sum(r["dashboard"] == cond for r in flown),
            "failed_flights": sum(r["dashboard"] == cond and "error" in r for r in runs),
            "period_jitter_p99_ms_median": med(cond, "period_jitter_p99_ms"),
            "period_jitter_p50_ms_median": med(cond, "period_jitter_p50_ms"),
            "latency_p50_ms_median": med(cond, "latency_p50_ms"),
            "latency_p99_ms_median": med(cond, "latency_p99_ms"),
            "missed_ticks_total": sum(
                r["missed_ticks_in_trial"] for r in flown if r["dashboard"] == cond
            ),
        }
        for cond in ("idle", "browser")
    }
    return {
        "controller": controller,
        "rate_hz": rate_hz,
        "ticks_per_flight": ticks,
        "realtime": use_rt,
        "load_average": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "wall_time_s": time.monotonic() - t0,
        "conditions": conditions,
        "jitter_p99_browser_minus_idle_ms_median": float(np.median(diffs)) if diffs else None,
        "jitter_p99_browser_minus_idle_ms_pairs": diffs,
        "runs": runs,
    }


def format_dashboard_cost(result: dict[str, Any]) -> str:
    """A few human-readable lines of :func:`bench_dashboard_cost`'s result."""

    def f(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f}"

    la = result["load_average"]
    lines = [
        f"dashboard cost, {result['controller']} at {result['rate_hz']:g} Hz, "
        f"{result['ticks_per_flight']} ticks a flight, "
        f"{'SCHED_FIFO' if result['realtime'] else 'normal priority'}, load {la[0]:.1f} on "
        f"{result['cpu_count']} CPUs:"
    ]
    for cond, c in result["conditions"].items():
        label = "no browser" if cond == "idle" else "browser connected"
        lines.append(
            f"  {label:<18}: period jitter p99 {f(c['period_jitter_p99_ms_median'])} ms, "
            f"latency p50/p99 {f(c['latency_p50_ms_median'])}/{f(c['latency_p99_ms_median'])} "
            f"ms (medians over {c['flights']} flights), missed ticks {c['missed_ticks_total']}"
            + (f", {c['failed_flights']} flights failed" if c["failed_flights"] else "")
        )
    pairs = ", ".join(f"{d:+.2f}" for d in result["jitter_p99_browser_minus_idle_ms_pairs"])
    lines.append(
        f"  jitter p99, browser - no browser: "
        f"{f(result['jitter_p99_browser_minus_idle_ms_median'])} ms median (pairs: {pairs})"
    )
    return "\n".join(lines)


def format_end_to_end(result: dict[str, Any]) -> str:
    """A few human-readable lines of :func:`bench_end_to_end`'s result."""

    def f(x: float | None) -> str:
        return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"

    la = result["load_average"]
    lines = [
        f"end to end (mock mocap -> fly -> mock PX4), {result['controller']}, "
        f"{'SCHED_FIFO' if result['realtime'] else 'normal priority'}, load "
        f"{la[0]:.1f} on {result['cpu_count']} CPUs:"
    ]
    for r in result["runs"]:
        lines.append(
            f"  {r['rate_hz']:5.0f} Hz {r['tick_source']:<5}: latency p50/p99 "
            f"{f(r['latency_p50_ms'])}/{f(r['latency_p99_ms'])} ms over {r['paired_setpoints']} "
            f"setpoints, period jitter p50/p99 {f(r['period_jitter_p50_ms'])}/"
            f"{f(r['period_jitter_p99_ms'])} ms (mock mocap p99 "
            f"{f(r['mock_mocap_period_jitter_p99_ms'])} ms), missed ticks "
            f"{r['missed_ticks_in_trial']}"
            + (f", ended early: {r['failsafe_events'][-1]}" if r["exit_code"] != 0 else "")
        )
    lines.append(
        f"  highest rate without missed ticks: {result['highest_rate_without_missed_ticks_hz']} Hz"
        f" (clean runs at {result['rates_without_missed_ticks_hz']} Hz)"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m groundstation.bench.e2e [--json] ...`` (``groundstation bench`` calls
    :func:`bench_end_to_end` itself)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--calibration", default=None)
    p.add_argument("--ticks", type=int, default=1000)
    p.add_argument("--rates", default="30,60,120", help="control rates, Hz, comma-separated")
    p.add_argument("--tick-sources", default="mocap,clock")
    p.add_argument("--controller", default="lqr")
    rt = p.add_mutually_exclusive_group()
    rt.add_argument("--realtime", dest="realtime", action="store_true", default=None)
    rt.add_argument("--no-realtime", dest="realtime", action="store_false")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    result = bench_end_to_end(
        calibration=args.calibration,
        ticks=args.ticks,
        rates_hz=[float(x) for x in args.rates.split(",")],
        tick_sources=args.tick_sources.split(","),
        controller=args.controller,
        realtime=args.realtime,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )
    print(json.dumps(result, indent=2) if args.json else format_end_to_end(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
