"""The pure parts of the load and soak bench: slopes, /proc parsing, hogs always cleaned up."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from groundstation.bench.proc_watch import (
    cpu_hogs,
    file_tail,
    least_squares_slope,
    parse_proc_net,
    proc_status,
    rss_slope_mb_per_10min,
    wait_for_text,
)
from groundstation.bench.soak import circle_mission_text, set_mocap_rate
from groundstation.config.mission_loader import load_mission
from groundstation.errors import BenchError

SLEEPER = (sys.executable, "-c", "import time; time.sleep(60)")


def test_slope_of_a_line_is_its_gradient() -> None:
    t = [0.0, 5.0, 10.0, 15.0, 20.0]
    y = [3.0 + 0.25 * x for x in t]
    slope = least_squares_slope(t, y)
    assert slope is not None
    assert abs(slope - 0.25) < 1e-12


def test_slope_needs_two_distinct_times() -> None:
    assert least_squares_slope([1.0], [5.0]) is None
    assert least_squares_slope([2.0, 2.0], [1.0, 9.0]) is None


def test_rss_slope_uses_the_second_half_only() -> None:
    # Start-up growth in the first half (kB), then +1 MiB every 60 s: 10 MiB per 10 min.
    t = [float(x) for x in range(0, 1201, 5)]
    rss = [100_000.0 + (50.0 * x if x < 600 else 30_000.0 + 1024.0 * (x - 600) / 60.0) for x in t]
    slope = rss_slope_mb_per_10min(t, rss, 0.0, 1200.0)
    assert slope is not None
    assert abs(slope - 10 * 1024 * 1024 / 1e6) < 1e-6


def test_rss_slope_flat_memory_is_zero_and_few_samples_none() -> None:
    t = [float(x) for x in range(0, 600, 5)]
    flat = rss_slope_mb_per_10min(t, [200_000.0] * len(t), 0.0, 600.0)
    assert flat is not None
    assert abs(flat) < 1e-9
    assert rss_slope_mb_per_10min([0.0, 590.0], [1.0, 2.0], 0.0, 600.0) is None


def test_proc_net_sums_the_queues_of_the_given_inodes() -> None:
    table = (
        "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  "
        "timeout inode ref pointer drops\n"
        "  1: 0100007F:3039 0100007F:303A 01 00000010:00000200 00:00000000 00000000  1000 "
        "       0 4242 2 0000000000000000 0\n"
        "  2: 0100007F:3040 00000000:0000 07 00000001:00000FFF 00:00000000 00000000  1000 "
        "       0 9999 2 0000000000000000 0\n"
    )
    assert parse_proc_net(table, {4242}) == (0x10, 0x200)
    assert parse_proc_net(table, {4242, 9999}) == (0x11, 0x200 + 0xFFF)
    assert parse_proc_net(table, {1}) == (0, 0)


def test_proc_status_reads_this_process() -> None:
    st = proc_status(os.getpid())
    assert st is not None
    assert st["VmRSS"] > 0 and st["Threads"] >= 1
    assert proc_status(2**22 + 12345) is None


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_hogs_are_killed_and_reaped_on_normal_exit() -> None:
    with cpu_hogs(2, SLEEPER) as procs:
        pids = [p.pid for p in procs]
        assert len(pids) == 2
        assert all(p.poll() is None for p in procs)
    assert all(p.returncode is not None for p in procs)
    assert all(_gone(pid) for pid in pids)


def test_hogs_are_killed_when_the_body_raises() -> None:
    pids: list[int] = []
    with pytest.raises(KeyboardInterrupt), cpu_hogs(2, SLEEPER) as procs:
        pids = [p.pid for p in procs]
        raise KeyboardInterrupt
    assert len(pids) == 2
    assert all(_gone(pid) for pid in pids)


def test_hogs_started_before_a_failing_start_are_killed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    started: list[int] = []
    real_popen = subprocess.Popen

    class Boom(Exception):
        pass

    def popen(*args: Any, **kwargs: Any) -> subprocess.Popen[bytes]:
        # The second hog cannot start: the first must still be killed.
        if started:
            raise Boom
        p: subprocess.Popen[bytes] = real_popen(*args, **kwargs)
        started.append(p.pid)
        return p

    monkeypatch.setattr(subprocess, "Popen", popen)
    with pytest.raises(Boom), cpu_hogs(2, SLEEPER):
        pass
    assert len(started) == 1
    assert _gone(started[0])


def test_circle_mission_lasts_about_the_asked_length(tmp_path: Path) -> None:
    for trial_s in (60.0, 600.0, 1800.0):
        path = tmp_path / "m.toml"
        path.write_text(circle_mission_text("soak", 30.0, trial_s))
        m = load_mission(path)
        # The loader adds 2 s after the trial's end.
        assert abs(m.duration_s - (trial_s + 2.0)) < 1e-3


def test_set_mocap_rate_sets_expected_and_minimum(tmp_path: Path) -> None:
    from groundstation.config.mocap_config import load_mocap_config

    dst = tmp_path / "mocap.toml"
    dst.write_text(Path("calibration/mocap.toml").read_text())
    set_mocap_rate(dst, 1000.0)
    cfg = load_mocap_config(dst)
    assert abs(cfg.gate.expected_rate_hz - 1000.0) < 1e-9
    assert abs(cfg.gate.min_rate_hz - 800.0) < 1e-9


def test_soak_latency_recorder_pairs_poses_in_fixed_memory() -> None:
    from groundstation.bench.soak import _BoundedLatency
    from groundstation.edges.mavlink.vehicle_messages import AttitudeTargetIn

    def target(seq: int) -> AttitudeTargetIn:
        # fly --tag-setpoints: the newest pose's sequence number in time_boot_ms.
        return AttitudeTargetIn(1, 1, seq / 1e3, 0, None, None, 0.5)

    rec = _BoundedLatency(keep=100)
    for seq in range(100_000):
        t_pub = 0.01 * seq
        rec.on_mocap(seq, t_pub, 0.0)
        # Pose seq's setpoint arrives 2 ms (odd seq) or 4 ms (even seq) after its publish.
        rec.on_target(t_pub + (0.002 if seq % 2 else 0.004), target(seq))
    assert len(rec._published) == 100
    assert rec.latency_s.count == 100_000 and rec.unmatched == 0
    p10, p90 = rec.latency_s.percentile(10), rec.latency_s.percentile(90)
    assert p10 is not None and abs(p10 - 0.002) <= 0.002 * 0.005 + 1e-9
    assert p90 is not None and abs(p90 - 0.004) <= 0.004 * 0.005 + 1e-9
    # A setpoint of a pose older than the kept window is counted, not paired.
    rec.on_target(1e3, target(5))
    assert rec.unmatched == 1 and rec.latency_s.count == 100_000


def test_fly_command_targets_the_mock_port(tmp_path: Path) -> None:
    from groundstation.bench.e2e_flight import fly_command

    cmd = fly_command(
        tmp_path / "m.toml",
        cal_dir=tmp_path / "cal",
        gs_port=14999,
        log_path=tmp_path / "l.mcap",
        controller="lqr",
        realtime=True,
        extra=["--no-dashboard"],
    )
    assert cmd[:5] == [sys.executable, "-m", "groundstation", "fly", str(tmp_path / "m.toml")]
    assert cmd[cmd.index("--vehicle") + 1] == "udpin://127.0.0.1:14999"
    assert cmd[cmd.index("--controller") + 1] == "lqr"
    assert "--json" in cmd and "--tag-setpoints" in cmd and "--no-dashboard" in cmd
    assert cmd[-1] == "--realtime"


def test_wait_for_text_returns_on_the_line_and_names_an_early_exit_with_its_output(
    tmp_path: Path,
) -> None:
    out = tmp_path / "p.out"
    script = "import sys, time; print('booting'); print('ready', flush=True); time.sleep(5)"
    with out.open("wb") as f:
        p = subprocess.Popen([sys.executable, "-c", script], stdout=f)
    try:
        wait_for_text(out, "ready", p, "the child", 20.0)
    finally:
        p.kill()
        p.wait()
    bad = tmp_path / "bad.out"
    with bad.open("wb") as f:
        q = subprocess.Popen(
            [sys.executable, "-c", "print('no port'); raise SystemExit(2)"], stdout=f
        )
    with pytest.raises(BenchError, match=r"the child exited 2 at start:\nno port"):
        wait_for_text(bad, "ready", q, "the child", 20.0)
    assert file_tail(tmp_path / "missing.out") == ""
