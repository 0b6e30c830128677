"""`groundstation demo` end to end in a real headless browser: one click flies the circle.

The real stack: the mock vehicle (child of the demo) on MAVLink UDP and zenoh, the live service,
the viser dashboard, and Chromium clicking it. Ports are free ones, in a private calibration copy.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import Browser, Page, expect

from groundstation.edges.mcap_log import LogData, read_log

REPO = Path(__file__).resolve().parents[2]


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def demo(tmp_path: Path) -> Iterator[dict[str, object]]:
    cal = tmp_path / "calibration"
    shutil.copytree(REPO / "calibration", cal)
    zport = _free_port()
    mocap = cal / "mocap.toml"
    mocap.write_text(mocap.read_text().replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{zport}"))
    web = _free_port()
    log = tmp_path / "demo.mcap"
    cmd = [
        sys.executable,
        "-m",
        "groundstation",
        "demo",
        "--port",
        str(web),
        "--calibration",
        str(cal),
        "--mavlink-port",
        str(_free_port(socket.SOCK_DGRAM)),
        "--mock-port",
        str(_free_port(socket.SOCK_DGRAM)),
        "--mock-control-port",
        str(_free_port(socket.SOCK_DGRAM)),
        "--log",
        str(log),
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    # The URL the demo prints, with its operator token (a page without it cannot take control).
    lines: list[str] = []
    printed = threading.Event()

    def drain() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if re.search(r"dashboard at \S+", line):
                printed.set()

    threading.Thread(target=drain, daemon=True).start()
    if not printed.wait(90):
        proc.kill()
        pytest.fail(f"the demo printed no dashboard URL within 90 s:\n{''.join(lines)[-3000:]}")
    match = re.search(r"dashboard at (\S+)", "".join(lines))
    assert match is not None
    url = match.group(1)
    assert url.startswith(f"http://127.0.0.1:{web}/?token="), url
    try:
        yield {"url": url, "log": log, "proc": proc}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=45)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        # What the demo, the service and the mock printed, for a failure's post-mortem.
        (tmp_path / "demo.out").write_text("".join(lines))


def _take_control(page: Page, url: str) -> None:
    """Open the demo's dashboard on the ground and take control."""
    page.goto(url)
    page.get_by_text("You are client").wait_for(timeout=60_000)
    expect(page.get_by_text("Flight: idle")).to_be_visible(timeout=30_000)
    page.get_by_role("button", name="Take control").click()
    expect(page.get_by_text("Control: you")).to_be_visible(timeout=10_000)


def _start_trial(page: Page) -> None:
    """Click "Start trial" until the flight starts.

    Preflight needs PX4 (the mock) to fuse vision for a few seconds: click again while the state
    machine refuses (each refusal shows its reason in the panel) and it stays idle.
    """
    flying = re.compile(r"Flight: (preflight|armed|takeoff|trial)")
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        page.get_by_role("button", name="Start trial").click()
        try:
            expect(page.get_by_text(flying)).to_be_visible(timeout=4_000)
            return
        except AssertionError:
            continue
    raise AssertionError("the flight did not start within 90 s of clicks on 'Start trial'")


def _expect_flight(page: Page, demo: dict[str, object], state: str, timeout_ms: float) -> None:
    """Wait for "Flight: <state>" on ``page``; if it does not come, fail with the flight's events
    from the log (the demo is stopped to close it): the panel shows only where the flight ended."""
    try:
        expect(page.get_by_text(f"Flight: {state}")).to_be_visible(timeout=timeout_ms)
    except AssertionError as e:
        try:
            events = [f"{m['t_s']:.2f} {m['kind']}: {m['message']}" for m in _events(demo)]
        except (OSError, ValueError, KeyError, subprocess.TimeoutExpired) as why:
            # The post-mortem must not hide the failure it explains.
            events = [f"(no events: {why!r})"]
        raise AssertionError(
            f"no 'Flight: {state}' within {timeout_ms / 1000:g} s; the flight's events:\n"
            + "\n".join(events[-60:])
        ) from e


def _events(demo: dict[str, object]) -> list[dict[str, object]]:
    """The demo's /events, after stopping it."""
    proc = demo["proc"]
    assert isinstance(proc, subprocess.Popen)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    return [
        m for m in read_log(Path(str(demo["log"]))).topic("/events") if m["kind"] != "missed_ticks"
    ]


def _stop_and_read_log(demo: dict[str, object]) -> LogData:
    """Ctrl-C the demo (it lands, hands to PX4 land if flying, and closes the log); its log."""
    proc = demo["proc"]
    assert isinstance(proc, subprocess.Popen)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    log = read_log(Path(str(demo["log"])))
    assert log.complete
    return log


def test_one_click_in_demo_flies_the_circle_with_the_tube(
    demo: dict[str, object], browser: Browser
) -> None:
    ctx = browser.new_context(viewport={"width": 1500, "height": 1000})
    page = ctx.new_page()
    try:
        _take_control(page, str(demo["url"]))
        _start_trial(page)
        expect(page.get_by_text("PX4 mode: OFFBOARD")).to_be_visible(timeout=30_000)
        expect(page.get_by_text("Flight: trial")).to_be_visible(timeout=60_000)
        page.wait_for_timeout(4_000)
        page.screenshot(path=str(REPO / "docs" / "demo.png"))
    finally:
        ctx.close()
    log = _stop_and_read_log(demo)
    poses = log.topic("/mocap/quad1/pose")
    z = np.array([m["pose"]["position"]["z"] for m in poses])
    xy = np.array([[m["pose"]["position"][k] for k in "xy"] for m in poses])
    assert z.max() > 0.8, "the vehicle never climbed to the circle's height"
    assert np.ptp(xy[:, 1]) > 0.3, "the vehicle did not move along the circle"
    assert len(log.topic("/control/tube")) > 30, "Tube-MPC published no tube"
    kinds = [e["kind"] for e in log.topic("/events")]
    assert "trial_start" in kinds


def test_demo_flies_the_mission_and_controller_selected_in_the_panel(
    demo: dict[str, object], browser: Browser
) -> None:
    ctx = browser.new_context(viewport={"width": 1500, "height": 1000})
    page = ctx.new_page()
    try:
        _take_control(page, str(demo["url"]))
        mission, controller = (
            page.get_by_role("combobox", name="Mission", exact=True),
            page.get_by_role("combobox", name="Controller", exact=True),
        )
        expect(mission).to_have_value("missions/circle.toml")
        expect(controller).to_have_value("tube-mpc")

        # On the ground: the service rebuilds for the picks, and the status says so.
        mission.click()  # a Mantine combobox, not a <select>
        page.get_by_role("option", name="missions/takeoff.toml", exact=True).click()
        expect(page.get_by_text("Mission: takeoff")).to_be_visible(timeout=15_000)
        controller.click()
        page.get_by_role("option", name="lqr", exact=True).click()
        expect(page.get_by_text("controller: lqr")).to_be_visible(timeout=15_000)
        expect(mission).to_have_value("missions/takeoff.toml")
        expect(controller).to_have_value("lqr")

        _start_trial(page)
        _expect_flight(page, demo, "trial", 60_000)

        # In the air a pick is refused with the reason, and the selector goes back.
        controller.click()
        page.get_by_role("option", name="pid", exact=True).click()
        expect(page.get_by_text("select_controller: refused: trial running")).to_be_visible(
            timeout=10_000
        )
        expect(controller).to_have_value("lqr", timeout=10_000)
        _expect_flight(page, demo, "landed", 60_000)
    finally:
        ctx.close()
    log = _stop_and_read_log(demo)
    events = [(e["kind"], e["message"]) for e in log.topic("/events")]
    assert [m.split("\n", 1)[0] for k, m in events if k == "selection"] == [
        "mission takeoff (missions/takeoff.toml, takeoff, 30 Hz, 12 s) with tube-mpc",
        "mission takeoff (missions/takeoff.toml, takeoff, 30 Hz, 12 s) with lqr",
    ]
    assert ("trial_start", "trial takeoff starts") in events
    # The take-off trial starts where the vehicle stands: no take-off phase before it.
    assert ("fsm", "trial start (on the ground at its start)") in events, events
    assert ("trial_end", "trial takeoff ends (trial end)") in events
    diagnostics = log.topic("/control/diagnostics")
    assert diagnostics and {d["controller"] for d in diagnostics} == {"lqr"}
    assert log.topic("/control/tube") == [], "LQR has no tube to publish"
    z = np.array([m["pose"]["position"]["z"] for m in log.topic("/mocap/quad1/pose")])
    assert z.max() > 0.8, "the vehicle never took off"


def test_browsers_crowding_in_and_the_operator_leaving_mid_flight_change_nothing_for_it(
    demo: dict[str, object], browser: Browser
) -> None:
    """The real demo flies the take-off trial while four browsers connect at once and the
    operator's browser goes away: the flight carries on to its planned end and lands, with no
    fault, and the setpoint stream to PX4 never stops long enough for its offboard-loss timer."""
    ctx = browser.new_context(viewport={"width": 1200, "height": 800})
    page = ctx.new_page()
    crowd = []
    try:
        _take_control(page, str(demo["url"]))
        mission = page.get_by_role("combobox", name="Mission", exact=True)
        mission.click()
        page.get_by_role("option", name="missions/takeoff.toml", exact=True).click()
        expect(page.get_by_text("Mission: takeoff")).to_be_visible(timeout=15_000)
        _start_trial(page)
        # _start_trial returns once preflight shows; preflight may take preflight_timeout_s (25 s).
        _expect_flight(page, demo, "trial", 60_000)
        # Mid-trial: four browsers at once (small windows: each renders in software on the same
        # two cores), then the operator's browser closes.
        for _ in range(4):
            c = browser.new_context(viewport={"width": 480, "height": 360})
            c.new_page().goto(str(demo["url"]), wait_until="commit")
            crowd.append(c)
        ctx.close()
        watcher = crowd[-1].pages[0]
        watcher.get_by_text("You are client").wait_for(timeout=60_000)
        _expect_flight(watcher, demo, "landed", 90_000)
    finally:
        for c in crowd:
            c.close()
        with contextlib.suppress(Exception):
            ctx.close()
    log = _stop_and_read_log(demo)
    events = [(e["kind"], e["message"]) for e in log.topic("/events")]
    assert ("trial_end", "trial takeoff ends (trial end)") in events, events
    assert ("fsm", "trial start (on the ground at its start)") in events, events
    faults = [m for k, m in events if k == "fsm" and m.startswith("fault")]
    assert faults == [], faults
    starts = [e["t_s"] for e in log.topic("/events") if e["kind"] == "trial_start"]
    ends = [e["t_s"] for e in log.topic("/events") if e["kind"] == "trial_end"]
    ticks = np.array(
        [d["t_s"] for d in log.topic("/control/diagnostics") if starts[0] <= d["t_s"] <= ends[0]]
    )
    # PX4 (the mock, COM_OF_LOSS_T = 1 s) leaves offboard after 1 s without a setpoint.
    assert ticks.size > 100 and float(np.max(np.diff(ticks))) < 0.5
