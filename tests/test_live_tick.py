"""The live control tick on a fake clock: no sockets, no service, table-driven.

A :class:`ControlTick` is handed its instant, the estimate predicted to it, the newest pose and
PX4's state; what it sends, requests and logs is read from its output.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.estimator import PoseEstimator
from groundstation.core.flight_fsm import FlightState, FsmConfig, FsmState, Px4Request, Stream
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.rotations import yaw_of_quat
from groundstation.core.signals import Estimate
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.live.ending import run_end
from groundstation.live.selection import build_setup
from groundstation.live.settings import ExitCode, LiveSettings
from groundstation.live.tick import ControlTick, Output, Px4State, TickInputs
from groundstation.live.views import live_snapshot

REPO = Path(__file__).resolve().parents[1]
CAL = load_calibration(str(REPO / "calibration"))
MOCAP = load_mocap_config(REPO / "calibration" / "mocap.toml")
TAKEOFF = load_mission(REPO / "missions" / "takeoff.toml")
LEVEL_Q = np.array([1.0, 0.0, 0.0, 0.0])

FLYING = Px4State(link_up=True, armed=True, offboard=True, mode="OFFBOARD")
GROUND = Px4State(link_up=True, mode="POSCTL")


def settings(controller: str = "lqr") -> LiveSettings:
    return LiveSettings(
        mission=TAKEOFF,
        controller=controller,
        calibration=CAL,
        mocap=MOCAP,
        link=Px4LinkConfig(),
        log_path=Path("unused.mcap"),
    )


class NoPrediction(PoseEstimator):
    """An estimator that fails the test if the tick predicts by itself (it is given the
    estimate once, at its instant)."""

    def estimate(self, t_s: float) -> Any:
        raise AssertionError(f"the tick predicted the estimate itself at {t_s}")


def make_tick(controller: str = "lqr") -> ControlTick:
    s = settings(controller)
    return ControlTick(s, build_setup(s), NoPrediction(CAL.controllers.estimator))


def est(t: float, z: float, vz: float = 0.0, x: float = 0.0) -> Estimate:
    return Estimate(
        t_s=t,
        p_world_m=np.array([x, 0.0, z]),
        v_world_mps=np.array([0.0, 0.0, vz]),
        q_world_body=LEVEL_Q,
    )


def pose(t: float, z: float, x: float = 0.0, seq: int = 1) -> MocapSample:
    return MocapSample(
        body="quad1",
        seq=seq,
        t_source_s=t,
        t_arrival_s=t,
        latency_s=0.0,
        p_world_m=np.array([x, 0.0, z]),
        q_world_body=LEVEL_Q,
    )


def inputs(t: float, z: float, px4: Px4State, **kw: Any) -> TickInputs:
    x = kw.pop("x", 0.0)
    base = TickInputs(now_s=t, estimate=est(t, z, x=x), pose=pose(t, z, x=x), px4=px4)
    return replace(base, **kw)


# (name, state before, inputs, state after, output, phase, request, result part, event kind)
CASES = [
    (
        "arm with preflight passing streams the ground setpoint",
        FsmState(),
        inputs(1.0, 0.0, GROUND, command="arm"),
        FlightState.PREFLIGHT,
        Output.LEVEL,
        "ground",
        None,
        "arm: accepted",
        "state:preflight",
    ),
    (
        "arm with preflight failing is refused with the reason",
        FsmState(),
        inputs(1.0, 0.0, GROUND, command="arm", preflight_refusal="no fresh mocap"),
        FlightState.IDLE,
        Output.NOTHING,
        "none",
        None,
        "arm: refused: preflight: no fresh mocap",
        "refused",
    ),
    (
        "take-off runs the controller",
        FsmState(state=FlightState.ARMED),
        inputs(1.0, 0.0, FLYING, command="takeoff", x=0.5),
        FlightState.TAKEOFF,
        Output.CONTROL,
        "takeoff",
        None,
        "takeoff: accepted",
        "state:takeoff",
    ),
    (
        "on the ground at the take-off trial's start, take-off starts the trial",
        FsmState(state=FlightState.ARMED),
        inputs(1.0, 0.0, FLYING, command="takeoff"),
        FlightState.TRIAL,
        Output.CONTROL,
        "trial",
        None,
        "takeoff: accepted",
        "state:trial",
    ),
    (
        "a geofence breach hands to PX4 land",
        FsmState(state=FlightState.TRIAL),
        inputs(1.0, 1.0, FLYING, x=1.6),
        FlightState.PX4_LAND,
        Output.CONTROL,
        "trial",
        Px4Request.PX4_LAND,
        None,
        "fsm",
    ),
    (
        "the fence floor is loose by its margin",
        FsmState(state=FlightState.TRIAL),
        inputs(1.0, -0.15, FLYING),
        FlightState.TRIAL,
        Output.CONTROL,
        "trial",
        None,
        None,
        None,
    ),
    (
        "stale mocap in the air holds at hover thrust",
        FsmState(state=FlightState.TRIAL),
        replace(inputs(1.0, 1.0, FLYING), pose=pose(0.8, 1.0)),
        FlightState.HOLD,
        Output.LEVEL,
        "hold",
        None,
        None,
        "fsm",
    ),
    (
        "a landing below the touchdown height is flown by the touchdown loop",
        FsmState(state=FlightState.LANDING),
        inputs(1.0, 0.10, FLYING),
        FlightState.LANDING,
        Output.LEVEL,
        "touchdown",
        None,
        None,
        "touchdown",
    ),
    (
        "on the ground a landing disarms after its hold time once PX4 reports landed",
        FsmState(state=FlightState.LANDING, ground_since_s=0.0),
        inputs(1.0, 0.01, replace(FLYING, landed=True)),
        FlightState.LANDED,
        Output.LEVEL,
        "ground",
        Px4Request.DISARM,
        None,
        "state:landed",
    ),
    (
        "on the ground before PX4's land detector fires: idle thrust, no disarm yet",
        FsmState(state=FlightState.LANDING, ground_since_s=0.0),
        inputs(1.0, 0.01, FLYING),
        FlightState.LANDED,
        Output.LEVEL,
        "ground",
        None,
        None,
        "state:landed",
    ),
    (
        "PX4 in AUTO.LAND: nothing is streamed",
        FsmState(state=FlightState.PX4_LAND),
        inputs(1.0, 0.5, replace(FLYING, offboard=False, auto_land=True, mode="AUTO.LAND")),
        FlightState.PX4_LAND,
        Output.NOTHING,
        "none",
        None,
        None,
        None,
    ),
]


@pytest.mark.parametrize(
    ("before", "inp", "state", "output", "phase", "px4_request", "result", "event"),
    [c[1:] for c in CASES],
    ids=[c[0] for c in CASES],
)
def test_one_tick(
    before: FsmState,
    inp: TickInputs,
    state: FlightState,
    output: Output,
    phase: str,
    px4_request: Px4Request | None,
    result: str | None,
    event: str | None,
) -> None:
    tick = make_tick()
    tick.fsm.memory = replace(before, since_s=0.0)
    out = tick.step(inp)
    assert out.state == state
    assert out.sent.output == output
    assert out.sent.phase == phase
    assert out.request == px4_request
    assert out.result == result
    kinds = [e.kind for e in out.events]
    if event is None:
        assert kinds == []
    else:
        assert event in kinds
    if output in (Output.LEVEL, Output.CONTROL):
        sp = out.sent.setpoint
        assert sp is not None and sp.t_s == inp.now_s  # stamped with the tick's instant
        assert 0.0 <= out.sent.thrust_normalized <= 1.0


def test_level_setpoints_carry_idle_on_the_ground_and_hover_in_a_hold() -> None:
    s = settings()
    p = s.calibration.params
    tick = make_tick()
    out = tick.step(inputs(1.0, 0.0, GROUND, command="arm"))
    assert out.sent.thrust_normalized == s.idle_thrust_normalized
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    out = tick.step(replace(inputs(2.0, 1.0, FLYING), pose=pose(1.5, 1.0)))
    assert out.sent.phase == "hold"
    assert out.sent.thrust_normalized == p.hover_throttle
    sp = out.sent.setpoint
    assert sp is not None
    assert sp.thrust_n == pytest.approx(p.normalized_to_thrust_n(p.hover_throttle), rel=1e-12)
    assert yaw_of_quat(sp.q_world_body) == pytest.approx(0.0, abs=1e-12)


def test_the_controller_sees_the_given_estimate_and_the_takeoff_move_starts_where_it_is() -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.ARMED)
    out = tick.step(inputs(5.0, 0.02, FLYING, command="takeoff", x=0.5))
    res = out.sent.control
    assert res is not None
    assert res.estimate.p_world_m[2] == 0.02 and res.estimate.t_s == 5.0
    assert res.preview.p_world_m[0][2] == pytest.approx(0.02, abs=1e-9)
    assert out.sent.reference_t_s == 0.0 and out.sent.mission_t_s == -1.0
    # A tick later the move has advanced by one period on its own clock.
    out = tick.step(inputs(5.1, 0.03, FLYING))
    assert out.sent.reference_t_s == pytest.approx(0.1, abs=1e-12)


def test_a_trial_straight_from_the_ground_starts_at_mission_time_zero_on_a_reset_controller(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.ARMED)
    resets: list[float] = []
    monkeypatch.setattr(tick.controller, "reset", lambda: resets.append(1.0))
    out = tick.step(inputs(1.0, 0.01, FLYING, command="takeoff"))
    assert out.state == FlightState.TRIAL and tick.trial_t0_s == 1.0
    assert out.sent.mission_t_s == 0.0 and out.sent.control is not None
    assert "trial_start" in [e.kind for e in out.events]
    assert resets == [1.0]
    # Off the start point the take-off flies there first.
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.ARMED)
    assert tick.step(inputs(1.0, 0.0, FLYING, command="takeoff", x=0.3)).state == "takeoff"


def test_a_trial_runs_on_mission_time_and_ends_in_a_landing() -> None:
    tick = make_tick()
    # The take-off trial starts on the floor: its start point is (0, 0, 0).
    tick.fsm.memory = FsmState(state=FlightState.TAKEOFF, near_since_s=0.0)
    out = tick.step(inputs(1.0, 0.0, FLYING))
    assert out.state == FlightState.TRIAL and tick.trial_t0_s == 1.0
    assert [e.kind for e in out.events][-1] == "trial_start"
    out = tick.step(inputs(3.0, 1.0, FLYING))
    assert out.sent.mission_t_s == pytest.approx(2.0, abs=1e-12)
    end = 1.0 + TAKEOFF.duration_s
    out = tick.step(inputs(end, 1.0, FLYING))
    assert out.state == FlightState.LANDING
    assert "trial_end" in [e.kind for e in out.events]
    assert tick.trial_completed and tick.trial_t0_s is None and tick.flew


def test_the_touchdown_loop_resets_when_the_landing_is_left() -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.LANDING)
    tick.step(inputs(1.0, 0.10, FLYING))
    assert tick.touchdown.started_s == 1.0
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    tick.step(inputs(1.1, 0.5, FLYING))
    assert tick.touchdown.started_s is None


def test_the_px4_baseline_sends_position_targets() -> None:
    tick = make_tick("px4")
    out = tick.step(inputs(1.0, 0.0, GROUND, command="arm"))
    assert out.sent.output == Output.POSITION
    target = out.sent.position_target
    assert target is not None and target.v_world_mps is None
    assert out.sent.setpoint is not None  # logged beside it
    tick.fsm.memory = FsmState(state=FlightState.ARMED)
    out = tick.step(inputs(2.0, 0.0, FLYING, command="takeoff", x=0.5))
    assert out.sent.output == Output.POSITION and out.sent.control is None
    assert out.sent.reference is not None and out.sent.timed
    target = out.sent.position_target
    assert target is not None and target.v_world_mps is not None


def test_a_tick_error_hovers_in_the_air_and_sends_nothing_on_the_ground() -> None:
    tick = make_tick()
    assert tick.hover_setpoint(1.0, pose(1.0, 0.0)) is None
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    sp = tick.hover_setpoint(2.0, pose(2.0, 1.0))
    assert sp is not None and sp.t_s == 2.0
    p = CAL.params
    assert p.thrust_n_to_normalized(sp.thrust_n) == pytest.approx(p.hover_throttle, rel=1e-12)
    assert tick.fallbacks_in_row == 2


def test_controller_fallbacks_in_a_row_hand_to_px4_land() -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    tick.fallbacks_in_row = settings().fsm.max_solver_fallbacks
    out = tick.step(inputs(1.0, 1.0, FLYING))
    assert out.state == FlightState.PX4_LAND and out.request == Px4Request.PX4_LAND


@pytest.mark.parametrize("offset", [-1, 0, 1])
def test_controller_failing_is_the_count_the_state_machine_hands_over_on(offset: int) -> None:
    # One fact: the property the fleet and after_error read says true on exactly the counts the
    # state machine's own solver-failure rule hands to PX4 land on.
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    tick.fallbacks_in_row = settings().fsm.max_solver_fallbacks + offset
    failing = tick.controller_failing
    assert failing == (offset >= 0)
    out = tick.step(inputs(1.0, 1.0, FLYING))
    assert (out.request == Px4Request.PX4_LAND) == failing


def test_streams_and_requests_are_closed_types() -> None:
    with pytest.raises(ValueError):
        Stream("tkeoff")
    with pytest.raises(ValueError):
        Px4Request("land_now")


def test_a_control_tick_logs_the_sim_channels_with_the_live_timing() -> None:
    from groundstation.live.records import LiveTickLog, TickTiming

    tick = make_tick("tube-mpc")
    log = LiveTickLog(TAKEOFF, "quad1")
    tick.fsm.memory = FsmState(state=FlightState.TAKEOFF, near_since_s=0.0)
    topics: list[str] = []
    diagnostics: list[dict[str, Any]] = []
    for k in range(4):
        t = 1.0 + k / 30.0
        out = tick.step(inputs(t, 0.0, FLYING))
        timing = TickTiming("tube-mpc", "mocap", t, t + 0.001, k, t - 0.002, t)
        for topic, t_s, msg in log.messages(t, out.sent, timing):
            assert t_s == t
            topics.append(topic)
            if topic == "/control/diagnostics":
                diagnostics.append(msg)
    assert topics[0] == "/scene/reference"  # the trial starts at the first tick
    assert {"/estimate", "/reference", "/control/setpoint", "/control/nominal"} <= set(topics)
    assert {"/control/tube", "/tf", "/scene", "/control/error"} <= set(topics)
    d = diagnostics[-1]
    assert d["step_latency_s"] == pytest.approx(0.003, abs=1e-9)
    assert d["tick_trigger"] == "mocap" and d["pose_seq"] == 3


def test_a_level_tick_logs_its_setpoint_only() -> None:
    from groundstation.live.records import LiveTickLog, TickTiming

    tick = make_tick()
    out = tick.step(inputs(1.0, 0.0, GROUND, command="arm"))
    timing = TickTiming("lqr", "clock", 1.0, 1.001, None, None, None)
    msgs = list(LiveTickLog(TAKEOFF, "quad1").messages(1.0, out.sent, timing))
    assert [m[0] for m in msgs] == ["/control/setpoint"]
    sp = msgs[0][2]
    assert sp["phase"] == "ground" and list(sp["a_world_mps2"]) == [0.0, 0.0, 0.0]
    assert sp["thrust_normalized"] == settings().idle_thrust_normalized


CIRCLE = load_mission(REPO / "missions" / "circle.toml")


def tick_for(mission: Any, **fsm: Any) -> ControlTick:
    s = replace(settings(), mission=mission, fsm=replace(FsmConfig(), **fsm))
    return ControlTick(s, build_setup(s), NoPrediction(CAL.controllers.estimator))


def at_p(t: float, p: Any, px4: Px4State = FLYING, **kw: Any) -> TickInputs:
    e = Estimate(
        t_s=t, p_world_m=np.asarray(p, float), v_world_mps=np.zeros(3), q_world_body=LEVEL_Q
    )
    m = MocapSample(
        body="quad1",
        seq=1,
        t_source_s=t,
        t_arrival_s=t,
        latency_s=0.0,
        p_world_m=np.asarray(p, float),
        q_world_body=LEVEL_Q,
    )
    return TickInputs(now_s=t, estimate=e, pose=m, px4=px4, **kw)


def test_a_hold_mid_trial_ends_it_and_holds_the_entry_position() -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    tick.trial_t0_s = 0.0
    tick.step(inputs(1.0, 0.8, FLYING))
    entry = np.array([0.3, -0.2, 0.9])
    out = tick.step(at_p(2.0, entry, command="hold"))
    assert out.state == FlightState.LOITER and out.sent.phase == "loiter"
    assert out.sent.control is not None and out.result == "hold: accepted"
    ends = [e.message for e in out.events if e.kind == "trial_end"]
    assert len(ends) == 1 and "ended by hold" in ends[0]
    assert tick.trial_t0_s is None and not tick.trial_completed and tick.ended_by
    # The reference stays at the entry point, at rest, with the mission's yaw, wherever the
    # vehicle drifts to.
    for t, p in ((2.5, [0.5, 0.0, 1.1]), (4.0, [0.0, 0.4, 0.7])):
        out = tick.step(at_p(t, p))
        res = out.sent.control
        assert out.state == FlightState.LOITER and res is not None
        np.testing.assert_allclose(res.preview.p_world_m, np.tile(entry, (len(res.preview.t_s), 1)))
        np.testing.assert_allclose(res.preview.v_world_mps, 0.0, atol=0.0)
        assert res.preview.yaw_rad[0] == pytest.approx(TAKEOFF.yaw_rad, abs=1e-12)


def test_a_mocap_hold_inside_a_loiter_resumes_at_the_same_point_on_a_reset_controller(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    entry = np.array([0.3, -0.2, 0.9])
    tick.step(at_p(1.0, entry, command="hold"))
    resets: list[float] = []
    monkeypatch.setattr(tick.controller, "reset", lambda: resets.append(1.0))
    stale = replace(at_p(1.5, [0.4, -0.2, 0.9]), pose=at_p(1.0, entry).pose)
    assert tick.step(stale).state == FlightState.HOLD
    out = tick.step(at_p(1.6, [0.4, -0.1, 0.9]))
    assert out.state == FlightState.LOITER and resets == [1.0]
    assert out.sent.control is not None
    np.testing.assert_allclose(out.sent.control.preview.p_world_m[0], entry)


def test_a_loiter_lands_after_its_timeout() -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    p = [0.0, 0.0, 1.0]
    tick.step(at_p(1.0, p, command="hold"))
    limit = 1.0 + tick.s.fsm.loiter_timeout_s
    t = 1.0
    while t < limit - 0.05:
        t += 1.0 / 30.0
        assert tick.step(at_p(min(t, limit - 0.05), p)).state == FlightState.LOITER
    out = tick.step(at_p(limit, p))
    assert out.state == FlightState.LANDING and out.sent.phase == "landing"
    assert any("without a land command" in e.message for e in out.events)


def test_start_on_command_waits_ready_at_the_start_and_starts_on_the_command() -> None:
    tick = tick_for(CIRCLE, start_on_command=True)
    start = tick.reference.start_position()
    tick.fsm.memory = FsmState(state=FlightState.TAKEOFF)
    assert not tick.ready_for_trial
    t = 0.0
    while t < 5.0:
        out = tick.step(at_p(t, start))
        assert out.state == FlightState.TAKEOFF and tick.trial_t0_s is None
        assert out.sent.phase == "takeoff" and out.sent.control is not None
        t += 1.0 / 30.0
    assert tick.ready_for_trial
    snap = live_snapshot(
        t,
        tick.s,
        tick,
        pose=None,
        px4=FLYING,
        battery=None,
        link_rate_hz=0.0,
        mocap_rate_hz=0.0,
        ev_rate_hz=0.0,
        operator_client_id=-1,
        last_command_result="",
    )
    assert snap.ready_for_trial and snap.flight_state == "takeoff"
    out = tick.step(at_p(t, start, command="start_trial"))
    assert out.state == FlightState.TRIAL and tick.trial_t0_s == t
    assert out.sent.mission_t_s == 0.0 and out.result == "start_trial: accepted"
    assert not tick.ready_for_trial
    # Without it the same take-off starts the trial after takeoff_hold_s.
    tick = tick_for(CIRCLE)
    tick.fsm.memory = FsmState(state=FlightState.TAKEOFF)
    states = [tick.step(at_p(k / 30.0, start)).state for k in range(60)]
    assert FlightState.TRIAL in states and not tick.ready_for_trial


def test_start_on_command_on_the_ground_at_the_start_waits_armed() -> None:
    tick = tick_for(TAKEOFF, start_on_command=True)
    tick.fsm.memory = FsmState(state=FlightState.ARMED, since_s=0.0)
    out = tick.step(inputs(1.0, 0.0, FLYING, command="takeoff"))
    assert out.state == FlightState.ARMED and out.sent.phase == "ground"
    assert tick.ready_for_trial and tick.trial_t0_s is None
    out = tick.step(inputs(2.0, 0.0, FLYING, command="start_trial"))
    assert out.state == FlightState.TRIAL and tick.trial_t0_s == 2.0


def test_a_flight_ended_by_hold_exits_ended_early() -> None:
    tick = make_tick()
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    tick.trial_t0_s = 0.0
    tick.flew = True
    tick.step(at_p(1.0, [0.0, 0.0, 1.0], command="hold"))
    out = tick.step(at_p(2.0, [0.0, 0.0, 1.0], command="land"))
    assert out.state == FlightState.LANDING and not tick.trial_completed
    end = run_end(
        replace(tick.s, auto=True),
        3.0,
        FlightState.LANDED,
        armed=False,
        link_up=True,
        stop=None,
        flew=tick.flew,
        trial_completed=tick.trial_completed,
        ended_by=tick.ended_by,
        abort_t_s=None,
    )
    assert end is not None and end.code == ExitCode.ENDED_EARLY
    assert end.event is not None and "hold" in end.event.message


def test_a_tick_that_keeps_raising_in_the_air_hands_to_px4_land_itself() -> None:
    """A tick raising before its state machine runs never lets it count the failures: after
    max_solver_fallbacks in a row the tick asks PX4 to land itself, again every
    handover_retry_s, and sends nothing once PX4 is in AUTO.LAND."""
    tick = make_tick()
    c = settings().fsm
    tick.fsm.memory = FsmState(state=FlightState.TRIAL)
    period = 1.0 / 30.0
    requests = []
    for k in range(c.max_solver_fallbacks + round(2.5 * c.handover_retry_s / period)):
        t = 1.0 + k * period
        r = tick.after_error(t, pose(t, 1.0), FLYING)
        assert r.setpoint is not None  # hover, open loop, until PX4 has it
        if r.request is not None:
            requests.append((k, r.request))
    first = c.max_solver_fallbacks - 1  # the 15th failure in a row
    assert requests[0] == (first, Px4Request.PX4_LAND)
    gaps = np.diff([k for k, _ in requests]) * period
    assert len(requests) == 3 and np.all(gaps >= c.handover_retry_s - 1e-9)
    landing = replace(FLYING, offboard=False, auto_land=True, mode="AUTO.LAND")
    r = tick.after_error(10.0, pose(10.0, 1.0), landing)
    assert r.setpoint is None and r.request is None
    ground = make_tick()
    r = ground.after_error(1.0, pose(1.0, 0.0), GROUND)
    assert r.setpoint is None and r.request is None
