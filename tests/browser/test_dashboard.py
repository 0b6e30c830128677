"""The viser dashboard in a real headless Chromium, plus its pieces that need no browser.

Browser tests read what the page shows (text, button states), what the client received (viser's
scene tree, exposed on ``window.__viserSceneTree``) and what it drew (screenshot pixels).
"""

from __future__ import annotations

import io
import socket
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image
from playwright.sync_api import Browser, BrowserContext, Page, ViewportSize, expect

from groundstation.analysis.dashboard_preview import FakeFlight, LogTrack, PreviewRig, mission_view
from groundstation.config.mission_loader import load_mission
from groundstation.core.live_view import LiveSnapshot, OperatorCommand
from groundstation.edges.dashboard import (
    Dashboard,
    DashboardConfig,
    DashboardError,
    check_port_free,
    geometry,
    is_loopback,
)
from groundstation.edges.dashboard.history import PlotHistory, Trail
from groundstation.edges.dashboard.scene import TUBE_RGB, TUBE_VIOLATION_RGB
from groundstation.errors import UsageError

REPO = Path(__file__).resolve().parents[2]
DOCS_SCREENSHOT = REPO / "docs" / "dashboard.png"
TUBE_PIXELS = 1500
"""Pixels of tube colour that count as 'the tube is drawn' (it covers ~8000 at this view)."""
VIEWPORT: ViewportSize = {"width": 1500, "height": 1000}
# The rig fixture (conftest.py) offers these in its selectors.
MISSIONS = ["missions/circle.toml", "missions/fan.toml"]
CONTROLLERS = ["lqr", "pid"]


# --- helpers --------------------------------------------------------------------------------


def open_dashboard(browser: Browser, url: str) -> tuple[BrowserContext, Page]:
    """A new browser context on the dashboard, once this client's controls are built."""
    ctx = browser.new_context(viewport=VIEWPORT)
    page = ctx.new_page()
    page.goto(url)
    page.get_by_text("You are client").wait_for(timeout=30_000)
    return ctx, page


def dismiss_notifications(page: Page) -> None:
    """Close viser's 'software WebGL' notice (headless Chromium renders in software)."""
    notice = page.get_by_text("Software WebGL rendering detected")
    if notice.count():
        closers = page.locator(".mantine-Notification-closeButton")
        for i in range(closers.count()):
            closers.nth(i).click()
        notice.wait_for(state="hidden", timeout=5_000)


def client_id_of(page: Page) -> int:
    """The viser client id a page was told ("You are client N.")."""
    text = page.get_by_text("You are client").first.inner_text()
    return int(text.rsplit("client", 1)[1].strip().rstrip(".").split()[0])


def wait_until(pred: Callable[[], bool], timeout_s: float = 10.0, what: str = "condition") -> None:
    """Poll ``pred`` until it holds; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _snapshot(t_s: float, *, violation: bool, flight_state: str = "trial") -> LiveSnapshot:
    """A Tube-MPC-like snapshot: 20 nominal points along x at 1 m, tube half-width 0.12 m."""
    nominal = tuple((-0.6 + 0.06 * i, 0.0, 1.0) for i in range(20))
    p = (nominal[0][0], 0.3 if violation else 0.02, 1.0)
    return LiveSnapshot(
        t_s=t_s,
        flight_state=flight_state,
        mission_name="circle",
        controller="tube-mpc",
        p_world_m=p,
        q_world_body=(1.0, 0.0, 0.0, 0.0),
        reference_p_world_m=nominal[0],
        nominal_p_world_m=nominal,
        tube_halfwidth_m=(0.12, 0.12, 0.12),
        tube_violation=violation,
        tube_violations=1 if violation else 0,
        position_error_m=(0.0, p[1], 0.0),
        thrust_n=3.1,
        solve_time_s=0.004,
        link_up=True,
        link_rate_hz=50.0,
        mocap_rate_hz=120.0,
        ev_rate_hz=30.0,
        px4_mode="OFFBOARD",
        armed=True,
        battery_pct=90.0,
        operator_client_id=-1,
        last_command_result="",
    )


def _scene_props(page: Page, name: str, prop: str) -> list[float] | None:
    """A prop of a scene node as the client holds it (None if the node is absent or hidden)."""
    result = page.evaluate(
        """([name, prop]) => {
            const node = window.__viserSceneTree.getState()[name];
            if (!node || !node.effectiveVisibility) return null;
            const v = node.message.props[prop];
            return v === undefined || v === null ? null : Array.from(v);
        }""",
        [name, prop],
    )
    return None if result is None else [float(v) for v in result]


def _vehicle_position(page: Page) -> list[float]:
    """Where the client drew the vehicle, world ENU, m."""
    pos = page.evaluate(
        """() => { const r = window.__viserMutable.nodeRefFromName['/vehicle'];
                   return r ? [r.position.x, r.position.y, r.position.z] : null; }"""
    )
    assert pos is not None, "the client has no /vehicle node"
    return [float(v) for v in pos]


def _scene_png(page: Page) -> bytes:
    """A screenshot of the 3D canvas only (the panel excluded), after two rendered frames."""
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
    box = page.evaluate(
        """() => { const b = window.__viserMutable.canvas.getBoundingClientRect();
                   return {x: b.x, y: b.y, width: b.width, height: b.height}; }"""
    )
    return page.screenshot(clip=box)


def _scene_png_with(page: Page, rgb: tuple[int, int, int], pixels: int) -> bytes:
    """A scene screenshot once at least ``pixels`` of colour ``rgb`` are drawn (software WebGL
    on a busy machine may render a few frames after the client took the update)."""
    deadline = time.monotonic() + 15.0
    while True:
        png = _scene_png(page)
        if _colour_pixels(png, rgb) >= pixels or time.monotonic() > deadline:
            return png
        time.sleep(0.2)


def _colour_pixels(png: bytes, rgb: tuple[int, int, int]) -> int:
    """Pixels whose hue is that of ``rgb`` (translucent over white keeps the channel order)."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    target = np.asarray(rgb, dtype=np.int32)
    order = np.argsort(target)  # weakest .. strongest channel of the target colour
    lo, mid, hi = (img[..., int(i)] for i in order)
    return int(np.count_nonzero((hi - lo > 30) & (hi - mid > 15) & (hi > 120)))


def _update_costs(dash: Dashboard, snapshots: list[LiveSnapshot], gap_s: float) -> list[float]:
    """Wall time of each update() call, s (calls spaced by ``gap_s``, as a loop would)."""
    costs = []
    for s in snapshots:
        t0 = time.perf_counter()
        dash.update(s)
        costs.append(time.perf_counter() - t0)
        time.sleep(gap_s)
    return costs


def _p99(values: list[float]) -> float:
    return float(np.percentile(values, 99))


def _confirm(page: Page, kind_label: str) -> None:
    """Click the flight button, then its modal's confirm button."""
    page.get_by_role("button", name=kind_label, exact=True).click()
    page.get_by_role("button", name=f"Confirm {kind_label.lower()}").click()


# --- browser tests --------------------------------------------------------------------------


def test_page_loads_with_scene_status_and_controls(rig: PreviewRig, browser: Browser) -> None:
    rig.start_feeding()
    ctx, page = open_dashboard(browser, rig.url)
    try:
        expect(page.get_by_text("Flight: idle")).to_be_visible(timeout=10_000)
        expect(page.get_by_role("button", name="Take control")).to_be_enabled()
        for label in ("Arm", "Take off", "Start trial", "Land", "Abort"):
            expect(page.get_by_role("button", name=label, exact=True)).to_be_disabled()
        assert page.evaluate("() => !!window.__viserMutable.canvas")
        wait_until(
            lambda: _scene_props(page, "/mission/geofence", "points") is not None,
            what="the geofence in the client's scene",
        )
        assert _scene_props(page, "/mission/reference", "points") is not None
        assert _scene_props(page, "/mission/fan_direction", "points") is None
        # A fan trial: the fan and its direction appear, the circle's path is replaced.
        rig.dashboard.show_mission(mission_view(load_mission(REPO / "missions" / "fan.toml")))
        wait_until(
            lambda: _scene_props(page, "/mission/fan_direction", "points") is not None,
            what="the fan's arrow",
        )
        arrow = _scene_props(page, "/mission/fan_direction", "points")
        assert arrow is not None
        np.testing.assert_allclose(arrow, [-1.5, 0.0, 1.0, -0.9, 0.0, 1.0], atol=1e-6)
        # viser's share-URL button is off: no tunnel can be requested from the page.
        expect(page.get_by_role("button", name="Share")).to_have_count(0)
    finally:
        ctx.close()


def test_scene_draws_the_tube_and_tints_it_red_outside(rig: PreviewRig, browser: Browser) -> None:
    ctx, page = open_dashboard(browser, rig.url)
    try:
        dismiss_notifications(page)
        rig.dashboard.update(_snapshot(1.0, violation=False))
        wait_until(
            lambda: _scene_props(page, "/tube", "batched_colors") == list(map(float, TUBE_RGB)),
            what="the tube in its inside colour",
        )
        positions = _scene_props(page, "/tube", "batched_positions")
        assert positions is not None and len(positions) == 20 * 3
        assert positions[:3] == pytest.approx([-0.6, 0.0, 1.0], abs=1e-6)
        inside_png = _scene_png_with(page, TUBE_RGB, TUBE_PIXELS)

        rig.dashboard.update(_snapshot(1.1, violation=True))
        wait_until(
            lambda: (
                _scene_props(page, "/tube", "batched_colors")
                == list(map(float, TUBE_VIOLATION_RGB))
            ),
            what="the tube tinted red",
        )
        outside_png = _scene_png_with(page, TUBE_VIOLATION_RGB, TUBE_PIXELS)
    finally:
        ctx.close()
    blue_in, red_in = (
        _colour_pixels(inside_png, TUBE_RGB),
        _colour_pixels(inside_png, TUBE_VIOLATION_RGB),
    )
    blue_out, red_out = (
        _colour_pixels(outside_png, TUBE_RGB),
        _colour_pixels(outside_png, TUBE_VIOLATION_RGB),
    )
    # The tube covers several thousand pixels; the world axes and the heading mark (the same in
    # both shots) are the only other blue and red things.
    assert blue_in - blue_out > TUBE_PIXELS, (blue_in, blue_out)
    assert red_out - red_in > TUBE_PIXELS, (red_in, red_out)


def test_buttons_send_commands_and_the_mode_shown_follows(
    rig: PreviewRig, browser: Browser
) -> None:
    rig.start_feeding()
    ctx, page = open_dashboard(browser, rig.url)
    try:
        dismiss_notifications(page)
        me = client_id_of(page)
        page.get_by_role("button", name="Take control").click()
        expect(page.get_by_text("Control: you")).to_be_visible()

        # Arm asks for confirmation: Cancel sends nothing.
        page.get_by_role("button", name="Arm", exact=True).click()
        page.get_by_role("button", name="Cancel").click()
        expect(page.get_by_text("arm: cancelled")).to_be_visible()
        assert rig.flight.commands == []

        _confirm(page, "Arm")
        expect(page.get_by_text("Flight: armed")).to_be_visible()
        assert rig.flight.commands == [OperatorCommand("arm", "", me)]

        # A refused request shows the state machine's reason.
        page.get_by_role("button", name="Start trial").click()
        expect(page.get_by_text("start_trial: refused: take off first")).to_be_visible()

        page.get_by_role("button", name="Take off").click()
        expect(page.get_by_text("Flight: takeoff")).to_be_visible()
        time.sleep(rig.flight.takeoff_s + 0.2)
        page.get_by_role("button", name="Start trial").click()
        expect(page.get_by_text("Flight: trial")).to_be_visible()
        expect(page.get_by_text("PX4 mode: OFFBOARD")).to_be_visible()

        # The vehicle moves along the circle (the trial ramps its speed up over the first
        # seconds); meanwhile the plots fill, then the picture is kept for the README.
        before = _vehicle_position(page)
        time.sleep(5.0)
        after = _vehicle_position(page)
        assert np.linalg.norm(np.subtract(after, before)) > 0.3, (before, after)
        DOCS_SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(DOCS_SCREENSHOT))

        page.get_by_role("button", name="Land", exact=True).click()
        expect(page.get_by_text("Flight: landing")).to_be_visible()
        page.get_by_role("button", name="Land", exact=True).click()  # idempotent
        expect(page.get_by_text("Flight: landed")).to_be_visible()
        expect(page.get_by_text("Last command: land: accepted")).to_be_visible()

        page.get_by_label("Controller").click()  # a Mantine combobox, not a <select>
        page.get_by_role("option", name="pid", exact=True).click()
        expect(page.get_by_text("controller: pid")).to_be_visible()

        _confirm(page, "Abort")
        wait_until(lambda: rig.flight.commands[-1].kind == "abort", what="the abort command")
        kinds = [c.kind for c in rig.flight.commands]
        assert kinds == [
            "arm",
            "start_trial",
            "takeoff",
            "start_trial",
            "land",
            "land",
            "select_controller",
            "abort",
        ]
        assert {c.client_id for c in rig.flight.commands} == {me}
        assert rig.flight.commands[6].arg == "pid"
    finally:
        ctx.close()
    assert DOCS_SCREENSHOT.stat().st_size > 10_000


def test_a_second_browser_cannot_arm_while_the_first_holds_control(
    rig: PreviewRig, browser: Browser
) -> None:
    rig.start_feeding()
    ctx1, page1 = open_dashboard(browser, rig.url)
    ctx2, page2 = open_dashboard(browser, rig.url)
    try:
        first, second = client_id_of(page1), client_id_of(page2)
        assert first != second
        page1.get_by_role("button", name="Take control").click()
        expect(page2.get_by_text(f"Control: client {first}")).to_be_visible()
        arm2 = page2.get_by_role("button", name="Arm", exact=True)
        expect(arm2).to_be_disabled()
        expect(page2.get_by_role("button", name="Take control")).to_be_disabled()
        arm2.click(force=True)  # a disabled button: nothing may come of it
        # A press that slips past the disabled state (a race with the update) is refused too.
        assert rig.dashboard.handle_request(second, "arm") is False
        expect(page2.get_by_text(f"arm: refused: client {first} holds control")).to_be_visible()
        assert rig.flight.commands == []
        assert rig.dashboard.refusals == 1

        _confirm(page1, "Arm")
        expect(page2.get_by_text("Flight: armed")).to_be_visible()
        assert rig.flight.commands == [OperatorCommand("arm", "", first)]

        # The operator leaves: control is free, the watcher may take it.
        ctx1.close()
        expect(page2.get_by_text("Control: nobody")).to_be_visible()
        page2.get_by_role("button", name="Take control").click()
        expect(page2.get_by_role("button", name="Land", exact=True)).to_be_enabled()
        assert rig.dashboard.operator_client_id == second
    finally:
        ctx2.close()


def test_browsers_connecting_and_leaving_mid_flight_leave_update_cheap(
    rig: PreviewRig, browser: Browser
) -> None:
    flight = rig.flight
    rig.start_feeding()
    base = rig.feeder.snapshot()
    snapshots = [replace(base, t_s=base.t_s + 1e-3 * i) for i in range(2000)]
    idle_costs = _update_costs(rig.dashboard, snapshots, gap_s=0.0005)

    ctx, page = open_dashboard(browser, rig.url)
    operator_cid = client_id_of(page)
    page.get_by_role("button", name="Take control").click()
    # Taking control reads the page's operator token first (a round trip to the browser).
    expect(page.get_by_text("Control: you")).to_be_visible(timeout=10_000)
    for kind in ("arm", "takeoff"):
        assert rig.dashboard.handle_request(operator_cid, kind)
    time.sleep(flight.takeoff_s + 0.2)
    assert rig.dashboard.handle_request(operator_cid, "start_trial")
    assert flight.status().state == "trial"
    commands_before = flight.commands
    one_costs = _update_costs(rig.dashboard, snapshots, gap_s=0.0005)

    # Four browsers connect while the operator's browser drops mid-trial. Playwright's sync API
    # is bound to this thread, so the connections are opened between measurement slices: each
    # slice overlaps the websocket handshake and scene replay of the page opened just before.
    pushed_before = rig.dashboard.frames_pushed
    crowd: list[BrowserContext] = []
    busy_costs: list[float] = []
    for i in range(4):
        # Small windows: each page renders the scene in software, on the same cores.
        c = browser.new_context(viewport={"width": 480, "height": 360})
        c.new_page().goto(rig.url, wait_until="commit")
        crowd.append(c)
        busy_costs += _update_costs(rig.dashboard, snapshots[i * 500 : (i + 1) * 500], 0.0005)
        if i == 1:
            ctx.close()
    wait_until(lambda: rig.dashboard.operator_client_id == -1, 30.0, "control released")
    wait_until(lambda: len(rig.dashboard.client_ids()) == 4, 30.0, "four clients connected")
    for c in crowd:
        c.close()

    assert flight.status().state == "trial", "a browser leaving changed the flight"
    assert flight.commands == commands_before, "a browser leaving sent a command"
    assert rig.dashboard.frames_pushed > pushed_before
    assert rig.dashboard.push_errors == 0
    for name, costs in (("idle", idle_costs), ("one", one_costs), ("busy", busy_costs)):
        print(
            f"update() with {name}: median {statistics.median(costs) * 1e6:.2f} us, "
            f"p99 {_p99(costs) * 1e6:.2f} us, max {max(costs) * 1e6:.1f} us, n {len(costs)}"
        )
        assert len(costs) >= 2000
        # update() stores a reference: microseconds, even while browsers come and go. The
        # bound leaves room for a shared CI machine preempting the thread now and then.
        assert statistics.median(costs) < 20e-6, (name, statistics.median(costs))
        assert _p99(costs) < 0.5e-3, (name, _p99(costs))


# --- no browser -----------------------------------------------------------------------------


def test_a_busy_port_is_one_clear_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(DashboardError, match=f"port {port} on 127.0.0.1 is already in use"):
            check_port_free("127.0.0.1", port)
        dash = Dashboard(DashboardConfig(port=port), lambda c: None, MISSIONS, CONTROLLERS)
        with pytest.raises(DashboardError) as err:
            dash.start()
        assert "\n" not in str(err.value)
        dash.stop()


def test_binding_another_interface_needs_the_explicit_flag(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(UsageError, match="not a loopback address"):
        DashboardConfig(host="0.0.0.0")
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")
    dash = Dashboard(
        DashboardConfig(host="0.0.0.0", port=0, allow_remote=True),
        lambda c: None,
        MISSIONS,
        CONTROLLERS,
    )
    dash.start()
    try:
        out = capsys.readouterr()
        assert "warning: dashboard listens on 0.0.0.0" in out.err
        assert out.out.count("dashboard: http://") == 1  # the URL, once, and no viser banner
    finally:
        dash.stop()


@pytest.mark.parametrize(
    ("field", "value"), [("update_hz", 0.0), ("update_hz", float("nan")), ("port", 70000)]
)
def test_config_rejects_bad_values(field: str, value: float) -> None:
    with pytest.raises(UsageError, match=field.split("_")[0]):
        DashboardConfig(**{field: value})  # type: ignore[arg-type]


def test_requests_without_control_are_refused_before_submit() -> None:
    sent: list[OperatorCommand] = []
    dash = Dashboard(DashboardConfig(port=0), sent.append, MISSIONS, CONTROLLERS)
    dash.start()
    try:
        assert dash.handle_request(7, "arm") is False
        assert dash.handle_request(-1, "land") is False
        assert dash.handle_request(7, "bogus") is False  # names no command: refused, not raised
        assert dash.handle_request(7, "stop") is False  # the service's own, never a view's
        assert sent == [] and dash.refusals == 4
    finally:
        dash.stop()


def test_update_without_a_browser_costs_microseconds() -> None:
    dash = Dashboard(DashboardConfig(port=0), lambda c: None, MISSIONS, CONTROLLERS)
    dash.start()
    try:
        snaps = [_snapshot(0.01 * i, violation=i % 7 == 0) for i in range(2000)]
        costs = _update_costs(dash, snaps, gap_s=0.0002)
        wait_until(lambda: dash.frames_pushed > 3, what="pushes")
    finally:
        dash.stop()
    assert statistics.median(costs) < 20e-6
    assert _p99(costs) < 0.5e-3


def test_fake_flight_walks_the_states_and_refuses_what_does_not_fit() -> None:
    now = [0.0]
    f = FakeFlight(MISSIONS, CONTROLLERS, "circle", "lqr", clock=lambda: now[0])
    f.set_trial_duration(10.0)

    def send(kind: str, arg: str = "") -> str:
        f.submit(OperatorCommand(kind, arg, 1))
        return f.status().last_result

    assert send("takeoff") == "takeoff: refused: arm first (state idle)"
    assert send("select_controller", "pid") == "select_controller: accepted"
    assert send("arm") == "arm: accepted" and f.status().armed
    assert send("takeoff") == "takeoff: accepted"
    assert send("start_trial") == "start_trial: refused: takeoff not finished"
    now[0] += f.takeoff_s
    assert send("start_trial") == "start_trial: accepted"
    assert send("select_mission", MISSIONS[1]).startswith("select_mission: refused")
    now[0] += 10.0
    assert f.status().state == "landing"  # the trial ended by itself
    assert send("land") == "land: accepted" and f.status().state == "landing"
    now[0] += f.landing_s
    assert f.status().state == "landed" and not f.status().armed
    assert send("land") == "land: accepted"
    assert send("select_mission", MISSIONS[1]) == "select_mission: accepted"
    assert f.status().mission_name == "fan" and f.status().controller == "pid"
    # A kind that names none cannot become a command (the dashboard's edge refuses it first).
    with pytest.raises(ValueError, match="bogus"):
        OperatorCommand("bogus")  # type: ignore[arg-type]
    assert len(f.commands) == 10


def test_log_track_synthesizes_a_tube_for_logs_without_one(circle_track: LogTrack) -> None:
    tr = circle_track
    assert tr.synthetic_tube
    n = tr.t_s.shape[0]
    assert tr.nominal_p_world_m.shape[0] == n and tr.nominal_p_world_m.shape[2] == 3
    assert tr.p_world_m.shape == (n, 3) and np.all(np.isfinite(tr.p_world_m))
    assert 100.0 < tr.mocap_rate_hz < 140.0
    # The synthetic nominal plan starts at the reference of its tick.
    np.testing.assert_allclose(tr.nominal_p_world_m[:, 0], tr.reference_p_world_m, atol=1e-9)
    view = mission_view(tr.mission)
    assert view.name == "circle" and len(view.reference_path_world_m) > 100
    radii = [np.hypot(p[0], p[1]) for p in view.reference_path_world_m[10:]]
    assert max(radii) == pytest.approx(1.0, abs=0.05)


def test_geometry_shapes() -> None:
    edges = geometry.box_edges((0.0, 0.0, 0.0), (1.0, 2.0, 3.0))
    assert edges.shape == (12, 2, 3)
    lengths = sorted(np.round(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1), 9))
    assert lengths == [1.0] * 4 + [2.0] * 4 + [3.0] * 4
    v, f = geometry.unit_cube_mesh()
    assert v.shape == (8, 3) and f.shape == (12, 3)
    # Outward winding: every face normal points away from the centre.
    for a, b, c in f:
        n = np.cross(v[b] - v[a], v[c] - v[a])
        assert float(n @ (v[a] + v[b] + v[c])) > 0.0
    colours = geometry.trail_colors(10, (0.0, 0.0, 0.0), (255.0, 255.0, 255.0))
    assert colours.shape == (10, 2, 3) and colours[0, 0, 0] == 255 and colours[-1, 1, 0] == 0


@given(st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda d: float(np.linalg.norm(d)) > 1e-3))
def test_quat_x_to_maps_x_onto_the_direction(d: tuple[float, float, float]) -> None:
    from groundstation.core.rotations import quat_rotate

    q = geometry.quat_x_to(d)
    assert float(np.linalg.norm(q)) == pytest.approx(1.0)
    x_rotated = np.asarray(quat_rotate(q, (1.0, 0.0, 0.0)))
    np.testing.assert_allclose(x_rotated, np.asarray(d) / np.linalg.norm(d), atol=1e-9)


def test_history_keeps_the_window_and_restarts_on_a_new_clock() -> None:
    h = PlotHistory(window_s=2.0, rate_hz=10.0)
    for i in range(100):
        h.add(_snapshot(0.1 * i, violation=False))
    t, cols = h.window()
    assert t[-1] == 0.0 and t[0] >= -2.0 and len(t) >= 20
    assert np.all(cols[:, 3] == 0.12)  # tube_x_m
    h.add(_snapshot(0.0, violation=False))  # a new run: the clock went back
    assert len(h.window()[0]) == 1
    tr = Trail(5)
    tr.add((1.0, 2.0, 3.0))
    line = tr.polyline()
    assert line.shape == (5, 3) and np.all(line == [1.0, 2.0, 3.0])
