"""Replay on a virtual wall clock (speed, pause, seek) into live views, and the open-loop
counterfactual re-run of a controller."""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from groundstation.analysis.arrays import load_log
from groundstation.analysis.replay import Player, SnapshotState, counterfactual
from groundstation.analysis.segment import mission_of_log, trial_metrics
from groundstation.cli import replay as cmd_replay
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.px4_position import Px4PositionControl, default_gains
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.live_view import LiveSnapshot, MissionView
from groundstation.core.missions import Reference
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import read_log
from groundstation.errors import LogError
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    text = (MISSIONS / "takeoff.toml").read_text().replace("duration_s = 12.0", "duration_s = 4.0")
    p = tmp_path_factory.mktemp("replay") / "takeoff-pid.mcap"
    run_sim(
        SimSetup(parse_mission(text, "takeoff"), "pid", 4, PAPER_VEHICLE, ControllersConfig()), p
    )
    return p


class VirtualClock:
    """Wall time that only moves when the player sleeps; ``at`` schedules actions."""

    def __init__(self) -> None:
        self.now = 100.0
        self.start = self.now
        self.actions: list[tuple[float, Callable[[], None]]] = []

    def __call__(self) -> float:
        return self.now

    async def sleep(self, dt: float) -> None:
        assert dt >= 0.0
        self.now += max(dt, 1e-4)
        due = [a for a in self.actions if a[0] <= self.now - self.start]
        self.actions = [a for a in self.actions if a[0] > self.now - self.start]
        for _, act in due:
            act()

    def at(self, wall_s: float, act: Callable[[], None]) -> None:
        self.actions.append((wall_s, act))


class RecordingView:
    def __init__(self) -> None:
        self.snaps: list[tuple[float, LiveSnapshot]] = []
        self.missions: list[MissionView] = []
        self.clock: VirtualClock | None = None

    def update(self, s: LiveSnapshot) -> None:
        self.snaps.append((self.clock.now if self.clock else 0.0, s))

    def show_mission(self, view: MissionView) -> None:
        self.missions.append(view)


def make_player(
    log: Path, speed: float
) -> tuple[Player, VirtualClock, RecordingView, list[tuple[str, float]]]:
    clock = VirtualClock()
    view = RecordingView()
    view.clock = clock
    got: list[tuple[str, float]] = []
    player = Player(
        read_log(log),
        views=[view],
        sinks=[lambda topic, t, m: got.append((topic, t))],
        speed=speed,
        clock=clock,
        sleep=clock.sleep,
    )
    return player, clock, view, got


def test_plays_everything_in_order_at_the_speed_factor(log: Path) -> None:
    player, clock, view, got = make_player(log, speed=4.0)
    asyncio.run(player.run())
    raw = read_log(log)
    assert got == [(topic, t) for t, topic, _ in raw.merged()]
    span = player.end_t_s - player.start_t_s
    assert clock.now - clock.start == pytest.approx(span / 4.0, abs=0.06)
    # Snapshots at >= 10 Hz of wall time, ending on the last state.
    wall = np.array([w for w, _ in view.snaps])
    assert np.max(np.diff(wall)) <= 0.1 + 1e-9
    last = view.snaps[-1][1]
    pose = raw.topic("/mocap/quad/pose")[-1]["pose"]["position"]
    assert last.p_world_m == (pose["x"], pose["y"], pose["z"])
    assert last.flight_state == "landing" and last.controller == "pid"
    assert view.missions and view.missions[0].name == "takeoff"


def test_pause_holds_the_position_and_resume_continues(log: Path) -> None:
    player, clock, view, _ = make_player(log, speed=1.0)
    held: list[float] = []
    clock.at(1.0, player.pause)
    clock.at(2.0, lambda: held.append(player.position_t_s))
    clock.at(3.0, lambda: held.append(player.position_t_s))
    clock.at(3.0, player.resume)
    asyncio.run(player.run())
    assert held[0] == held[1]
    assert held[0] == pytest.approx(player.start_t_s + 1.0, abs=0.06)
    span = player.end_t_s - player.start_t_s
    assert clock.now - clock.start == pytest.approx(span + 2.0, abs=0.06)
    # Views keep getting (unchanged) snapshots while paused.
    paused = [s.t_s for w, s in view.snaps if clock.start + 1.1 < w < clock.start + 2.9]
    assert len(paused) >= 15 and len(set(paused)) == 1


def test_seek_and_speed_change(log: Path) -> None:
    player, clock, view, got = make_player(log, speed=1.0)
    clock.at(0.5, lambda: player.seek(3.0))
    clock.at(0.6, lambda: player.set_speed(10.0))
    asyncio.run(player.run())
    times = [t for _, t in got]
    assert not any(player.start_t_s + 0.6 < t < 3.0 for t in times)  # skipped by the seek
    remaining = player.end_t_s - 3.0
    assert clock.now - clock.start == pytest.approx(0.6 + (remaining - 0.1) / 10.0, abs=0.06)
    # Seeking back rebuilds the state as it was then.
    player.seek(1.0)
    raw = read_log(log)
    before = [m for t, topic, m in raw.merged() if topic == "/mocap/quad/pose" and t <= 1.0][-1]
    snap = view.snaps[-1][1]
    assert snap.t_s == 1.0 and snap.p_world_m == tuple(before["pose"]["position"][k] for k in "xyz")
    assert snap.mocap_rate_hz == pytest.approx(120.0, abs=2.0)


def test_player_rejects_bad_speed(log: Path) -> None:
    with pytest.raises(ValueError, match="speed"):
        Player(read_log(log), speed=0.0)


def test_counterfactual_same_controller_reproduces_the_commands(log: Path, tmp_path: Path) -> None:
    res = counterfactual(log, "pid", tmp_path / "cf.mcap")
    assert res.ticks > 100 and res.accel_diff_max_mps2 == 0.0
    a, b = load_log(log), load_log(res.out_path)
    for key in ("a_world_mps2", "q_world_body", "thrust_n", "thrust_normalized"):
        assert np.array_equal(a["/control/setpoint"][key], b["/control/setpoint"][key])
    assert (
        b.metadata["run"]["driver"] == "replay"
        and b.metadata["run"]["original_controller"] == "pid"
    )
    assert [m["kind"] for m in b.raw.topic("/events")] == [
        m["kind"] for m in a.raw.topic("/events")
    ]


def test_counterfactual_other_controller_differs_and_is_not_a_flight(
    log: Path, tmp_path: Path
) -> None:
    res = counterfactual(log, "lqr", tmp_path / "cf.mcap")
    assert res.accel_diff_rms_mps2 > 0.01 and res.controller == "lqr"
    out = load_log(res.out_path)
    assert out.metadata["controller"]["name"] == "lqr"
    assert np.array_equal(out["/estimate"]["p_world_m"], load_log(log)["/estimate"]["p_world_m"])
    with pytest.raises(LogError, match="mocap"):
        from groundstation.analysis.segment import mission_of_log

        trial_metrics(out, mission_of_log(out))


def test_counterfactual_logs_the_tick_record_channels(log: Path, tmp_path: Path) -> None:
    res = counterfactual(log, "tube-mpc", tmp_path / "cf.mcap")
    src, out = read_log(log), read_log(res.out_path)
    # The flown estimates and references go out again message for message.
    assert out.topic("/estimate") == src.topic("/estimate")
    assert out.topic("/reference") == src.topic("/reference")
    per_tick = ("/control/setpoint", "/control/diagnostics", "/control/nominal", "/control/tube")
    for topic in per_tick:
        assert len(out.topic(topic)) == res.ticks, topic
    assert "tube_box_excess" in out.topic("/control/diagnostics")[-1]
    # The Foxglove views, as the fast sim logs them: every third 30 Hz tick, the reference once.
    for topic in ("/tf", "/scene", "/control/error"):
        assert len(out.topic(topic)) == res.ticks // 3, topic
    assert len(out.topic("/scene/reference")) == 1
    assert out.topic("/tf")[0]["transforms"][0]["child_frame_id"] == "quad"


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cmd_replay.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_cmd_replay_plays_and_reruns(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = parse(["replay", str(log), "--speed", "1000", "--quiet"])
    assert args.func(args) == 0
    assert "played" in capsys.readouterr().out
    png = tmp_path / "overlay.png"
    out = tmp_path / "cf.mcap"
    args = parse(["replay", str(log), "--controller", "lqr", "--out", str(out), "--plot", str(png)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "re-ran lqr (flown: pid)" in text and out.exists()
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_counterfactual_px4_is_px4_s_cascade_on_the_logged_ticks(log: Path, tmp_path: Path) -> None:
    res = counterfactual(log, "px4", tmp_path / "cf.mcap")
    src, out = read_log(log), read_log(res.out_path)
    assert res.controller == "px4" and res.original_controller == "pid" and res.fallbacks == 0
    assert res.ticks == len(src.topic("/estimate")) and res.accel_diff_rms_mps2 > 0.01
    diag = out.topic("/control/diagnostics")
    assert {d["controller"] for d in diag} == {"px4"} and {d["status"] for d in diag} == {"px4"}
    assert out.topic("/control/nominal") == [] and out.topic("/control/tube") == []
    assert out.metadata["controller"]["name"] == "px4"
    # Tick by tick, PX4's cascade on the logged estimate with the reference at the tick as its
    # position target (integrators carried over the log's tick spacing).
    mission = mission_of_log(load_log(log))
    cascade, gains = Px4PositionControl(), default_gains(PAPER_VEHICLE.hover_throttle)
    ref = Reference(mission)
    last_t = None
    for e, r, sp in zip(
        src.topic("/estimate"), src.topic("/reference"), out.topic("/control/setpoint"), strict=True
    ):
        t = float(e["t_s"])
        dt = 1.0 / mission.rate_hz if last_t is None else t - last_t
        last_t = t
        x = ref.sample(float(r["mission_t_s"]))
        cmd = cascade.update(
            dt,
            tuple(e["p_world_m"]),
            tuple(e["v_world_mps"]),
            tuple(x.p_world_m.tolist()),
            tuple(x.v_world_mps.tolist()),
            tuple(x.a_world_mps2.tolist()),
            x.yaw_rad,
            gains,
        )
        assert sp["thrust_normalized"] == pytest.approx(cmd.thrust_normalized, abs=1e-9)
        assert sp["q_world_body"] == pytest.approx(list(cmd.q_world_body_sp), abs=1e-9)
        assert sp["a_world_mps2"] == pytest.approx(
            list(cascade.acceleration_sp_world_mps2), abs=1e-9
        )


def test_cmd_replay_accepts_px4(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cf.mcap"
    args = parse(["replay", str(log), "--controller", "px4", "--out", str(out)])
    assert args.func(args) == 0
    assert "re-ran px4 (flown: pid)" in capsys.readouterr().out and out.exists()


@pytest.mark.parametrize(
    ("kinds", "state", "armed"),
    [
        # A sim log: its event kinds map to states.
        (["sim_start", "trial_start"], "trial", True),
        (["sim_start", "trial_start", "trial_end", "landed"], "landed", False),
        # A live log names each state; its trial_end (here: ended by a hold) is no landing.
        (["state:preflight", "state:armed", "state:takeoff", "state:trial"], "trial", True),
        (["state:takeoff", "state:trial", "state:loiter", "trial_end"], "loiter", True),
        (["state:trial", "state:hold"], "hold", True),
        (["state:trial", "state:px4_land"], "px4_land", True),
        (["state:trial", "state:px4_land", "state:landed"], "landed", False),
        (["state:trial", "state:bogus"], "trial", True),
    ],
)
def test_replayed_state_and_armed_follow_the_events(
    kinds: list[str], state: str, armed: bool
) -> None:
    s = SnapshotState("circle", "tube-mpc")
    for i, kind in enumerate(kinds):
        s.feed("/events", float(i), {"kind": kind, "message": ""})
    snap = s.snapshot(float(len(kinds)))
    assert (snap.flight_state, snap.armed) == (state, armed)
