"""Vehicle-count bench: how many vehicles one machine flies at 30 Hz against the mock.

For each N (1, 2, 4, 6, 8, 10 by default) a hover formation mission of N vehicles (a row 1 m
apart at 1 m height, :func:`hover_formation_text`) is written to a temporary directory and flown
by one fleet ground station (``groundstation fly``, a subprocess) against ``groundstation mock
--formation`` (another subprocess: N PX4 look-alikes and N rigid bodies, one zenoh session), each
on its own block of free ports (PX4 SITL's instance convention from a free base). From the
flight's log, over every vehicle's trial ticks:

* **step latency**: ``/<vehicle>/control/diagnostics`` ``step_latency_s`` (the tick's estimate ->
  setpoint computation, wall clock), p50/p99/max over all vehicles' ticks together;
* **compute**: ``fly``'s own p99 of the controller's compute per vehicle (the worst vehicle's):
  the step latency beyond it is waiting in the one loop behind the other vehicles' ticks (every
  body's pose of a mocap frame arrives at once);
* **missed ticks**: deadlines without a tick (gaps longer than 1.5 periods in each vehicle's
  trial ticks, summed), and ``fly``'s own count where its summary gives one.

The verdict is the largest N with step p99 <= 5 ms and no missed tick (issue 15: goal 10). With
``realtime`` (root or CAP_SYS_NICE) both processes run under SCHED_FIFO as a lab would run them.
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.figures import (
    ms_or_none,
    percentile_or_none,
    periods_skipped,
    trial_window,
)
from groundstation.bench.proc_watch import file_tail, json_summary, wait_for_text
from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.core.formation import MAX_VEHICLES
from groundstation.edges.mcap_log import read_log
from groundstation.edges.ports import free_port
from groundstation.edges.realtime import realtime_permitted
from groundstation.errors import BenchError, UsageError

Progress = Callable[[str], None]

VEHICLE_COUNTS = (1, 2, 4, 6, 8, 10)
"""The N flown by default."""
STEP_P99_LIMIT_S = 0.005
"""Issue 15's bound on the step latency p99 (with no missed tick)."""
SPACING_M = 1.0
"""Distance between neighbours in the hover row, m (the formation's minimum is 0.8 m)."""


def hover_formation_text(name: str, count: int, rate_hz: float, duration_s: float) -> str:
    """A formation of ``count`` vehicles hovering in a row along x, ``SPACING_M`` apart, centred
    on (0, 0, 1) m, for a ``duration_s`` trial; no simulated disturbance; a geofence around the
    row."""
    half_x = 0.5 * (count - 1) * SPACING_M + 1.0
    vehicles = "".join(
        f'\n[[formation.vehicle]]\nname = "quad{i + 1}"\n'
        f"offset_m = [{(i - 0.5 * (count - 1)) * SPACING_M:.3f}, 0.0, 0.0]\n"
        for i in range(count)
    )
    return f"""[mission]
name = "{name}"
kind = "fan"
rate_hz = {rate_hz}
yaw_deg = 0.0
duration_s = {duration_s}

[geofence]
min_m = [{-half_x:.3f}, -1.8, 0.0]
max_m = [{half_x:.3f}, 1.8, 2.0]

[disturbance]
paper_sigma = false

[fan]
hover_m = [0.0, 0.0, 1.0]

[formation]
min_separation_m = 0.8
on_failsafe = "land"
hold_timeout_s = 10.0
{vehicles}"""


def free_port_block(
    count: int, *, kind: int = socket.SOCK_DGRAM, within: range = range(20000, 60000)
) -> int:
    """A base port whose ``count`` consecutive ports on 127.0.0.1 are all free now, the block
    inside ``within`` (callers running side by side pass disjoint ranges)."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(within.start, within.stop - count + 1)
        socks: list[socket.socket] = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise BenchError(f"no block of {count} free ports found")


def _text_ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


@contextlib.contextmanager
def _process(cmd: Sequence[str], log_file: Path) -> Iterator[subprocess.Popen[bytes]]:
    with log_file.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(10.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def vehicle_figures(log_path: Path, names: Sequence[str | None], rate_hz: float) -> dict[str, Any]:
    """Step latencies and missed ticks over each vehicle's trial ticks in a fleet log (a name
    None: a single-vehicle log, channels un-prefixed)."""
    log = read_log(log_path)
    period = 1.0 / rate_hz
    latencies: list[float] = []
    per_vehicle: dict[str, dict[str, Any]] = {}
    for name in names:
        prefix = "" if name is None else f"/{name}"
        window = trial_window(log.topic(f"{prefix}/events"), log.end_t_s)
        if window is None:
            raise BenchError(f"{log_path}: {name} never started its trial")
        t0, t1 = window
        diags = [d for d in log.topic(f"{prefix}/control/diagnostics") if t0 <= d["t_s"] <= t1]
        lat = [float(d["step_latency_s"]) for d in diags if d.get("step_latency_s") is not None]
        missed = periods_skipped([d["t_s"] for d in diags], period)
        latencies += lat
        per_vehicle[name or "vehicle"] = {
            "trial_ticks": len(diags),
            "missed_ticks": missed,
            "step_p99_ms": ms_or_none(percentile_or_none(lat, 99)),
        }
    return {
        "ticks": len(latencies),
        "step_p50_ms": ms_or_none(percentile_or_none(latencies, 50)),
        "step_p99_ms": ms_or_none(percentile_or_none(latencies, 99)),
        "step_max_ms": ms_or_none(max(latencies)) if latencies else None,
        "missed_ticks": sum(v["missed_ticks"] for v in per_vehicle.values()),
        "per_vehicle": per_vehicle,
    }


def hover_single_text(name: str, rate_hz: float, duration_s: float) -> str:
    """The one-vehicle case (a formation has at least two): the same hover at (0, 0, 1) m."""
    text = hover_formation_text(name, 2, rate_hz, duration_s)
    return text[: text.index("[formation]")]


def fly_fleet_once(
    count: int,
    *,
    work: Path,
    calibration: Path | None,
    controller: str,
    rate_hz: float,
    duration_s: float,
    realtime: bool,
) -> dict[str, Any]:
    """One flight of ``count`` vehicles: the mock and ``fly`` as subprocesses; its figures."""
    name = f"bench_fleet_{count}"
    run_dir = work / name
    cal_dir = make_calibration_dir(
        run_dir / "calibration", zenoh_port=free_port(socket.SOCK_STREAM), source=calibration
    )
    mission = run_dir / f"{name}.toml"
    if count == 1:
        mission.write_text(hover_single_text(name, rate_hz, duration_s))
        names: tuple[str | None, ...] = (None,)
        layout = ["--start", "0,0,0"]
    else:
        mission.write_text(hover_formation_text(name, count, rate_hz, duration_s))
        names = tuple(f"quad{i + 1}" for i in range(count))
        layout = ["--formation", str(mission)]
    gs_base, mock_base = free_port_block(count), free_port_block(count)
    rt = ["--realtime"] if realtime else []
    mock_cmd = [
        sys.executable, "-m", "groundstation", "mock", *layout,
        "--calibration", str(cal_dir), "--ports", f"{mock_base}:{gs_base}",
        "--control-port", "-1", "--ekf2-fusion-delay", "3", "--ev-alignment", "1", *rt,
    ]  # fmt: skip
    log_path = run_dir / f"{name}.mcap"
    fly_cmd = [
        sys.executable, "-m", "groundstation", "fly", str(mission),
        "--controller", controller, "--calibration", str(cal_dir),
        "--vehicle", f"udpin://127.0.0.1:{gs_base}", "--log", str(log_path),
        "--json", "--no-dashboard", *rt,
    ]  # fmt: skip
    timeout_s = duration_s + 120.0
    with _process(mock_cmd, run_dir / "mock.out") as mock:
        wait_for_text(run_dir / "mock.out", "groundstation mock:", mock, "the mock", 90.0)
        fly_out = run_dir / "fly.out"
        with _process(fly_cmd, fly_out) as fly:
            try:
                code = fly.wait(timeout_s)
            except subprocess.TimeoutExpired:
                raise BenchError(
                    f"{name}: fly did not finish in {timeout_s:.0f} s:\n{file_tail(fly_out)}"
                ) from None
    text = fly_out.read_text(errors="replace")
    if code not in (0, 2) or not log_path.exists():
        raise BenchError(f"{name}: fly exited {code}:\n{file_tail(fly_out)}")
    summary = json_summary(text)
    figures = vehicle_figures(log_path, names, rate_hz)
    timing = summary.get("vehicles") or {"": summary}
    computes = [t["compute_p99_s"] for t in timing.values() if t.get("compute_p99_s") is not None]
    figures.update(
        vehicles=count,
        exit_code=code,
        fly_missed_ticks=sum(int(t.get("missed_ticks") or 0) for t in timing.values()),
        # The controller's own compute (fly's figure): what the step latency is beyond, it
        # waited for the loop (the other vehicles' ticks on the same poses).
        compute_p99_ms_worst_vehicle=ms_or_none(max(computes)) if computes else None,
    )
    return figures


def bench_vehicle_count(
    *,
    counts: Sequence[int] = VEHICLE_COUNTS,
    repeats: int = 1,
    calibration: str | None = None,
    controller: str = "tube-mpc",
    rate_hz: float = 30.0,
    duration_s: float = 20.0,
    realtime: bool | None = None,
    work: Path,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly each N in ``counts``, ``repeats`` rounds (every N once a round, so a spell of load
    on the shared machine does not fall on one N); per N the medians over the rounds of the
    latency figures, the missed ticks summed, and the largest N within the bound."""
    rt = realtime_permitted() if realtime is None else realtime
    cal = Path(calibration) if calibration is not None else None
    flights: dict[int, list[dict[str, Any]]] = {n: [] for n in counts}
    load_at_start = os.getloadavg()[0]
    for k in range(repeats):
        for n in counts:
            if progress is not None:
                progress(
                    f"bench vehicles: {n} vehicle{'s' if n > 1 else ''}, {duration_s:g} s hover "
                    f"(round {k + 1} of {repeats})"
                )
            flights[n].append(
                fly_fleet_once(
                    n,
                    work=work / f"round{k + 1}",
                    calibration=cal,
                    controller=controller,
                    rate_hz=rate_hz,
                    duration_s=duration_s,
                    realtime=rt,
                )
            )
    runs = [_combined(n, flights[n]) for n in counts]
    ok = [r["vehicles"] for r in runs if r["within_bound"]]
    return {
        "rate_hz": rate_hz,
        "controller": controller,
        "trial_s": duration_s,
        "repeats": repeats,
        "realtime": rt,
        "cpus": os.cpu_count(),
        "load_average_1min_at_start": load_at_start,
        "load_average_1min_at_end": os.getloadavg()[0],
        "step_p99_limit_ms": 1e3 * STEP_P99_LIMIT_S,
        "runs": runs,
        "counts_within_bound": ok,
        "max_vehicles_within_bound": max(ok) if ok else None,
    }


def _median(values: Sequence[float | None]) -> float | None:
    xs = [v for v in values if v is not None]
    return float(np.median(xs)) if xs else None


def _combined(count: int, flights: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One N over its flights: medians of p50/p99/compute, the worst max, missed ticks summed."""
    run = {
        "vehicles": count,
        "flights": len(flights),
        "ticks": sum(f["ticks"] for f in flights),
        "step_p50_ms": _median([f["step_p50_ms"] for f in flights]),
        "step_p99_ms": _median([f["step_p99_ms"] for f in flights]),
        "step_p99_ms_each": [f["step_p99_ms"] for f in flights],
        "step_max_ms": max((f["step_max_ms"] or 0.0) for f in flights),
        "compute_p99_ms_worst_vehicle": _median(
            [f["compute_p99_ms_worst_vehicle"] for f in flights]
        ),
        "missed_ticks": sum(f["missed_ticks"] for f in flights),
        "fly_missed_ticks": sum(f["fly_missed_ticks"] for f in flights),
        "exit_codes": [f["exit_code"] for f in flights],
        "per_flight": list(flights),
    }
    run["within_bound"] = within_bound(run)
    return run


def within_bound(run: dict[str, Any]) -> bool:
    """Step p99 <= 5 ms and no missed tick (in the trials, nor by ``fly``'s own count)."""
    p99 = run["step_p99_ms"]
    return (
        p99 is not None
        and p99 <= 1e3 * STEP_P99_LIMIT_S
        and run["missed_ticks"] == 0
        and run["fly_missed_ticks"] == 0
    )


def format_vehicle_count(f: dict[str, Any]) -> str:
    """The section as text: one line per N, then the verdict."""
    lines = [
        f"vehicles at {f['rate_hz']:g} Hz ({f['controller']}, {f['trial_s']:g} s hover, "
        f"{f['repeats']} flight{'s' if f['repeats'] > 1 else ''} per N (medians), "
        f"realtime {'on' if f['realtime'] else 'off'}, {f['cpus']} CPUs, load "
        f"{f['load_average_1min_at_start']:.1f} -> {f['load_average_1min_at_end']:.1f}):"
    ]
    for r in f["runs"]:
        lines.append(
            f"  N={r['vehicles']:2d}: step p50 {r['step_p50_ms']:.3f} ms  p99 "
            f"{r['step_p99_ms']:.3f} ms  max {r['step_max_ms']:.2f} ms over {r['ticks']} ticks "
            f"(compute p99 {_text_ms(r.get('compute_p99_ms_worst_vehicle'))} ms), "
            f"missed {r['missed_ticks']} in trials ({r['fly_missed_ticks']} whole flight), "
            f"exit {','.join(map(str, r['exit_codes']))}"
            f"{'' if r['within_bound'] else '  (over the bound)'}"
        )
    best = f["max_vehicles_within_bound"]
    lines.append(
        f"  largest N with step p99 <= {f['step_p99_limit_ms']:g} ms and no missed tick: "
        f"{best if best is not None else 'none'}"
    )
    return "\n".join(lines)


def parse_counts(text: str) -> tuple[int, ...]:
    """``--vehicle-counts``: a comma list of fleet sizes, each 1..10 (UsageError otherwise)."""
    try:
        counts = tuple(int(c) for c in text.split(","))
    except ValueError:
        raise UsageError(f"--vehicle-counts {text!r}: must be a comma list of integers") from None
    if not counts or not all(1 <= n <= MAX_VEHICLES for n in counts):
        raise UsageError(f"--vehicle-counts {text!r}: each must be in 1..{MAX_VEHICLES}")
    return counts
