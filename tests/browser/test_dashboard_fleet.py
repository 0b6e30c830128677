"""A fleet's dashboard (issue 15) in a real headless Chromium, in its own process as ``fly``
runs it: three fake vehicles, each under its own scene node with its label and status row, one
operator for the station, the buttons acting on the vehicle chosen (or on the formation).

The fleet is played by :class:`FakeFleet` (the FleetService's view API): it records what the
dashboard submits and answers in the snapshots the pump pulls at 15 Hz.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, expect

from groundstation.core.live_view import CommandKind, LiveSnapshot, MissionView, OperatorCommand
from groundstation.edges.dashboard import DashboardConfig
from groundstation.edges.dashboard.fleet import FleetDashboard, FleetPump
from groundstation.edges.dashboard.fleet_scene import vehicle_colour
from groundstation.edges.dashboard.fleet_status import fleet_markdown, min_separation
from groundstation.edges.dashboard.panel import ALL_VEHICLES
from groundstation.edges.dashboard.process import FleetDashboardProcess
from groundstation.errors import UsageError

VEHICLES = ("quad1", "quad2", "quad3")
SPACING_M = 1.2
MIN_SEPARATION_M = 0.8
STATE_AFTER = {CommandKind.TAKEOFF: "takeoff", CommandKind.LAND: "landing"}


class FakeFleet:
    """Three vehicles in a row along x, each bobbing on its own circle; commands recorded."""

    def __init__(self) -> None:
        self.vehicles = VEHICLES
        self.commands: list[tuple[str | None, OperatorCommand]] = []
        self._lock = threading.Lock()
        self._state = dict.fromkeys(VEHICLES, "idle")
        self._result = dict.fromkeys(VEHICLES, "")
        self._views = {
            name: MissionView(
                name=f"formation/{name}",
                reference_path_world_m=tuple(
                    (self._centre(i)[0] + 0.3 * math.cos(a), 0.3 * math.sin(a), 1.0)
                    for a in [k * 0.2 for k in range(32)]
                ),
                geofence_min_m=(-3.0, -3.0, 0.0),
                geofence_max_m=(3.0, 3.0, 2.5),
                fan_position_world_m=None,
                fan_direction_world=None,
            )
            for i, name in enumerate(VEHICLES)
        }

    @staticmethod
    def _centre(i: int) -> tuple[float, float, float]:
        return ((i - 1) * SPACING_M, 0.0, 1.0)

    def position(self, name: str, now: float) -> tuple[float, float, float]:
        """Where vehicle ``name`` is at ``now``, world ENU, m (a 5 cm circle about its slot)."""
        c = self._centre(VEHICLES.index(name))
        return (c[0] + 0.05 * math.cos(now), c[1] + 0.05 * math.sin(now), c[2])

    def mission_views(self) -> dict[str, MissionView]:
        return self._views

    def snapshot(self, now: float) -> dict[str, LiveSnapshot]:
        with self._lock:
            states, results = dict(self._state), dict(self._result)
        out = {}
        for i, name in enumerate(VEHICLES):
            p = self.position(name, now)
            nominal = tuple((p[0] + 0.05 * k, p[1], p[2]) for k in range(10))
            out[name] = LiveSnapshot(
                t_s=now,
                flight_state=states[name],
                mission_name=f"formation/{name}",
                controller="tube-mpc",
                p_world_m=p,
                q_world_body=(1.0, 0.0, 0.0, 0.0),
                reference_p_world_m=self._centre(i),
                nominal_p_world_m=nominal,
                tube_halfwidth_m=(0.1, 0.1, 0.1),
                tube_violation=False,
                tube_violations=0,
                position_error_m=(0.03, 0.04, 0.0),
                thrust_n=3.0,
                solve_time_s=0.003,
                link_up=True,
                link_rate_hz=50.0,
                mocap_rate_hz=100.0 + 10.0 * i,
                ev_rate_hz=30.0,
                px4_mode="OFFBOARD",
                armed=True,
                battery_pct=90.0 - i,
                operator_client_id=-1,
                last_command_result=results[name],
            )
        return out

    def submit(self, vehicle: str | None, cmd: OperatorCommand) -> None:
        with self._lock:
            self.commands.append((vehicle, cmd))
            for name in VEHICLES if vehicle is None else (vehicle,):
                self._state[name] = STATE_AFTER.get(cmd.kind, self._state[name])
                self._result[name] = f"{cmd.kind}: accepted"


@pytest.fixture
def fleet_dashboard() -> Iterator[tuple[FakeFleet, FleetDashboardProcess]]:
    """The fake fleet, its dashboard in a child process, and a pump feeding it at 15 Hz."""
    fleet = FakeFleet()
    dash = FleetDashboardProcess(DashboardConfig(port=0), fleet, min_separation_m=MIN_SEPARATION_M)
    dash.start()
    pump = FleetPump(fleet, dash)
    stop = threading.Event()

    def feed() -> None:
        while not stop.wait(1.0 / 15.0):
            pump(time.monotonic())

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        yield fleet, dash
    finally:
        stop.set()
        feeder.join(timeout=2.0)
        dash.stop()


def _open(browser: Browser, url: str, width: int = 1200, height: int = 800) -> Page:
    # Small windows: every page renders the scene in software WebGL, on the test's cores.
    page = browser.new_context(viewport={"width": width, "height": height}).new_page()
    page.goto(url)
    page.get_by_text("You are client").wait_for(timeout=30_000)
    return page


def _vehicle_nodes(page: Page, name: str) -> dict[str, Any] | None:
    """Vehicle ``name``'s nodes as the client holds them (None until its tube arrived): which
    exist, its label's text, its tube's colour, where its body is drawn (world ENU, m)."""
    result: dict[str, Any] | None = page.evaluate(
        """(name) => {
            const tree = window.__viserSceneTree.getState();
            const tube = tree[`/${name}/tube`];
            if (!tube) return null;
            const label = tree[`/${name}/vehicle/label`];
            const body = window.__viserMutable.nodeRefFromName[`/${name}/vehicle`];
            return {
                nodes: [`/${name}`, `/${name}/vehicle`, `/${name}/trail`, `/${name}/nominal`,
                        `/${name}/reference`, `/${name}/mission/reference`]
                       .filter((n) => tree[n] !== undefined),
                label: label ? label.message.props.text : null,
                tube_rgb: Array.from(tube.message.props.batched_colors),
                drawn_at: body ? [body.position.x, body.position.y, body.position.z] : null,
            };
        }""",
        name,
    )
    return result


def _row(page: Page, name: str) -> str:
    return page.get_by_role("row").filter(has_text=name).first.inner_text()


def _wait(pred: object, what: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_every_vehicle_shows_and_the_buttons_act_on_the_chosen_one(
    fleet_dashboard: tuple[FakeFleet, FleetDashboardProcess], browser: Browser
) -> None:
    fleet, dash = fleet_dashboard
    page = _open(browser, dash.url)
    watcher = _open(browser, dash.url, 800, 600)
    try:
        # Every vehicle: its node, label, tube in its colour, drawn where the fleet says it is.
        for i, name in enumerate(VEHICLES):
            _wait(lambda n=name: _vehicle_nodes(page, n) is not None, f"{name}'s tube")
            got = _vehicle_nodes(page, name)
            assert got is not None and len(got["nodes"]) == 6, got
            assert got["label"] == name and got["tube_rgb"] == list(vehicle_colour(i)), got
            # The fake moves 5 cm about its slot: drawn within that of it (no mix-up of slots).
            drawn = got["drawn_at"]
            assert drawn is not None and math.dist(drawn, fleet.position(name, 0.0)) < 0.11, got
            row = _row(page, name)
            assert "idle" in row and f"{100 + 10 * i} Hz" in row and "5.0 cm" in row, row
        expect(page.get_by_text("Separation: 1.20 m (quad1-quad2)")).to_be_visible()
        expect(page.get_by_text("minimum 0.80 m")).to_be_visible()

        # One operator for the whole station: the watcher cannot act on any vehicle.
        me = int(page.get_by_text("You are client").inner_text().rsplit(" ", 1)[1].rstrip("."))
        page.get_by_role("button", name="Take control").click()
        expect(page.get_by_text("Control: you")).to_be_visible()
        expect(watcher.get_by_text(f"Control: client {me}")).to_be_visible()
        expect(watcher.get_by_role("button", name="Land", exact=True)).to_be_disabled()
        expect(watcher.get_by_role("combobox", name="Vehicle", exact=True)).to_be_disabled()
        expect(watcher.get_by_role("button", name="Take control")).to_be_disabled()
        watcher.get_by_role("button", name="Land", exact=True).click(force=True)

        # "all vehicles" (the selector's first choice) + Take off: one command for the formation.
        expect(page.get_by_role("combobox", name="Vehicle", exact=True)).to_have_value(ALL_VEHICLES)
        page.get_by_role("button", name="Take off", exact=True).click()
        _wait(lambda: all("takeoff" in _row(page, n) for n in VEHICLES), "every row at takeoff")

        # quad2 + Land: (quad2, land); its row follows, the others' do not.
        page.get_by_role("combobox", name="Vehicle", exact=True).click()
        page.get_by_role("option", name="quad2", exact=True).click()
        page.get_by_role("button", name="Land", exact=True).click()
        expect(page.get_by_text("land: sent to quad2")).to_be_visible()
        _wait(lambda: "landing" in _row(page, "quad2"), "quad2's row to show landing")
        assert "takeoff" in _row(page, "quad1") and "takeoff" in _row(page, "quad3")
        expect(page.get_by_role("button", name="Hold", exact=True)).to_be_enabled()
        assert [(v, c.kind, c.client_id) for v, c in fleet.commands] == [
            (None, "takeoff", me),
            ("quad2", "land", me),
        ]
    finally:
        page.context.close()
        watcher.context.close()


# --- no browser -----------------------------------------------------------------------------


def test_a_vehicle_that_names_none_is_refused_in_one_line() -> None:
    sent: list[tuple[str | None, OperatorCommand]] = []
    dash = FleetDashboard(DashboardConfig(port=0), VEHICLES, lambda v, c: sent.append((v, c)))
    dash._holder = 3  # as if client 3 held control (no browser needed here)
    assert not dash.handle_request(3, "land", vehicle="quad9")
    assert not dash.handle_request(4, "land", vehicle="quad1")  # not the operator
    assert not dash.handle_request(3, "bogus", vehicle="quad1")
    assert dash.handle_request(3, "land", vehicle="quad1")
    assert dash.handle_request(3, "hold", vehicle="quad3")
    assert dash.handle_request(3, "abort")  # the selector's default: the formation
    assert [(v, c.kind) for v, c in sent] == [("quad1", "land"), ("quad3", "hold"), (None, "abort")]
    assert dash.refusals == 3
    with pytest.raises(TypeError, match="update_fleet"):
        dash.update(FakeFleet().snapshot(0.0)["quad1"])
    for bad in ([], ["quad1", "quad1"], ["a/b"], ["mission"], [f"q{i}" for i in range(11)]):
        with pytest.raises(UsageError, match="fleet dashboard") as err:
            FleetDashboard(DashboardConfig(port=0), bad, lambda v, c: None)
        assert "\n" not in str(err.value)


def test_separation_is_the_closest_pair_flagged_below_the_minimum() -> None:
    assert min_separation({"a": (0.0, 0.0, 1.0), "b": None}) is None
    d, a, b = min_separation(
        {"a": (0.0, 0.0, 1.0), "b": (3.0, 0.0, 1.0), "c": (0.0, 0.5, 1.2)}
    ) or (0.0, "", "")
    assert (a, b) == ("a", "c") and d == pytest.approx(math.hypot(0.5, 0.2), abs=1e-12)
    snaps = FakeFleet().snapshot(0.0)
    text = fleet_markdown(VEHICLES, snaps, min_separation_m=1.5)
    assert "Separation: 1.20 m (quad1-quad2) **BELOW THE MINIMUM** &middot; minimum 1.50 m" in text
    assert "| quad2 | **idle** |" in text
    assert "BELOW" not in fleet_markdown(VEHICLES, snaps, min_separation_m=1.0)
    assert "**waiting**" in fleet_markdown(VEHICLES, {"quad1": snaps["quad1"]})
