"""Fixtures for the dashboard's browser tests: Debian's headless Chromium driven by Playwright.

The browser is the system's /usr/bin/chromium (installed by tests/browser/setup.sh, never by
`playwright install`). Without it the tests fail, with the command that fixes it: a skipped
browser test would let a broken dashboard pass CI.

The browser and its flags are the ones ``bench --only dashboard`` uses
(groundstation/bench/headless_browser.py).
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, sync_playwright

from groundstation.analysis.dashboard_preview import LogTrack, PreviewRig
from groundstation.bench.headless_browser import CHROMIUM, LAUNCH_ARGS
from groundstation.edges.dashboard import DashboardConfig
from groundstation.edges.mcap_log import read_log

REPO = Path(__file__).resolve().parents[2]
MISSIONS = ["missions/circle.toml", "missions/fan.toml"]
"""Missions offered by the test dashboards' selector."""
CONTROLLERS = ["lqr", "pid"]
"""Controllers offered by the test dashboards' selector."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests using the browser get the ``browser`` mark (``-m "not browser"`` leaves them out)."""
    for item in items:
        if "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)


@pytest.fixture(scope="session")
def chromium_path() -> Path:
    """The system Chromium; a missing one fails the test with the fix."""
    if not CHROMIUM.exists():
        pytest.fail(
            f"{CHROMIUM} is missing: the dashboard browser tests need Debian's chromium; "
            "run `sh tests/browser/setup.sh` (apt-get install -y chromium)",
            pytrace=False,
        )
    return CHROMIUM


@pytest.fixture(scope="session")
def browser(chromium_path: Path) -> Iterator[Browser]:
    """One headless Chromium for the session (each test opens its own contexts)."""
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(chromium_path), args=list(LAUNCH_ARGS))
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="session")
def circle_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fast-sim log of the circle trial with LQR (no /control/tube: the feeder synthesizes)."""
    path = tmp_path_factory.mktemp("logs") / "circle_lqr.mcap"
    cmd = [sys.executable, "-m", "groundstation", "sim", "missions/circle.toml"]
    cmd += ["--controller", "lqr", "--log", str(path)]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
    return path


@pytest.fixture(scope="session")
def circle_track(circle_log: Path) -> LogTrack:
    """The circle log resampled for the feeder."""
    return LogTrack.from_log(read_log(circle_log))


@pytest.fixture
def rig(circle_track: LogTrack) -> Iterator[PreviewRig]:
    """A started dashboard on a free port with the mission shown; the feeder is not started."""
    r = PreviewRig(
        circle_track,
        DashboardConfig(port=0),
        MISSIONS,
        CONTROLLERS,
        takeoff_s=0.5,
        landing_s=0.8,
    )
    r.start()
    try:
        yield r
    finally:
        r.stop()
