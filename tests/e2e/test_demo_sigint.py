"""Ctrl-C on `groundstation demo` as a terminal sends it: SIGINT to the demo's whole process group.

The demo runs as a shell runs a foreground job: in a process group of its own
(``start_new_session``), and the signal goes to that group (``os.killpg``), so every child left
in the group gets it too. The trial is started as the operator starts it, in headless Chromium
through the URL the demo prints (with its operator token). Mid-trial, SIGINT to the group: the
vehicle must land (PX4 accepts the land hand-over: the mock is still there to answer), the log
must be closed and undamaged, the demo must exit 0 within 20 s, and none of its children may be
left. A demo killed with SIGKILL must not leave its mock behind either.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.edges.mcap_log import LogData, read_log
from groundstation.edges.ports import free_port

REPO = Path(__file__).resolve().parents[2]
EXIT_WITHIN_S = 20.0
"""Done-means of issue 13: the demo exits within this long after Ctrl-C, s."""
ARMED_FLAG = 128
"""HEARTBEAT base_mode: MAV_MODE_FLAG_SAFETY_ARMED."""
LANDED_ON_GROUND = 1
"""EXTENDED_SYS_STATE landed_state: MAV_LANDED_STATE_ON_GROUND."""


@dataclass
class Demo:
    proc: subprocess.Popen[bytes]
    out: Path
    log: Path

    def output(self) -> str:
        return self.out.read_text(errors="replace")

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = re.search(pattern, self.output())
            if m:
                return m
            if self.proc.poll() is not None:
                pytest.fail(f"demo exited ({self.proc.returncode}):\n{self.output()[-3000:]}")
            time.sleep(0.2)
        pytest.fail(f"no {pattern!r} from the demo in {timeout_s} s:\n{self.output()[-3000:]}")


@pytest.fixture
def demo(tmp_path: Path) -> Iterator[Demo]:
    cal = make_calibration_dir(
        tmp_path / "calibration",
        zenoh_port=free_port(socket.SOCK_STREAM),
        source=REPO / "calibration",
    )
    log = tmp_path / "demo.mcap"
    out = tmp_path / "demo.out"
    cmd = [sys.executable, "-m", "groundstation", "demo", "--calibration", str(cal)]
    cmd += ["--port", str(free_port(socket.SOCK_STREAM)), "--log", str(log)]
    cmd += ["--mission", "missions/takeoff.toml", "--controller", "lqr"]
    for flag in ("--mavlink-port", "--mock-port", "--mock-control-port"):
        cmd += [flag, str(free_port())]
    with out.open("wb") as sink:
        proc = subprocess.Popen(
            cmd,
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=sink,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,  # as a shell starts a job: its own process group
        )
    d = Demo(proc, out, log)
    try:
        yield d
    finally:
        descendants = _descendants(proc.pid)
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        for pid in descendants:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def _children() -> dict[int, list[int]]:
    """Parent pid -> child pids, from /proc."""
    tree: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...: comm may hold spaces and parentheses.
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        tree.setdefault(ppid, []).append(int(entry.name))
    return tree


def _descendants(pid: int) -> list[int]:
    tree = _children()
    out: list[int] = []
    todo = list(tree.get(pid, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(tree.get(p, []))
    return out


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _cmdline(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return ""


def _mock_pid(demo: Demo, timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for pid in _descendants(demo.proc.pid):
            if "groundstation mock" in _cmdline(pid):
                return pid
        time.sleep(0.2)
    pytest.fail(f"the demo started no mock within {timeout_s} s:\n{demo.output()[-3000:]}")


def _start_trial(url: str) -> None:
    """Take control and click "Start trial" in headless Chromium until the trial runs; the
    browser is closed before returning (it renders in software on the flight's cores)."""
    from playwright.sync_api import expect, sync_playwright

    from groundstation.bench.headless_browser import CHROMIUM, LAUNCH_ARGS

    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: run `sh tests/browser/setup.sh`", pytrace=False)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=list(LAUNCH_ARGS))
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 700})
            page.goto(url)
            page.get_by_text("You are client").wait_for(timeout=60_000)
            page.get_by_role("button", name="Take control").click()
            expect(page.get_by_text("Control: you")).to_be_visible(timeout=10_000)
            deadline = time.monotonic() + 90
            while True:
                page.get_by_role("button", name="Start trial").click()
                try:
                    expect(page.get_by_text("Flight: trial")).to_be_visible(timeout=5_000)
                    return
                except AssertionError:
                    if time.monotonic() > deadline:
                        raise
        finally:
            browser.close()


def _vehicle(log: LogData, name: str) -> list[dict[str, object]]:
    return [
        m["fields"]
        for m in log.topic("/vehicle/telemetry")
        if m["direction"] == "in" and m["name"] == name and m["fields"].get("_sysid") == 1
    ]


def test_ctrl_c_to_the_demos_process_group_mid_trial_lands_closes_the_log_and_exits_0(
    demo: Demo,
) -> None:
    url = demo.wait_for(r"dashboard at (\S+)", 120.0).group(1)
    _start_trial(url)
    time.sleep(1.0)  # well into the take-off trial (12 s)
    children = _descendants(demo.proc.pid)
    assert any("groundstation mock" in _cmdline(p) for p in children), children
    t0 = time.monotonic()
    os.killpg(demo.proc.pid, signal.SIGINT)  # what Ctrl-C in the terminal does
    try:
        code = demo.proc.wait(timeout=EXIT_WITHIN_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the demo did not exit within {EXIT_WITHIN_S} s:\n{demo.output()[-3000:]}")
    took_s = time.monotonic() - t0
    print(f"demo exited {took_s:.1f} s after SIGINT to its process group")
    assert code == 0, demo.output()[-3000:]
    assert took_s < EXIT_WITHIN_S
    time.sleep(0.5)  # children reparented at the demo's exit are reaped by init
    left = [p for p in children if _alive(p)]
    assert left == [], [(p, _cmdline(p)) for p in left]

    log = read_log(demo.log)
    assert log.complete and log.damage is None, log.damage
    events = [(e["kind"], e["message"]) for e in log.topic("/events")]
    kinds = [k for k, _ in events]
    assert "trial_start" in kinds and "stop_requested" in kinds and "service_stop" in kinds
    stop_at = kinds.index("stop_requested")
    assert "trial_end" not in kinds[:stop_at], "the trial was over before Ctrl-C"
    # PX4 (the mock, still running) answered the land hand-over: no "link lost".
    assert any(k == "command" and "px4_land: ACCEPTED" in m for k, m in events), events
    assert "state:landed" in kinds[stop_at:], events
    heartbeats = _vehicle(log, "HEARTBEAT")
    assert any(int(str(h["base_mode"])) & ARMED_FLAG for h in heartbeats), "never armed"
    assert not int(str(heartbeats[-1]["base_mode"])) & ARMED_FLAG, "still armed at the end"
    landed = _vehicle(log, "EXTENDED_SYS_STATE")
    assert landed and int(str(landed[-1]["landed_state"])) == LANDED_ON_GROUND


def test_a_demo_killed_outright_takes_its_mock_and_dashboard_with_it(demo: Demo) -> None:
    demo.wait_for(r"dashboard at (\S+)", 120.0)
    mock = _mock_pid(demo, 30.0)
    children = _descendants(demo.proc.pid)
    assert len(children) >= 2, [(p, _cmdline(p)) for p in children]  # the dashboard and the mock
    demo.proc.kill()  # SIGKILL to the demo alone: its finally never runs
    demo.proc.wait(timeout=10)
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and any(_alive(p) for p in children):
            time.sleep(0.2)
        left = [(p, _cmdline(p)) for p in children if _alive(p)]
        assert left == [], left
        assert not _alive(mock)
    finally:
        for pid in children:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
