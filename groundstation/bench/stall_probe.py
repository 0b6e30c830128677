"""Stalls below our code: a process pinned to one CPU that wakes every ``period`` on an absolute
grid at a SCHED_FIFO priority above the flight's, and records every wake-up later than
``threshold``.

Nothing of ours can delay it (no GIL shared with the ground station or the mock, no garbage to
collect: the collector is off and the loop allocates almost nothing, at a priority above every
thread of ours), so a late wake-up is the kernel or the hypervisor not running this CPU: a vCPU
descheduled by the host (steal time), interrupts, or RT throttling. With one probe per CPU, a
stall seen on both at once is the whole VM stopped. The CPU's steal time (``/proc/stat``, in
clock ticks) is read around each late wake-up.

``python -m groundstation.bench.stall_probe --cpu N --priority P --out FILE``: runs until SIGTERM
or SIGINT, then writes FILE (JSON): ``{"cpu", "wakeups", "period_s", "late": [[t_s, late_s,
steal_ticks], ...]}`` (``t_s``: the wake-up's grid time, CLOCK_MONOTONIC as the flight's logs;
``steal_ticks``: the CPU's steal time gained since the previous read, at most ~10 ms earlier).

``--watch-rt`` instead (normal priority, any CPU): every ``period`` the user processes under
SCHED_FIFO or SCHED_RR, ``{"rt_processes": [[t_s, pid, priority, command], ...]}``: other
flights on a shared machine compete with ours at the same priority, and FIFO threads of equal
priority do not preempt each other.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import signal
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

STEAL_READ_EVERY = 10
"""Wake-ups between two reads of the CPU's steal time (the baseline of a late wake-up's)."""


class _StopOnSignal:
    """Whether SIGTERM or SIGINT came (its handlers installed on construction): what ends a
    probe's loop, which then writes its file."""

    def __init__(self) -> None:
        self.requested = False
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, _sig: int, _frame: object) -> None:
        self.requested = True


def cpu_steal_ticks(cpu: int) -> int | None:
    """Steal time of ``cpu`` so far, clock ticks (``/proc/stat``; None if not there)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/stat").read_text().splitlines():
            if line.startswith(f"cpu{cpu} "):
                fields = line.split()
                return int(fields[8]) if len(fields) > 8 else None
    return None


def probe(cpu: int, priority: int, period_s: float, threshold_s: float) -> dict[str, Any]:
    """Wake every ``period_s`` on ``cpu`` until SIGTERM/SIGINT; the late wake-ups."""
    stop = _StopOnSignal()
    os.sched_setaffinity(0, {cpu})
    if priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    gc.disable()
    late: list[list[float]] = []
    wakeups = 0
    steal_before = cpu_steal_ticks(cpu)
    t_next = time.monotonic() + period_s
    while not stop.requested:
        delay = t_next - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        now = time.monotonic()
        wakeups += 1
        lateness = now - t_next
        if lateness > threshold_s:
            steal = cpu_steal_ticks(cpu)
            gained = (
                float(steal - steal_before)
                if steal is not None and steal_before is not None
                else -1.0
            )
            late.append([t_next, lateness, gained])
            steal_before = steal
        elif wakeups % STEAL_READ_EVERY == 0:
            steal_before = cpu_steal_ticks(cpu)
        # The next grid point after now: a stall is counted once, not as a burst of late ones.
        t_next += period_s * max(1, int((now - t_next) / period_s) + 1)
    return {
        "cpu": cpu,
        "priority": priority,
        "period_s": period_s,
        "wakeups": wakeups,
        "threshold_s": threshold_s,
        "late": late,
    }


def rt_processes() -> list[tuple[int, int, str]]:
    """(pid, priority, command line) of the user processes under SCHED_FIFO or SCHED_RR now
    (kernel threads, which have no command line, left out)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            stat = Path(f"/proc/{entry}/stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()
            policy, prio = int(fields[38]), int(fields[37])
            if policy in (os.SCHED_FIFO, os.SCHED_RR):
                cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").strip()
                if cmd:
                    found.append((int(entry), prio, cmd.decode(errors="replace")[:200]))
    return found


def watch_rt(period_s: float) -> dict[str, Any]:
    """Every ``period_s`` until SIGTERM/SIGINT: the RT user processes (see :func:`rt_processes`),
    each process once per sample."""
    stop = _StopOnSignal()
    seen: list[list[Any]] = []
    while not stop.requested:
        now = time.monotonic()
        seen += [[now, pid, prio, cmd] for pid, prio, cmd in rt_processes()]
        time.sleep(period_s)
    return {"rt_processes": seen}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--cpu", type=int, default=None, help="the CPU to probe")
    p.add_argument("--watch-rt", action="store_true", help="list RT processes instead")
    p.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0: normal)")
    p.add_argument("--period-ms", type=float, default=1.0)
    p.add_argument("--threshold-ms", type=float, default=2.0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.watch_rt:
        args.out.write_text(json.dumps(watch_rt(1e-3 * args.period_ms)))
        return 0
    if args.cpu is None:
        p.error("--cpu is needed (or --watch-rt)")
    result = probe(args.cpu, args.priority, 1e-3 * args.period_ms, 1e-3 * args.threshold_ms)
    args.out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
