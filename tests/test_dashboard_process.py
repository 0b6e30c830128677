"""The dashboard in its own process: start-up errors come back as one line, the page is served,
and a dashboard process that dies leaves the service's calls harmless."""

from __future__ import annotations

import socket
import urllib.request

import pytest

from groundstation.core.live_view import MissionView
from groundstation.edges.dashboard import DashboardConfig, DashboardError
from groundstation.edges.dashboard.process import DashboardProcess

MISSIONS = ["missions/circle.toml"]
CONTROLLERS = ["lqr"]


def test_a_busy_port_comes_back_from_the_child_as_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        dash = DashboardProcess(DashboardConfig(port=port), lambda c: None, MISSIONS, CONTROLLERS)
        with pytest.raises(
            DashboardError, match=f"port {port} on 127.0.0.1 is already in use"
        ) as e:
            dash.start()
        assert "\n" not in str(e.value)
        dash.stop()


def test_the_child_serves_the_page_and_a_dead_child_leaves_the_calls_harmless() -> None:
    dash = DashboardProcess(DashboardConfig(port=0), lambda c: None, MISSIONS, CONTROLLERS)
    dash.start()
    try:
        with urllib.request.urlopen(dash.url, timeout=30) as page:
            assert page.status == 200
        view = MissionView(
            name="circle",
            reference_path_world_m=((0.0, 0.0, 1.0), (1.0, 0.0, 1.0)),
            geofence_min_m=(-1.8, -1.8, 0.0),
            geofence_max_m=(1.8, 1.8, 2.0),
            fan_position_world_m=None,
            fan_direction_world=None,
        )
        dash.show_mission(view)
        dash._proc.kill()  # the dashboard process dies mid-flight
        dash._proc.join(timeout=10)
        for _ in range(2 * 8 + 1):  # more than the queue holds: never blocks, never raises
            dash.show_mission(view)
    finally:
        dash.stop()
    dash.stop()  # idempotent
