"""End-to-end benches of the live stack against the mock (each flight: :mod:`e2e_flight`).

:func:`bench_end_to_end`: latency, stages, period jitter and missed ticks at several control
rates and tick sources, and the highest rate flown without a missed tick.
:func:`bench_dashboard_cost`: what a connected browser costs the control loop.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.e2e_flight import Progress, RunSpec, fly_specs
from groundstation.bench.e2e_trace import write_trace
from groundstation.bench.figures import ms_or_none
from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.edges.ports import free_port
from groundstation.edges.realtime import DEFAULT_PRIORITY, realtime_permitted
from groundstation.errors import BenchError, UsageError

REPO_CALIBRATION = Path(__file__).resolve().parents[2] / "calibration"
"""The repository's calibration directory (the default is ./calibration, as for every command)."""


def bench_end_to_end(
    *,
    calibration: str | Path | None = None,
    ticks: int = 1000,
    rates_hz: Sequence[float] = (30.0, 60.0, 120.0),
    tick_sources: Sequence[str] = ("mocap", "clock"),
    controller: str = "tube-mpc",
    realtime: bool | None = None,
    progress: Progress | None = None,
    trace: Path | None = None,
    priority: int = DEFAULT_PRIORITY,
) -> dict[str, Any]:
    """Fly the bench flights and return the figures (JSON-able).

    ``controller`` flies every rate; the default, Tube-MPC, keeps its horizon in time (Np = 10
    at 30 Hz, 40 at 120 Hz, moves blocked: ``MpcConfig.horizon_at``).

    At the first rate every tick source is flown (latency and jitter at 30 Hz for both);
    the other rates fly the first tick source (the highest rate without missed ticks).
    ``realtime`` None = SCHED_FIFO (at ``priority``) when permitted. Takes about ``ticks / rate + 15`` s a flight.
    ``trace``: write every flight's per-tick trace there (JSON, :mod:`.e2e_trace`) and give each
    run a ``trace_summary`` (what each missed tick lined up with).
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
        runs = asyncio.run(
            fly_specs(
                specs,
                cal_dir,
                work,
                controller,
                use_rt,
                progress,
                trace=trace is not None,
                priority=priority,
            )
        )
    if trace is not None:
        traces = [r.pop("trace") for r in runs]
        write_trace(trace, traces)
        for r, t in zip(runs, traces, strict=True):
            r["trace_summary"] = {k: v for k, v in t.items() if k not in ("ticks", "tick_columns")}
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
        "priority": priority if use_rt else None,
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
            fly_specs(specs, cal_dir, work, controller, use_rt, progress, keep_going=True)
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
            f"{f(r['mock_mocap_period_jitter_p99_ms'])} ms), step p50/p99 "
            f"{f(_step_ms(r, 50))}/{f(_step_ms(r, 99))} ms, missed ticks "
            f"{r['missed_ticks_in_trial']} of {r['trial_ticks']} (deadlines missed "
            f"{r.get('deadlines_missed_in_trial')})"
            + (
                f", missed by cause {r['trace_summary']['deadline_miss_causes']}"
                if "trace_summary" in r
                else ""
            )
            + (f", ended early: {r['failsafe_events'][-1]}" if r["exit_code"] != 0 else "")
        )
    lines.append(
        f"  highest rate without missed ticks: {result['highest_rate_without_missed_ticks_hz']} Hz"
        f" (clean runs at {result['rates_without_missed_ticks_hz']} Hz)"
    )
    return "\n".join(lines)


def _step_ms(run: dict[str, Any], q: int) -> float | None:
    """The flight's controller step latency percentile (fly's summary, whole run), ms."""
    return ms_or_none(run.get("fly_summary", {}).get(f"step_latency_p{q}_s"))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m groundstation.bench.e2e [--json] ...`` (``groundstation bench`` calls
    :func:`bench_end_to_end` itself)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--calibration", default=None)
    p.add_argument("--ticks", type=int, default=1000)
    p.add_argument("--rates", default="30,60,120", help="control rates, Hz, comma-separated")
    p.add_argument("--tick-sources", default="mocap,clock")
    p.add_argument("--controller", default="tube-mpc")
    rt = p.add_mutually_exclusive_group()
    rt.add_argument("--realtime", dest="realtime", action="store_true", default=None)
    rt.add_argument("--no-realtime", dest="realtime", action="store_false")
    p.add_argument(
        "--priority",
        type=int,
        default=DEFAULT_PRIORITY,
        help=f"SCHED_FIFO priority of the mock and fly (default {DEFAULT_PRIORITY}, as fly "
        "--realtime; above another flight's on a shared machine, so as not to compete with it)",
    )
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--trace",
        type=Path,
        default=None,
        metavar="FILE",
        help="write each flight's per-tick times (deadline, pose published/arrived/handled, "
        "tick start, sent) and what each missed tick lined up with (garbage collections, log "
        "flushes, gaps in the mock's poses, stalls of the machine) to FILE (JSON)",
    )
    args = p.parse_args(argv)
    result = bench_end_to_end(
        calibration=args.calibration,
        ticks=args.ticks,
        rates_hz=[float(x) for x in args.rates.split(",")],
        tick_sources=args.tick_sources.split(","),
        controller=args.controller,
        realtime=args.realtime,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
        trace=args.trace,
        priority=args.priority,
    )
    print(json.dumps(result, indent=2) if args.json else format_end_to_end(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
