"""``groundstation bench --only router``: pose publish -> setpoint latency through the zenoh
router across network namespaces, against the same flight peer to peer on loopback.

**Latency** (:func:`trial_latencies_ms`, the one definition the namespace end-to-end test
tests/e2e/test_router_netns.py bounds too): per setpoint of the trial, from fly's log, the pose's
age at arrival in fly (its ``latency_s``: arrival minus source time on the UNIX clock, the one
clock every namespace shares, less the mock's emulated exposure latency) plus arrival -> setpoint
sent (monotonic). That is the mock's publish -> the setpoint on the wire to the vehicle.

**Flights** (each a circle of ``trial_s`` at 30 Hz against the mock, fly with ``--no-dashboard``):

* ``router``: the lab topology of :mod:`groundstation.bench.netns`: the mock (vehicle and mocap
  publisher) in a ``mocap`` namespace, fly in a ``gs`` namespace, ``groundstation router`` in a
  ``router`` namespace that forwards nothing; zenoh only through the router (both ends clients
  of it; its sessions are checked), MAVLink over the radio link. The router's CPU time per
  second of fly's flight is read from ``/proc``.
* ``loopback``: mock and fly in one namespace of their own (loopback only), zenoh peer to peer
  (the repository's calibration: fly listens, the mock's publisher connects), no router.

The two alternate (router, loopback, router, ...) ``repeats`` times each, since the machine is
shared; each figure is the median over a kind's runs, with the spread (min..max) beside it. With
``realtime`` (root or CAP_SYS_NICE) the router, the mock and fly run under SCHED_FIFO, as in the
test.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.e2e_flight import bench_mission_text
from groundstation.bench.figures import trial_window
from groundstation.bench.netns import (
    LINKS,
    RADIO,
    ROUTER_PORT,
    Hosts,
    lab_hosts,
    netns_unavailable,
    router_calibration,
)
from groundstation.bench.proc_watch import cpu_seconds, file_tail, json_summary, wait_for_text
from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.edges.mcap_log import read_log
from groundstation.edges.realtime import (
    DEFAULT_PRIORITY,
    realtime_permitted,
    set_policy_all_threads,
)
from groundstation.errors import BenchError, UsageError
from groundstation.mock.service import MockMocapConfig

Progress = Callable[[str], None]

KINDS = ("router", "loopback")
MAVLINK_GS_PORT = 14540
MAVLINK_VEHICLE_PORT = 14580
CONTROLLER = "lqr"
"""The namespace test's controller."""
PERCENTILES = (50, 90, 99)
RATE_HZ = 30.0
"""The circle's control rate, Hz."""


# ------------------------------------------------------------------------- the latency (pure)


def trial_latencies_ms(
    events: Iterable[Mapping[str, Any]],
    poses: Iterable[Mapping[str, Any]],
    diagnostics: Iterable[Mapping[str, Any]],
    end_t_s: float | None,
    mock_latency_s: float,
) -> tuple[list[float], list[float]]:
    """(publish -> setpoint sent, publish -> arrival in fly) per trial setpoint, ms.

    ``events`` are fly's ``/events`` (the trial from ``trial_start`` to ``trial_end``, or to
    ``end_t_s`` without an end), ``poses`` its logged mocap poses (``seq``, ``latency_s``,
    ``arrival_t_s``), ``diagnostics`` its ``/control/diagnostics`` (``t_s``, ``pose_seq``,
    ``sent_t_s``); a setpoint whose pose was not logged is left out. BenchError without a
    ``trial_start``."""
    window = trial_window(events, end_t_s)
    if window is None:
        raise BenchError("the log has no trial_start: the trial was never flown")
    t0, t1 = window
    by_seq = {int(m["seq"]): m for m in poses if m.get("seq") is not None}
    e2e, hop = [], []
    for d in diagnostics:
        seq = d.get("pose_seq")
        if not (t0 <= d["t_s"] <= t1) or seq is None or int(seq) not in by_seq:
            continue
        pose = by_seq[int(seq)]
        publish_to_arrival_s = pose["latency_s"] - mock_latency_s
        hop.append(1e3 * publish_to_arrival_s)
        e2e.append(1e3 * (publish_to_arrival_s + d["sent_t_s"] - pose["arrival_t_s"]))
    return e2e, hop


def log_latencies_ms(log_path: Path, mock_latency_s: float) -> tuple[list[float], list[float]]:
    """:func:`trial_latencies_ms` of a single-vehicle fly log."""
    log = read_log(log_path)
    poses = [
        m
        for topic in log.topics
        if topic.startswith("/mocap/") and topic.endswith("/pose")
        for m in log.topic(topic)
    ]
    return trial_latencies_ms(
        log.topic("/events"), poses, log.topic("/control/diagnostics"), log.end_t_s,
        mock_latency_s,
    )  # fmt: skip


def distribution_ms(xs: Sequence[float]) -> dict[str, Any]:
    """Count, p50/p90/p99 (numpy's linear interpolation) and max of latencies in ms."""
    if not xs:
        raise BenchError("no setpoint with a logged pose in the trial")
    a = np.asarray(xs, dtype=float)
    out: dict[str, Any] = {"samples": int(a.size)}
    for q in PERCENTILES:
        out[f"p{q}_ms"] = float(np.percentile(a, q))
    out["max_ms"] = float(a.max())
    return out


def spread(values: Sequence[float]) -> dict[str, float]:
    """Median, min and max of one figure over runs."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


FIGURES = ("p50_ms", "p90_ms", "p99_ms", "max_ms")


def combine_runs(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One kind's runs: per figure (publish -> setpoint, and publish -> arrival p50/p99) the
    median over runs with min..max; the router's CPU likewise where measured."""
    out: dict[str, Any] = {
        "runs": len(runs),
        "samples": sum(r["e2e"]["samples"] for r in runs),
        "e2e": {k: spread([r["e2e"][k] for r in runs]) for k in FIGURES},
        "publish_to_arrival": {
            k: spread([r["publish_to_arrival"][k] for r in runs]) for k in ("p50_ms", "p99_ms")
        },
    }
    missed = [r["missed_ticks"] for r in runs if r.get("missed_ticks") is not None]
    out["fly_missed_ticks"] = sum(missed) if missed else None
    cpu = [r["router_cpu_ms_per_s"] for r in runs if r.get("router_cpu_ms_per_s") is not None]
    if cpu:
        out["router_cpu_ms_per_s"] = spread(cpu)
    return out


def compare(router: Sequence[Mapping[str, Any]], loop: Sequence[Mapping[str, Any]]) -> dict:
    """Both kinds combined and the ratio router / loopback of the median p50s (and p99s)."""
    r, lo = combine_runs(router), combine_runs(loop)
    return {
        "router": r,
        "loopback": lo,
        "ratio_p50_router_over_loopback": r["e2e"]["p50_ms"]["median"]
        / lo["e2e"]["p50_ms"]["median"],
        "ratio_p99_router_over_loopback": r["e2e"]["p99_ms"]["median"]
        / lo["e2e"]["p99_ms"]["median"],
    }


# ------------------------------------------------------------------------------- the flights


def circle_text(trial_s: float, rate_hz: float = RATE_HZ) -> str:
    """A circle (r 0.8 m at 1 m, 0.5 m/s) whose trial lasts ``trial_s`` (laps to fit), then the
    loader's 2 s hover; no simulated disturbance."""
    radius_m, speed_mps, ramp_s, start_s = 0.8, 0.5, 2.0, 0.5
    laps = (trial_s - start_s - 2.0 * ramp_s) * (speed_mps / radius_m) / (2.0 * np.pi)
    return bench_mission_text(
        "bench_router_circle",
        "circle",
        rate_hz,
        f"""[circle]
center_m = [0.0, 0.0]
radius_m = {radius_m}
height_m = 1.0
speed_mps = {speed_mps}
laps = {laps:.6f}
ramp_s = {ramp_s}
start_s = {start_s}
""",
    )


def _gs(*args: str) -> list[str]:
    return [sys.executable, "-m", "groundstation", *args]


def _stop(p: subprocess.Popen[bytes], what: str, err: Path) -> None:
    p.send_signal(signal.SIGINT)  # a clean exit with its JSON
    try:
        code = p.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        p.kill()
        raise BenchError(f"{what} did not stop on SIGINT:\n{file_tail(err)}") from None
    if code != 0:
        raise BenchError(f"{what} exited {code}:\n{file_tail(err)}")


def fly_once(
    kind: str,
    *,
    work: Path,
    calibration: Path,
    mission: Path,
    trial_s: float,
    realtime: bool,
    mock_latency_s: float,
) -> dict[str, Any]:
    """One flight of ``kind`` ("router" or "loopback") in fresh namespaces; its figures."""
    work.mkdir(parents=True)
    roles = ("router", "mocap", "gs") if kind == "router" else ("loop",)
    rt = ["--realtime"] if realtime else []
    log_path = work / "fly.mcap"
    with lab_hosts(roles) as h:
        if kind == "router":
            cal_mock = router_calibration(calibration, work / "cal-mocap", "mocap")
            cal_gs = router_calibration(calibration, work / "cal-gs", "gs")
            mock_role, gs_role, target = "mocap", "gs", RADIO[1]
            router: subprocess.Popen[bytes] | None = _start_router(h, work, realtime)
        else:
            cal_mock = cal_gs = make_calibration_dir(
                work / "cal", zenoh_port=ROUTER_PORT, source=calibration
            )
            mock_role, gs_role, target, router = "loop", "loop", "127.0.0.1", None
        mock = _spawn(h, mock_role, work, "mock", _gs(
            "mock", "--ports", f"{MAVLINK_VEHICLE_PORT}:{MAVLINK_GS_PORT}",
            "--target-host", target, "--calibration", str(cal_mock),
            "--ekf2-fusion-delay", "3", "--ev-alignment", "1", "--json", *rt,
        ))  # fmt: skip
        wait_for_text(work / "mock.err", "groundstation mock: MAVLink", mock, "the mock", 60.0)
        fly = _spawn(h, gs_role, work, "fly", _gs(
            "fly", str(mission), "--controller", CONTROLLER, "--calibration", str(cal_gs),
            "--vehicle", f"udpin://0.0.0.0:{MAVLINK_GS_PORT}", "--log", str(log_path),
            "--no-dashboard", "--json", *rt,
        ))  # fmt: skip
        t0, cpu0 = time.monotonic(), cpu_seconds(router.pid) if router else None
        try:
            code = fly.wait(timeout=trial_s + 120.0)
        except subprocess.TimeoutExpired:
            raise BenchError(
                f"{kind}: fly did not finish:\n{file_tail(work / 'fly.err')}"
            ) from None
        t1, cpu1 = time.monotonic(), cpu_seconds(router.pid) if router else None
        if code != 0 or not log_path.exists():
            raise BenchError(f"{kind}: fly exited {code}:\n{file_tail(work / 'fly.err')}")
        _stop(mock, "the mock", work / "mock.err")
        sessions = None
        if router is not None:
            _stop(router, "the router", work / "router.err")
            sessions = json.loads((work / "router.out").read_text())["sessions"]
            _check_sessions(sessions)
    e2e, hop = log_latencies_ms(log_path, mock_latency_s)
    out: dict[str, Any] = {
        "kind": kind,
        "e2e": distribution_ms(e2e),
        "publish_to_arrival": distribution_ms(hop),
        "load_average_1min": os.getloadavg()[0],
        **_fly_ticks((work / "fly.out").read_text(errors="replace")),
    }
    if cpu0 is not None and cpu1 is not None:
        out["router_cpu_ms_per_s"] = 1e3 * (cpu1 - cpu0) / (t1 - t0)
        out["router_sessions"] = len(sessions or ())
    return out


def _start_router(h: Hosts, work: Path, realtime: bool) -> subprocess.Popen[bytes]:
    router = _spawn(h, "router", work, "router",
                    _gs("router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}", "--json"))  # fmt: skip
    wait_for_text(work / "router.err", "listening on", router, "the router", 60.0)
    if realtime:
        # Every pose crosses it: in a lab it is a machine of its own.
        set_policy_all_threads(os.SCHED_FIFO, DEFAULT_PRIORITY, router.pid)
    return router


def _fly_ticks(text: str) -> dict[str, int | None]:
    """fly's own counts of missed and late ticks over its flight, from its ``--json`` summary
    (None where it has none): a stall of fly's loop shows here, not in the transport."""
    summary = json_summary(text)
    return {k: summary.get(k) for k in ("missed_ticks", "late_ticks")}


def _spawn(h: Hosts, role: str, work: Path, name: str, cmd: list[str]) -> subprocess.Popen[bytes]:
    return h.spawn(role, cmd, work / f"{name}.out", work / f"{name}.err")


def _check_sessions(sessions: Sequence[Mapping[str, Any]]) -> None:
    """zenoh went through the router: fly's client from the station, the mock's from the mocap
    host, nothing else."""
    remotes = sorted(s["remote"].rsplit(":", 1)[0] for s in sessions)
    want = sorted(f"tcp/{LINKS[r][1]}" for r in ("mocap", "gs"))
    if remotes != want:
        raise BenchError(f"the router saw sessions from {remotes}, expected {want}")


def bench_router_latency(
    *,
    trial_s: float = 70.0,
    repeats: int = 3,
    calibration: str | None = None,
    realtime: bool | None = None,
    work: Path,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly router and loopback alternately ``repeats`` times each; the figures (module doc)."""
    why = netns_unavailable()
    if why is not None:
        raise BenchError(f"router: network namespaces unavailable: {why}")
    if not 10.0 <= trial_s <= 600.0:
        raise UsageError(f"--router-s {trial_s:g}: must be in 10..600 s")
    if not 1 <= repeats <= 20:
        raise UsageError(f"--router-repeats {repeats}: must be in 1..20")
    rt = realtime_permitted() if realtime is None else realtime
    cal = Path(calibration if calibration is not None else "calibration").resolve()
    mission = work / "circle.toml"
    mission.write_text(circle_text(trial_s))
    load_start = os.getloadavg()[0]
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in KINDS}
    for i in range(repeats):
        for kind in KINDS:
            if progress is not None:
                progress(f"bench router: {kind} flight {i + 1} of {repeats} ({trial_s:g} s circle)")
            runs[kind].append(
                fly_once(
                    kind,
                    work=work / f"{kind}{i + 1}",
                    calibration=cal,
                    mission=mission,
                    trial_s=trial_s,
                    realtime=rt,
                    mock_latency_s=MockMocapConfig().latency_s,
                )
            )
    return {
        "latency": "mock pose publish -> setpoint sent by fly, per trial setpoint",
        "trial_s": trial_s,
        "rate_hz": RATE_HZ,
        "controller": CONTROLLER,
        "repeats": repeats,
        "realtime": rt,
        "cpus": os.cpu_count(),
        "load_average_1min_at_start": load_start,
        "load_average_1min_at_end": os.getloadavg()[0],
        **compare(runs["router"], runs["loopback"]),
        "per_run": [r for pair in zip(runs["router"], runs["loopback"], strict=True) for r in pair],
    }


def format_router_latency(f: Mapping[str, Any]) -> str:
    """The section as text: one line per kind (medians over runs, min..max), the ratio."""
    lines = [
        f"router vs loopback, publish -> setpoint ({f['trial_s']:g} s circle at "
        f"{f['rate_hz']:g} Hz, {f['repeats']} runs each alternating, medians over runs "
        f"[min..max], realtime {'on' if f['realtime'] else 'off'}, load "
        f"{f['load_average_1min_at_start']:.1f} -> {f['load_average_1min_at_end']:.1f}):"
    ]
    for kind in KINDS:
        k = f[kind]
        figs = "  ".join(
            f"{name[:-3]} {v['median']:.2f} [{v['min']:.2f}..{v['max']:.2f}]"
            for name, v in k["e2e"].items()
        )
        cpu = k.get("router_cpu_ms_per_s")
        extra = "" if cpu is None else f", router CPU {cpu['median']:.1f} ms/s"
        lines.append(
            f"  {kind:8s} {figs} ms over {k['samples']} setpoints{extra}, fly's missed ticks "
            f"{k.get('fly_missed_ticks')}"
        )
    lines.append(
        f"  ratio router/loopback: p50 {f['ratio_p50_router_over_loopback']:.2f}, "
        f"p99 {f['ratio_p99_router_over_loopback']:.2f}"
    )
    return "\n".join(lines)
