"""What the load and soak bench reads of a process from outside: CPU hogs it starts and always
kills, and ``/proc`` samples (resident memory, threads, descriptors, the kernel's socket queues),
with the least-squares memory slope (:mod:`groundstation.bench.soak`)."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.edges.realtime import to_normal_priority
from groundstation.errors import BenchError

HOG_ARGV = (sys.executable, "-c", "while True: pass")
"""One CPU hog: a busy loop at normal priority."""


@contextlib.contextmanager
def cpu_hogs(n: int, argv: Sequence[str] = HOG_ARGV) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``n`` hog processes at normal priority for the body of the ``with``; always killed and
    reaped on the way out (an exception, a cancellation, Ctrl-C)."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(n):
            procs.append(
                subprocess.Popen(
                    list(argv),
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    preexec_fn=to_normal_priority,
                )
            )
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for p in procs:
            p.wait()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of process ``pid`` so far, s (None if it is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # Fields after the command name (which may hold spaces): utime and stime are 14 and 15.
    fields = stat[stat.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_status(pid: int) -> dict[str, int] | None:
    """VmRSS and VmHWM (kB) and Threads of process ``pid`` (None if it is gone)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    out: dict[str, int] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM", "Threads"):
            out[key] = int(value.split()[0])
    return out


def children(pid: int) -> list[int]:
    """Direct children of process ``pid`` (all its threads')."""
    out: list[int] = []
    with contextlib.suppress(OSError):
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError):
                out += [
                    int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()
                ]
    return out


def socket_inodes(pid: int) -> set[int]:
    """Inodes of the sockets process ``pid`` holds open."""
    out: set[int] = set()
    with contextlib.suppress(OSError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    out.add(int(target[8:-1]))
    return out


def parse_proc_net(text: str, inodes: set[int]) -> tuple[int, int]:
    """Sum of (tx_queue, rx_queue) bytes over the rows of a /proc/net/{udp,tcp}[6] table whose
    socket inode is in ``inodes``."""
    tx = rx = 0
    for line in text.splitlines()[1:]:
        f = line.split()
        if len(f) < 10 or int(f[9]) not in inodes:
            continue
        tx_hex, rx_hex = f[4].split(":")
        tx += int(tx_hex, 16)
        rx += int(rx_hex, 16)
    return tx, rx


def socket_queues(pid: int) -> dict[str, int]:
    """Bytes waiting in the kernel's queues of process ``pid``'s UDP and TCP sockets."""
    inodes = socket_inodes(pid)
    out = {"udp_rx_bytes": 0, "udp_tx_bytes": 0, "tcp_rx_bytes": 0, "tcp_tx_bytes": 0}
    for proto in ("udp", "tcp"):
        for table in (proto, proto + "6"):
            try:
                text = Path(f"/proc/net/{table}").read_text()
            except OSError:
                continue
            tx, rx = parse_proc_net(text, inodes)
            out[f"{proto}_tx_bytes"] += tx
            out[f"{proto}_rx_bytes"] += rx
    return out


@dataclass(frozen=True)
class ProcSample:
    """One look at ``fly`` and the mock from outside."""

    t_s: float
    """CLOCK_MONOTONIC (the log's clock), s."""
    fly_rss_kb: int
    """``fly``'s resident memory (VmRSS), kB."""
    fly_threads: int
    """``fly``'s threads."""
    fly_fds: int
    """``fly``'s open file descriptors."""
    dashboard_rss_kb: int
    """Resident memory of ``fly``'s children (the dashboard process), kB."""
    mock_rss_kb: int
    """This process's resident memory (the mock vehicle and the bench), kB."""
    fly_socket_rx_bytes: int
    """Bytes waiting in the receive queues of ``fly``'s UDP and TCP sockets."""
    fly_socket_tx_bytes: int
    """Bytes waiting in the send queues of ``fly``'s UDP and TCP sockets."""
    mock_socket_rx_bytes: int
    """Bytes waiting in the receive queues of this process's sockets (the mock's)."""
    log_bytes: int
    """Size of ``fly``'s log file, bytes."""


def sample(fly_pid: int, log_path: Path) -> ProcSample | None:
    """One :class:`ProcSample` (None once ``fly`` is gone)."""
    st = proc_status(fly_pid)
    me = proc_status(os.getpid())
    if st is None or me is None:
        return None
    try:
        fds = len(os.listdir(f"/proc/{fly_pid}/fd"))
    except OSError:
        return None
    dash = sum((proc_status(c) or {}).get("VmRSS", 0) for c in children(fly_pid))
    q = socket_queues(fly_pid)
    mq = socket_queues(os.getpid())
    try:
        log_bytes = log_path.stat().st_size
    except OSError:
        log_bytes = 0
    return ProcSample(
        t_s=time.monotonic(),
        fly_rss_kb=st.get("VmRSS", 0),
        fly_threads=st.get("Threads", 0),
        fly_fds=fds,
        dashboard_rss_kb=dash,
        mock_rss_kb=me.get("VmRSS", 0),
        fly_socket_rx_bytes=q["udp_rx_bytes"] + q["tcp_rx_bytes"],
        fly_socket_tx_bytes=q["udp_tx_bytes"] + q["tcp_tx_bytes"],
        mock_socket_rx_bytes=mq["udp_rx_bytes"] + mq["tcp_rx_bytes"],
        log_bytes=log_bytes,
    )


def least_squares_slope(t_s: Sequence[float], y: Sequence[float]) -> float | None:
    """Slope of the least-squares line through (t, y), y per s (None for < 2 distinct times)."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(y, dtype=float)
    if t.size < 2 or float(np.ptp(t)) == 0.0:
        return None
    tc = t - t.mean()
    return float(np.dot(tc, v - v.mean()) / np.dot(tc, tc))


def rss_slope_mb_per_10min(
    t_s: Sequence[float], rss_kb: Sequence[float], t_from_s: float, t_to_s: float
) -> float | None:
    """Memory growth over the second half of [t_from_s, t_to_s]: the least-squares slope of
    the samples in it, MB (1e6 bytes) per 10 minutes (None with fewer than 2 samples there)."""
    mid = 0.5 * (t_from_s + t_to_s)
    pts = [(t, r) for t, r in zip(t_s, rss_kb, strict=True) if mid <= t <= t_to_s]
    slope_kb_per_s = least_squares_slope([p[0] for p in pts], [p[1] for p in pts])
    return None if slope_kb_per_s is None else slope_kb_per_s * 1024.0 * 600.0 / 1e6


def file_tail(path: Path, lines: int = 12) -> str:
    """The last ``lines`` lines of a process's output file ('' if it has none yet)."""
    text = path.read_text(errors="replace") if path.exists() else ""
    return "\n".join(text.strip().splitlines()[-lines:])


def wait_for_text(
    path: Path, text: str, proc: subprocess.Popen[bytes], what: str, timeout_s: float
) -> None:
    """Wait until ``proc``'s output file ``path`` holds ``text`` (its start-up line); BenchError
    with the output's tail if it exits first or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise BenchError(f"{what} exited {proc.returncode} at start:\n{file_tail(path)}")
        time.sleep(0.1)
    raise BenchError(f"{what} did not come up in {timeout_s:.0f} s:\n{file_tail(path)}")


def json_summary(text: str) -> dict[str, Any]:
    """``fly --json``'s summary: the last JSON object starting a line of its output (progress
    lines around it left out); {} without one."""
    decoder = json.JSONDecoder()
    found: dict[str, Any] = {}
    for i, c in enumerate(text):
        if c == "{" and (i == 0 or text[i - 1] == "\n"):
            with contextlib.suppress(json.JSONDecodeError):
                obj, _ = decoder.raw_decode(text[i:])
                if isinstance(obj, dict):
                    found = obj
    return found
