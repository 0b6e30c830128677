"""The mission and controller selectors in a real headless Chromium: they show the selection the
service has, keep the operator's pick while the service builds it, and go back to the service's
selection when it refuses the pick.

The service is played by the test: it receives what the dashboard submits and answers in the
snapshots it feeds (15 Hz), as slowly as a Tube-MPC build would.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import replace

import pytest
from playwright.sync_api import Browser, Page, expect

from groundstation.core.live_view import LiveSnapshot, OperatorCommand
from groundstation.edges.dashboard import Dashboard, DashboardConfig

MISSIONS = ["missions/circle.toml", "missions/fan.toml"]
CONTROLLERS = ["lqr", "pid", "tube-mpc"]


def _snapshot(**kw: object) -> LiveSnapshot:
    base = LiveSnapshot(
        t_s=0.0,
        flight_state="idle",
        mission_name="circle",
        controller="lqr",
        p_world_m=(0.0, 0.0, 0.0),
        q_world_body=(1.0, 0.0, 0.0, 0.0),
        reference_p_world_m=None,
        nominal_p_world_m=(),
        tube_halfwidth_m=None,
        tube_violation=False,
        tube_violations=0,
        position_error_m=None,
        thrust_n=None,
        solve_time_s=None,
        link_up=True,
        link_rate_hz=50.0,
        mocap_rate_hz=120.0,
        ev_rate_hz=30.0,
        px4_mode="AUTO.LOITER",
        armed=False,
        battery_pct=90.0,
        operator_client_id=-1,
        last_command_result="",
        mission_source="missions/circle.toml",
    )
    return replace(base, **kw)  # type: ignore[arg-type]


class FakeService:
    """Records what the dashboard submits; feeds it the service state ``now`` at 15 Hz."""

    def __init__(self) -> None:
        self.sent: list[OperatorCommand] = []
        self.now = _snapshot()
        self.dashboard = Dashboard(DashboardConfig(port=0), self.sent.append, MISSIONS, CONTROLLERS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._feed, daemon=True)

    def _feed(self) -> None:
        while not self._stop.wait(1.0 / 15.0):
            self.dashboard.update(
                replace(
                    self.now,
                    t_s=time.monotonic(),
                    operator_client_id=self.dashboard.operator_client_id,
                )
            )

    def start(self) -> None:
        self.dashboard.start()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.dashboard.stop()


@pytest.fixture
def service() -> Iterator[FakeService]:
    svc = FakeService()
    svc.start()
    try:
        yield svc
    finally:
        svc.stop()


def _pick(page: Page, label: str, option: str) -> None:
    # A Mantine combobox, not a <select> ("Mission" alone also names the scene's /mission node).
    page.get_by_role("combobox", name=label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def _wait_sent(svc: FakeService, n: int) -> OperatorCommand:
    deadline = time.monotonic() + 10.0
    while len(svc.sent) < n:
        assert time.monotonic() < deadline, f"only {len(svc.sent)} commands sent"
        time.sleep(0.02)
    return svc.sent[n - 1]


def test_selectors_keep_a_pick_while_it_is_built_and_follow_the_service_after(
    service: FakeService, browser: Browser
) -> None:
    ctx = browser.new_context(viewport={"width": 1500, "height": 1000})
    page = ctx.new_page()
    try:
        page.goto(service.dashboard.url)
        page.get_by_text("You are client").wait_for(timeout=30_000)
        controller = page.get_by_role("combobox", name="Controller", exact=True)
        mission = page.get_by_role("combobox", name="Mission", exact=True)
        expect(controller).to_have_value("lqr", timeout=10_000)
        expect(mission).to_have_value("missions/circle.toml")
        page.get_by_role("button", name="Take control").click()
        expect(page.get_by_text("Control: you")).to_be_visible()

        # A pick the service refuses goes back to the service's selection, reason shown.
        _pick(page, "Controller", "pid")
        cmd = _wait_sent(service, 1)
        assert (cmd.kind, cmd.arg) == ("select_controller", "pid")
        time.sleep(1.0)  # many snapshots without an answer: the pick stays
        expect(controller).to_have_value("pid")
        service.now = replace(
            service.now,
            last_command_result="select_controller: refused: trial running: change it on the "
            "ground, disarmed",
        )
        expect(controller).to_have_value("lqr", timeout=5_000)
        expect(page.get_by_text("select_controller: refused: trial running")).to_be_visible()

        # A pick the service builds (slowly) stays, and is the service's once accepted.
        _pick(page, "Controller", "tube-mpc")
        _wait_sent(service, 2)
        service.now = replace(
            service.now, last_command_result="select_controller: building tube-mpc for circle"
        )
        time.sleep(1.0)
        expect(controller).to_have_value("tube-mpc")
        service.now = replace(
            service.now,
            controller="tube-mpc",
            last_command_result="select_controller: accepted: mission circle with tube-mpc",
        )
        expect(page.get_by_text("controller: tube-mpc")).to_be_visible(timeout=5_000)
        expect(controller).to_have_value("tube-mpc")

        # Refused the same way as before: still an answer to this pick.
        _pick(page, "Mission", "missions/fan.toml")
        cmd = _wait_sent(service, 3)
        assert (cmd.kind, cmd.arg) == ("select_mission", "missions/fan.toml")
        expect(mission).to_have_value("missions/fan.toml")
        service.now = replace(service.now, last_command_result="")
        time.sleep(0.5)
        service.now = replace(
            service.now, last_command_result="select_mission: refused: flying (takeoff)"
        )
        expect(mission).to_have_value("missions/circle.toml", timeout=5_000)

        # The service's own change (another mission file) shows in the selector.
        service.now = replace(service.now, mission_name="fan", mission_source="missions/fan.toml")
        expect(mission).to_have_value("missions/fan.toml", timeout=5_000)
    finally:
        ctx.close()


def test_a_selection_the_dashboard_does_not_offer_is_refused_before_submit() -> None:
    sent: list[OperatorCommand] = []
    dash = Dashboard(DashboardConfig(port=0), sent.append, MISSIONS, CONTROLLERS)
    dash._holder = 3  # as if client 3 held control (no browser needed here)
    assert not dash.handle_request(3, "select_mission", "/etc/passwd")
    assert not dash.handle_request(3, "select_controller", "warp-drive")
    assert dash.handle_request(3, "select_mission", "missions/fan.toml")
    assert dash.handle_request(3, "select_controller", "pid")
    assert [(c.kind, c.arg) for c in sent] == [
        ("select_mission", "missions/fan.toml"),
        ("select_controller", "pid"),
    ]
    assert dash.refusals == 2
