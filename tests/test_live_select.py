"""The live service's mission and controller selectors (``select_mission``/``select_controller``).

The service runs for real (``LiveService.run`` on its own thread and asyncio loop, a real MCAP
log, real sockets) with nobody on the other end: no PX4 on its MAVLink port and no mocap on its
private zenoh port, so it sits on the ground, disarmed, in ``idle``, which is where a selection
is allowed. Commands go in through ``submit`` as the dashboard's do; what the service did is
read from its snapshots, its mission views and the log written to disk.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.flight_fsm import STATES, FsmState, reconfigure_refusal
from groundstation.core.live_view import LiveSnapshot, MissionView, OperatorCommand, mission_view
from groundstation.core.pipeline import TickResult
from groundstation.core.signals import PoseSample
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mcap_log import read_log
from groundstation.edges.ports import free_port
from groundstation.live.service import LiveService
from groundstation.live.settings import LiveSettings
from groundstation.live.stats import LiveStats

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(60)


def mission_file(directory: Path, stem: str, *, rate_hz: float) -> Path:
    """A copy of the repository's mission ``stem`` flown at ``rate_hz``."""
    text = (REPO / "missions" / f"{stem}.toml").read_text()
    text, n = re.subn(r"^rate_hz = [0-9.]+", f"rate_hz = {rate_hz}", text, count=1, flags=re.M)
    assert n == 1
    path = directory / f"{stem}.toml"
    path.write_text(text)
    return path


@dataclass
class Running:
    """A live service on its own thread, with what it showed its views."""

    service: LiveService
    log_path: Path
    thread: threading.Thread
    snapshots: list[LiveSnapshot] = field(default_factory=list)
    views: list[MissionView] = field(default_factory=list)
    exit_code: list[int] = field(default_factory=list)

    def send(self, kind: str, arg: str = "") -> None:
        self.service.submit(OperatorCommand(kind, arg, client_id=1))

    def on_loop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the service's loop (between its ticks)."""
        loop = self.service._loop
        assert loop is not None
        loop.call_soon_threadsafe(fn)

    def wait_for(self, what: str, ok: Callable[[], Any], timeout_s: float = 10.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = ok()
            if value:
                return value
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}; last result: {self.result()!r}")

    def result(self) -> str:
        return self.snapshots[-1].last_command_result if self.snapshots else ""

    def wait_result(self, prefix: str, timeout_s: float = 10.0) -> str:
        """The service's last command result once it starts with ``prefix``."""
        return str(
            self.wait_for(
                f"a result starting {prefix!r}",
                lambda: self.result() if self.result().startswith(prefix) else None,
                timeout_s,
            )
        )

    def stop(self) -> int:
        """Stop the service (as SIGINT would, on the ground) and wait for its log to close."""
        if self.thread.is_alive():
            self.on_loop(self.service.request_stop)
            self.thread.join(timeout=30.0)
        assert not self.thread.is_alive(), "the service did not stop"
        return self.exit_code[0]


@pytest.fixture
def start(tmp_path: Path) -> Iterator[Callable[..., Running]]:
    """Starts a service on ``mission`` with ``controller``; every one is stopped at teardown."""
    cal_dir = make_calibration_dir(
        tmp_path / "calibration",
        zenoh_port=free_port(socket.SOCK_STREAM),
        source=REPO / "calibration",
    )
    cal = load_calibration(str(cal_dir))
    mocap = load_mocap_config(cal_dir / "mocap.toml")
    started: list[Running] = []

    def make(mission: Path, controller: str) -> Running:
        log_path = tmp_path / f"live-{len(started)}.mcap"
        settings = LiveSettings(
            mission=load_mission(mission),
            controller=controller,
            calibration=cal,
            mocap=mocap,
            link=Px4LinkConfig(url=f"udpin://127.0.0.1:{free_port()}"),
            log_path=log_path,
            auto=False,
        )
        snapshots: list[LiveSnapshot] = []
        views: list[MissionView] = []
        service = LiveService(settings, views=[snapshots.append], mission_view=views.append)
        exit_code: list[int] = []
        thread = threading.Thread(
            target=lambda: exit_code.append(asyncio.run(service.run())), daemon=True
        )
        run = Running(service, log_path, thread, snapshots, views, exit_code)
        started.append(run)
        thread.start()
        run.wait_for("the service's first snapshot", lambda: snapshots and views)
        return run

    try:
        yield make
    finally:
        for run in started:
            run.stop()


def events(log_path: Path, kind: str) -> list[str]:
    return [e["message"] for e in read_log(log_path).topic("/events") if e["kind"] == kind]


# ------------------------------------------------------------------------------ pure parts


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("armed", [False, True])
def test_only_the_ground_disarmed_states_allow_a_new_selection(state: str, armed: bool) -> None:
    reason = reconfigure_refusal(state, armed)
    if state in ("idle", "landed") and not armed:
        assert reason == ""
    else:
        assert reason, (state, armed)
        assert "\n" not in reason
    if state == "trial":
        assert reason.startswith("trial running")
    if state in ("idle", "landed") and armed:
        assert reason == "PX4 reports armed: disarm first"


def test_period_jitter_leaves_out_the_pair_across_a_rate_change() -> None:
    st = LiveStats(period_s=0.025)
    for t, p in zip(
        [0.0, 0.05, 0.1, 0.137, 0.162, 0.187], [0.05, 0.05, 0.05, 0.025, 0.025, 0.025], strict=True
    ):
        st.tick_started(t, p, t)
    assert st.period_jitter_s.count == 4
    assert st.period_jitter_s.max == pytest.approx(0.0, abs=1e-12)


def test_the_mission_view_starts_a_takeoff_on_the_floor() -> None:
    view = mission_view(load_mission(REPO / "missions" / "takeoff.toml"))
    assert view.name == "takeoff"
    assert view.reference_path_world_m[0] == (0.0, 0.0, 0.0)
    assert view.reference_path_world_m[-1][2] == pytest.approx(1.0)
    assert view.geofence_max_m == (1.5, 1.5, 2.0)


# ------------------------------------------------------------------------------ the service


def test_a_selection_on_the_ground_rebuilds_the_pipeline_at_the_new_rate_and_is_logged(
    start: Callable[..., Running], tmp_path: Path
) -> None:
    circle = mission_file(tmp_path, "circle", rate_hz=20.0)
    takeoff = mission_file(tmp_path, "takeoff", rate_hz=40.0)
    run = start(circle, "lqr")
    svc = run.service
    assert run.views[-1].name == "circle" and svc.stats.period_s == pytest.approx(0.05)
    assert run.snapshots[-1].mission_source == str(circle)
    old_pipeline = svc.pipeline

    run.send("select_mission", str(takeoff))
    accepted = run.wait_result("select_mission: accepted")
    assert "takeoff" in accepted and "40 Hz" in accepted and "lqr" in accepted
    assert svc.s.mission.name == "takeoff" and svc.s.mission.rate_hz == 40.0
    assert svc.stats.period_s == pytest.approx(0.025)
    assert svc.pipeline is not None and svc.pipeline is not old_pipeline
    assert svc.pipeline.controller.period_s == pytest.approx(0.025)
    assert svc.pipeline.reference.mission is svc.s.mission
    view = run.wait_for("the new mission view", lambda: run.views[-1].name == "takeoff" or None)
    assert view
    assert run.views[-1].geofence_max_m == (1.5, 1.5, 2.0)
    assert run.views[-1].fan_position_world_m is None
    run.wait_for(
        "a snapshot of the new mission", lambda: run.snapshots[-1].mission_name == "takeoff"
    )
    assert run.snapshots[-1].mission_source == str(takeoff)

    run.send("select_controller", "tube-mpc")
    accepted = run.wait_result("select_controller: accepted")
    assert "with tube-mpc" in accepted
    assert svc.s.controller == "tube-mpc" and svc.s.mission.name == "takeoff"
    assert type(svc.pipeline.controller).__name__ == "TubeMpcController"
    assert svc.pipeline.controller.period_s == pytest.approx(0.025)
    run.wait_for(
        "a snapshot of the new controller", lambda: run.snapshots[-1].controller == "tube-mpc"
    )
    # The ticks (state machine on the ground) run on the new grid.
    t_mark = svc.stats.recent_tick_t_s[-1]
    n = svc.stats.ticks
    run.wait_for("ten more ticks", lambda: svc.stats.ticks > n + 10)
    after = [t for t in list(svc.stats.recent_tick_t_s) if t > t_mark]
    assert float(np.median(np.diff(after))) == pytest.approx(0.025, abs=0.004)
    assert run.stop() == 0

    log = read_log(run.log_path)
    assert log.complete
    selections = events(run.log_path, "selection")
    assert len(selections) == 2
    first_line, detail = selections[0].split("\n", 1)
    assert first_line.startswith("mission takeoff (") and first_line.endswith("with lqr")
    records = json.loads(detail)
    assert records["mission"]["name"] == "takeoff"
    assert records["mission"]["text"] == takeoff.read_text()
    assert records["mission"]["rate_hz"] == "40.0"
    assert records["controller"]["name"] == "lqr"
    records = json.loads(selections[1].split("\n", 1)[1])
    assert records["controller"]["name"] == "tube-mpc"
    assert "horizon" in records["controller"]["config"]
    assert len(events(run.log_path, "selecting")) == 2
    assert events(run.log_path, "refused") == []


def test_a_bad_mission_file_is_refused_in_one_line_and_nothing_changes(
    start: Callable[..., Running], tmp_path: Path
) -> None:
    circle = mission_file(tmp_path, "circle", rate_hz=30.0)
    bad = tmp_path / "bad.toml"
    bad.write_text(circle.read_text().replace("rate_hz = 30.0", "rate_hz = -5.0"))
    run = start(circle, "lqr")
    svc = run.service
    pipeline, views = svc.pipeline, len(run.views)

    for arg, says in (
        (str(bad), "rate_hz"),
        (str(tmp_path / "missing.toml"), "cannot read file"),
        ("", "no mission file given"),
    ):
        run.send("select_mission", arg)
        refused = run.wait_result("select_mission: refused")
        assert "\n" not in refused and says in refused, refused
        if arg:
            assert arg in refused  # names the file
        run.send("land")  # clears the result: the next refusal is a new one
        run.wait_result("land: accepted")

    run.send("select_controller", "warp-drive")
    refused = run.wait_result("select_controller: refused")
    assert refused == (
        "select_controller: refused: unknown controller 'warp-drive' "
        "(allowed: tube-mpc, mpc, lqr, pid, px4)"
    )
    assert svc.s.mission.name == "circle" and svc.s.controller == "lqr"
    assert svc.pipeline is pipeline and svc.stats.period_s == pytest.approx(1 / 30)
    assert len(run.views) == views
    assert run.stop() == 0
    assert events(run.log_path, "selection") == []
    assert len(events(run.log_path, "refused")) == 4


def test_a_selection_is_refused_while_flying_with_the_reason(
    start: Callable[..., Running], tmp_path: Path
) -> None:
    circle = mission_file(tmp_path, "circle", rate_hz=30.0)
    takeoff = mission_file(tmp_path, "takeoff", rate_hz=30.0)
    run = start(circle, "lqr")
    svc = run.service

    def in_the_air(state: str, kind: str, arg: str) -> Callable[[], None]:
        # The state machine as it is mid-flight, and the command, in one loop callback: the next
        # tick sees both (without a vehicle the state machine then aborts, which is fine here).
        def put() -> None:
            svc.tick.fsm.memory = FsmState(state=state, since_s=svc._clock())
            svc._commands.append(OperatorCommand(kind, arg, 1))

        return put

    for state, kind, arg, reason in (
        ("trial", "select_mission", str(takeoff), "trial running"),
        ("takeoff", "select_controller", "pid", "flying (takeoff)"),
        ("armed", "select_mission", str(takeoff), "flight state armed"),
        ("preflight", "select_controller", "pid", "flight state preflight"),
    ):
        run.on_loop(in_the_air(state, kind, arg))
        refused = run.wait_result(f"{kind}: refused: {reason}")
        assert "on the ground, disarmed" in refused
        svc_state = svc.s
        assert svc_state.mission.name == "circle" and svc_state.controller == "lqr"
        run.on_loop(lambda: setattr(svc.tick.fsm, "memory", FsmState()))
    assert run.stop() == 0
    assert events(run.log_path, "selection") == []
    refusals = events(run.log_path, "refused")
    assert len(refusals) == 4 and all("refused" in r for r in refusals)


def test_the_build_runs_off_the_loop_and_arming_waits_for_it(
    start: Callable[..., Running], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import groundstation.live.selection as live

    real_build = live.build_selection
    threads: list[str] = []

    def slow_build(*args: Any) -> Any:
        # A tube design that takes long (a slow machine): the loop must not wait for it.
        threads.append(threading.current_thread().name)
        time.sleep(0.6)
        return real_build(*args)

    monkeypatch.setattr(live, "build_selection", slow_build)
    circle = mission_file(tmp_path, "circle", rate_hz=30.0)
    run = start(circle, "lqr")
    svc = run.service
    run.send("select_controller", "tube-mpc")
    run.send("arm")
    run.send("select_mission", str(circle))
    run.wait_result("select_controller: accepted")
    assert run.stop() == 0

    assert threads == ["selection-build_0"]
    log = read_log(run.log_path)
    (t_asked,) = [e["t_s"] for e in log.topic("/events") if e["kind"] == "selecting"]
    (t_done,) = [e["t_s"] for e in log.topic("/events") if e["kind"] == "selection"]
    assert t_done - t_asked >= 0.6
    # The state machine kept ticking at its rate meanwhile (a loop blocked by the build: none).
    ticks = [t for t in list(svc.stats.recent_tick_t_s) if t_asked < t < t_done]
    assert len(ticks) >= 0.5 * 30.0 * (t_done - t_asked), len(ticks)
    refusals = events(run.log_path, "refused")
    assert refusals == [
        "arm: refused: tube-mpc for circle is being built: try again when it is accepted",
        "select_mission: refused: tube-mpc for circle is still being built: try again when it "
        "is done",
    ]
    assert len(events(run.log_path, "selection")) == 1


def test_switching_away_from_tube_mpc_leaves_no_tube_on_the_dashboard(
    start: Callable[..., Running], tmp_path: Path
) -> None:
    circle = mission_file(tmp_path, "circle", rate_hz=30.0)
    run = start(circle, "tube-mpc")
    svc = run.service
    pipeline = svc.pipeline
    assert pipeline is not None
    done: list[TickResult] = []

    def last_flight_tick() -> None:
        # What the last tick of a Tube-MPC flight leaves behind: a nominal plan and a tube.
        t = svc._clock()
        p = pipeline.reference.start_position()
        pipeline.on_pose(PoseSample(t_s=t, p_world_m=p, q_world_body=np.array([1.0, 0, 0, 0])))
        res = pipeline.tick(t, 0.0)
        assert res is not None
        svc.tick.last_control = res
        done.append(res)

    run.on_loop(last_flight_tick)
    run.wait_for("the tube in a snapshot", lambda: run.snapshots[-1].tube_halfwidth_m is not None)
    assert done[0].output.diagnostics.tube_halfwidth_m is not None
    run.send("select_controller", "lqr")
    run.wait_result("select_controller: accepted")
    snap = run.wait_for(
        "a snapshot with lqr",
        lambda: run.snapshots[-1] if run.snapshots[-1].controller == "lqr" else None,
    )
    assert snap.tube_halfwidth_m is None and snap.nominal_p_world_m == ()
    assert snap.tube_violations == 0
    assert run.stop() == 0
