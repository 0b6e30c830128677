"""One bench flight of the live stack: mock mocap -> zenoh -> ``fly`` -> MAVLink -> mock PX4.

:func:`fly_once` flies a hover trial with the real ``groundstation fly`` (a subprocess) against
the mock vehicle, which runs in this process so that its hooks see both ends:

* **latency**: ``MockHooks.on_mocap_published`` stamps each pose as it leaves the mock's zenoh
  publisher (monotonic clock, after ``put`` returned); ``fly --tag-setpoints`` carries the
  sequence number of the newest pose in every SET_ATTITUDE_TARGET (``time_boot_ms``), and
  ``MockHooks.on_attitude_target`` stamps its arrival. Latency = arrival - publish of that pose,
  over the setpoints of the trial (both processes read the same CLOCK_MONOTONIC).
* **stages** (from the flight's log, same clock): publish -> zenoh callback in ``fly`` ->
  the asyncio loop -> tick start -> setpoint sent -> arrival at the mock.
* **period jitter**: |tick-to-tick period - nominal| of the trial's ticks (log).
* **missed ticks**: ``fly``'s own count (deadlines its grid skipped), gaps in the log longer
  than 1.5 periods (``missed_ticks_in_trial``), and each deadline's own account
  (``deadlines_missed_in_trial``: its setpoint sent after the next deadline, or never).

With ``realtime`` this process and ``fly`` run under SCHED_FIFO (``priority``, default
:data:`~groundstation.edges.realtime.DEFAULT_PRIORITY`), as a lab would run the ground
station; without it, figures on a loaded host measure the OS scheduler as much as the code
(see groundstation/edges/realtime.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import os
import socket
import sys
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.e2e_trace import build_trace, tracing
from groundstation.bench.figures import ms_or_none, percentile_or_none, periods_skipped
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mocap_config import load_mocap_config
from groundstation.edges.mavlink.px4_vehicle_side import AttitudeTargetIn, VehicleLinkConfig
from groundstation.edges.mcap_log import read_log
from groundstation.edges.ports import free_port
from groundstation.edges.realtime import (
    DEFAULT_PRIORITY,
    freeze_heap,
    set_policy_all_threads,
    to_normal_priority,
)
from groundstation.errors import BenchError
from groundstation.mock.px4_config import MockPx4Config
from groundstation.mock.service import (
    MockConfig,
    MockHooks,
    MockMocapConfig,
    MockVehicleService,
)

Progress = Callable[[str], None]

TRACED_FLY = "groundstation.bench.traced_fly"
"""The module that runs ``fly`` with its stall trace (``e2e --trace``)."""


def bench_mission_text(
    name: str, kind: str, rate_hz: float, section: str, *, duration_s: float | None = None
) -> str:
    """A bench mission of ``kind`` (``section``: the kind's own table) in the +-1.8 m lab
    geofence, without simulated disturbance."""
    duration = "" if duration_s is None else f"duration_s = {duration_s}\n"
    return f"""[mission]
name = "{name}"
kind = "{kind}"
rate_hz = {rate_hz}
yaw_deg = 0.0
{duration}
[geofence]
min_m = [-1.8, -1.8, 0.0]
max_m = [1.8, 1.8, 2.0]

[disturbance]
paper_sigma = false

{section}"""


def hover_mission_text(name: str, rate_hz: float, duration_s: float) -> str:
    """A hover trial at (0, 0, 1) m without simulated disturbance (a ``fan`` trial, no fan)."""
    return bench_mission_text(
        name, "fan", rate_hz, "[fan]\nhover_m = [0.0, 0.0, 1.0]\n", duration_s=duration_s
    )


@dataclass
class _Recorder:
    """What the mock's hooks saw (called on the mock's loop)."""

    published: dict[int, float] = field(default_factory=dict)
    """Pose seq -> its publish time at the mock, CLOCK_MONOTONIC s."""
    arrivals: list[tuple[float, int]] = field(default_factory=list)
    """(arrival at the mock, CLOCK_MONOTONIC s; the pose seq its time_boot_ms carries) per
    setpoint (``fly --tag-setpoints``)."""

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


def fly_command(
    mission: Path,
    *,
    cal_dir: Path,
    gs_port: int,
    log_path: Path,
    controller: str,
    realtime: bool,
    extra: Sequence[str] = (),
    trace_out: Path | None = None,
    priority: int = DEFAULT_PRIORITY,
) -> list[str]:
    """The ``groundstation fly`` command line of a bench flight against the mock on
    ``gs_port`` (JSON summary, tagged setpoints, ``extra`` options); with ``trace_out``, under
    :mod:`groundstation.bench.traced_fly` writing its stall trace there."""
    run = ["groundstation"] if trace_out is None else [TRACED_FLY, str(trace_out), "--"]
    cmd = [
        sys.executable,
        "-m",
        *run,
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
        *extra,
    ]
    if realtime:
        cmd += ["--realtime"] if priority == DEFAULT_PRIORITY else ["--realtime", str(priority)]
    return cmd


def bench_fly_command(
    work: Path,
    name: str,
    mission_text: str,
    *,
    cal_dir: Path,
    gs_port: int,
    controller: str,
    realtime: bool,
    extra: Sequence[str] = (),
    trace_out: Path | None = None,
    priority: int = DEFAULT_PRIORITY,
) -> tuple[list[str], Path]:
    """Write bench flight ``name``'s mission (``mission_text``) to ``work/name.toml``; its
    :func:`fly_command` and the log it writes (``work/name.mcap``)."""
    mission = work / f"{name}.toml"
    mission.write_text(mission_text)
    log_path = work / f"{name}.mcap"
    cmd = fly_command(
        mission,
        cal_dir=cal_dir,
        gs_port=gs_port,
        log_path=log_path,
        controller=controller,
        realtime=realtime,
        extra=extra,
        trace_out=trace_out,
        priority=priority,
    )
    return cmd, log_path


@dataclass
class MockFlight:
    """A running bench flight: the mock vehicle (this process) and ``fly`` (a subprocess)."""

    mock: MockVehicleService
    proc: asyncio.subprocess.Process
    mocap_timing: dict[str, Any] = field(default_factory=dict)
    """The mock's mocap publisher timing (``MockVehicleService.status``), filled on exit."""


@contextlib.asynccontextmanager
async def mock_and_fly(
    cmd: Sequence[str],
    *,
    cal_dir: Path,
    gs_port: int,
    hooks: MockHooks,
    realtime: bool,
    mocap: MockMocapConfig | None = None,
    priority: int = DEFAULT_PRIORITY,
) -> AsyncIterator[MockFlight]:
    """Start the mock vehicle for ``cal_dir`` (MAVLink to ``gs_port``) and ``cmd`` against it
    (pipes for its output); on the way out ``fly`` is killed if still running, the mock stopped
    and this process's scheduling policy set back to normal."""
    cal = load_calibration(str(cal_dir))
    mock = MockVehicleService(
        MockConfig(
            link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=gs_port),
            params=cal.params,
            controllers=cal.controllers,
            mocap_config=load_mocap_config(cal_dir / "mocap.toml"),
            mocap=MockMocapConfig() if mocap is None else mocap,
            # PX4's 30 s EKF2 alignment shortened: the bench measures flight, not boot.
            px4=MockPx4Config(ekf2_fusion_delay_s=3.0, ev_alignment_s=1.0),
        ),
        hooks=hooks,
    )
    await mock.start()
    flight: MockFlight | None = None
    # The mock's set-up heap out of the collector's reach, as fly does (its poses are the
    # ticks' triggers); thawed after the flight so that the next flights' garbage is collected.
    freeze_heap()
    try:
        if realtime:
            # After the mock's set-up (numba may compile its physics on a fresh machine: seconds
            # of CPU that must not run at RT priority), like fly --realtime.
            set_policy_all_threads(os.SCHED_FIFO, priority)
        proc = await asyncio.create_subprocess_exec(
            *cmd,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            # Not the bench's SCHED_FIFO: fly raises itself (--realtime) after its set-up.
            preexec_fn=to_normal_priority if realtime else None,
        )
        flight = MockFlight(mock, proc)
        try:
            yield flight
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
    finally:
        timing = mock.status()["mocap_timing"]
        if flight is not None:
            flight.mocap_timing = timing
        await mock.stop()
        gc.unfreeze()
        if realtime:
            set_policy_all_threads(os.SCHED_OTHER, 0)


def fly_result(
    name: str, proc: asyncio.subprocess.Process, out: bytes, err: bytes
) -> dict[str, Any]:
    """``fly``'s JSON summary; a BenchError with its last lines if it failed (exit 2, a flight
    ended early by a failsafe, still has figures)."""
    text = out.decode()
    if proc.returncode not in (0, 2) or "{" not in text:
        tail = err.decode(errors="replace").strip().splitlines()[-15:]
        raise BenchError(f"bench flight {name}: fly exited {proc.returncode}:\n" + "\n".join(tail))
    summary: dict[str, Any] = json.loads(text[text.index("{") :])
    return summary


async def fly_once(
    spec: RunSpec,
    *,
    cal_dir: Path,
    work: Path,
    controller: str,
    realtime: bool,
    timeout_s: float,
    trace: bool = False,
    priority: int = DEFAULT_PRIORITY,
) -> dict[str, Any]:
    """Fly ``spec``; its figures (with ``trace``, the per-tick trace under ``"trace"``: see
    :mod:`groundstation.bench.e2e_trace`)."""
    gs_port = free_port()
    duration = spec.ticks / spec.rate_hz + 1.0
    name = f"bench_{int(spec.rate_hz)}hz_{spec.tick_source}_{spec.dashboard}"
    rec = _Recorder()
    dashboard_port = free_port(socket.SOCK_STREAM)
    extra = ["--tick-source", spec.tick_source]
    extra += (
        ["--no-dashboard"] if spec.dashboard == "off" else ["--dashboard-port", str(dashboard_port)]
    )
    hooks = MockHooks(on_mocap_published=rec.on_mocap, on_attitude_target=rec.on_target)
    browser_connected_t: float | None = None
    async with contextlib.AsyncExitStack() as stack:
        session = stack.enter_context(tracing(work, name, realtime, priority)) if trace else None
        cmd, log_path = bench_fly_command(
            work,
            name,
            hover_mission_text(name, spec.rate_hz, duration),
            cal_dir=cal_dir,
            gs_port=gs_port,
            controller=controller,
            realtime=realtime,
            extra=extra,
            trace_out=None if session is None else session.fly_trace_path,
            priority=priority,
        )
        flight = await stack.enter_async_context(
            mock_and_fly(
                cmd,
                cal_dir=cal_dir,
                gs_port=gs_port,
                hooks=hooks,
                realtime=realtime,
                priority=priority,
            )
        )
        proc = flight.proc
        if session is not None:
            session.own_pids.add(proc.pid)
        browser: asyncio.subprocess.Process | None = None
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
            if browser is not None:
                await _close_browser(browser)
    summary = fly_result(name, proc, out, err)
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
    result["mock_mocap_period_jitter_p99_ms"] = flight.mocap_timing["jitter_p99_ms"]
    if session is not None:
        log = read_log(log_path)
        body = next(t for t in log.topics if t.startswith("/mocap/")).split("/")[2]
        result["trace"] = build_trace(
            rate_hz=spec.rate_hz,
            log=log,
            body=body,
            published=rec.published,
            t_start=result["window_start_t_s"],
            t_end=result["window_end_t_s"],
            session=session,
        )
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
    gaps_missed = periods_skipped(t_tick, period)
    deadline_figures = _deadline_figures(diags, period)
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
        "window_end_t_s": t_end,
        "browser_connected_t_s": t_from,
        "trial_ticks": len(diags),
        "paired_setpoints": len(lat),
        "latency_p50_ms": ms_or_none(percentile_or_none(lat, 50)),
        "latency_p99_ms": ms_or_none(percentile_or_none(lat, 99)),
        "latency_max_ms": ms_or_none(max(lat)) if lat else None,
        "period_jitter_p50_ms": ms_or_none(percentile_or_none(list(jitter), 50)),
        "period_jitter_p99_ms": ms_or_none(percentile_or_none(list(jitter), 99)),
        "period_jitter_max_ms": ms_or_none(float(jitter.max())) if jitter.size else None,
        "missed_ticks_in_trial": gaps_missed,
        "missed_ticks_whole_run": summary.get("missed_ticks"),
        **deadline_figures,
        "pose_triggered_fraction": (triggers.count("mocap") / len(triggers)) if triggers else None,
        "stages_p50_ms": {k: ms_or_none(percentile_or_none(v, 50)) for k, v in stages.items()},
        "stages_p99_ms": {k: ms_or_none(percentile_or_none(v, 99)) for k, v in stages.items()},
        "fly_summary": summary,
    }


def _deadline_figures(diags: Sequence[dict[str, Any]], period_s: float) -> dict[str, Any]:
    """Each deadline's own account: its setpoint sent after the next deadline (late), or never
    (the grid skipped it), and how long after its deadline each setpoint left.

    Unlike the gap count (``missed_ticks_in_trial``: two consecutive ticks more than 1.5 periods
    apart), a tick that ran inside its mocap window (up to half a period either side of its
    deadline) and sent in time is not counted when its neighbour was in the other end of its own
    window, nor when it ran on the clock for want of a pose (the window's end: the scheduler's
    fallback on the predicted estimate)."""
    rows = [(d["deadline_t_s"], d["sent_t_s"]) for d in diags if d.get("deadline_t_s") is not None]
    if not rows:
        return {"deadlines_missed_in_trial": None}
    deadline, sent = np.array(rows).T
    after = sent - deadline
    late = int(np.sum(after > period_s))
    skipped = periods_skipped(deadline, period_s)
    return {
        "deadlines_missed_in_trial": late + skipped,
        "deadlines_sent_late": late,
        "deadlines_skipped": skipped,
        "sent_after_deadline_p50_ms": ms_or_none(percentile_or_none(list(after), 50)),
        "sent_after_deadline_p99_ms": ms_or_none(percentile_or_none(list(after), 99)),
        "sent_after_deadline_max_ms": ms_or_none(float(after.max())),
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


async def fly_specs(
    specs: Sequence[RunSpec],
    cal_dir: Path,
    work: Path,
    controller: str,
    realtime: bool,
    progress: Progress | None,
    *,
    keep_going: bool = False,
    trace: bool = False,
    priority: int = DEFAULT_PRIORITY,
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
                await fly_once(
                    spec,
                    cal_dir=cal_dir,
                    work=work,
                    controller=controller,
                    realtime=realtime,
                    timeout_s=timeout,
                    trace=trace,
                    priority=priority,
                )
            )
        except BenchError as exc:
            if not keep_going:
                raise
            if progress is not None:
                progress(f"bench: flight failed, going on: {exc}")
            runs.append({"dashboard": spec.dashboard, "error": str(exc)})
    return runs
