"""How fast a log is read: ``load_log`` of a 60 s circle (LQR) written by the fast sim.

Four figures, each the median and p99 over ``reads`` reads: ``load_log`` alone (the file read,
every CRC checked, the messages parsed by the ``mcap`` library; JSON not yet decoded), the same
with every topic's JSON decoded and every field built, ``analyze_log`` (what
``groundstation analyze`` does per log), and ``load_log`` of the same log cut short (its summary
gone, as a killed writer leaves it).
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from groundstation.analysis.arrays import load_log
from groundstation.analysis.trial import analyze_log
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.sim.fast_sim import SimSetup, run_sim


def _decode_all(path: Path) -> None:
    log = load_log(path)
    for topic in log:
        ch = log[topic]
        for name in ch.names:
            ch[name]


def _timed(fn: Callable[[Path], object], path: Path, reads: int) -> dict[str, float]:
    times = []
    for _ in range(reads):
        t0 = time.perf_counter()
        fn(path)
        times.append(time.perf_counter() - t0)
    times.sort()
    return {
        "median_ms": 1e3 * statistics.median(times),
        "p99_ms": 1e3 * times[min(len(times) - 1, round(0.99 * (len(times) - 1)))],
    }


def bench_log_read(reads: int, calibration: str | None) -> dict[str, Any]:
    """Read times of one 60 s circle log (see the module)."""
    mission = dataclasses.replace(load_mission(Path("missions/circle.toml")), duration_s=60.0)
    cal = load_calibration(calibration)
    setup = SimSetup(
        mission=mission, controller="lqr", seed=0, params=cal.params, controllers=cal.controllers
    )
    with tempfile.TemporaryDirectory(prefix="gs-bench-log-") as tmp:
        path = Path(tmp) / "circle.mcap"
        run_sim(setup, path)
        log = load_log(path)
        out: dict[str, Any] = {
            "log": "circle (60 s), lqr",
            "bytes": path.stat().st_size,
            "messages": sum(len(log[t]) for t in log),
            "reads": reads,
        }
        out["load_log"] = _timed(load_log, path, reads)
        out["load_log_all_fields"] = _timed(_decode_all, path, reads)
        out["analyze_log"] = _timed(analyze_log, path, reads)
        cut = Path(tmp) / "cut.mcap"
        data = path.read_bytes()
        cut.write_bytes(data[: data.rindex(b"/mocap/")])  # inside the summary's channels
        if load_log(cut).complete:
            raise RuntimeError(f"{cut}: reads complete although cut short")
        out["load_log_cut"] = _timed(load_log, cut, reads)
    return out


def format_log_read(r: dict[str, Any]) -> str:
    """A few human-readable lines of :func:`bench_log_read`'s result."""
    lines = [f"log read, {r['log']}: {r['bytes'] / 1e6:.1f} MB, {r['messages']} messages:"]
    for key, label in (
        ("load_log", "load_log"),
        ("load_log_all_fields", "load_log + every field"),
        ("analyze_log", "analyze_log"),
        ("load_log_cut", "load_log, cut short"),
    ):
        f = r[key]
        lines.append(
            f"  {label:<22} median {f['median_ms']:.1f} ms  p99 {f['p99_ms']:.1f} ms"
            f" ({r['reads']} reads)"
        )
    return "\n".join(lines)
