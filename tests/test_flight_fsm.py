"""Table-driven tests of the flight state machine on a fake clock."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import make_controller
from groundstation.core.flight_fsm import FlightStateMachine, FsmConfig, FsmInputs, FsmState, step
from groundstation.core.live_view import CommandKind
from groundstation.core.maneuvers import start_distance_m, takeoff_target
from groundstation.core.missions import Reference

REPO = Path(__file__).resolve().parents[1]

CFG = FsmConfig()

GOOD = FsmInputs(
    now_s=0.0,
    link_up=True,
    mocap_fresh=True,
    preflight_ok=True,
    preflight_reason="",
    armed=False,
    offboard=False,
    px4_landing=False,
    near_start=False,
    trial_done=False,
    on_ground=True,
    geofence_ok=True,
    solver_fallbacks_in_row=0,
)


def at(state: str, **kw: object) -> FsmState:
    return replace(FsmState(), state=state, **kw)  # type: ignore[arg-type]


AIR = replace(GOOD, armed=True, offboard=True, on_ground=False)


@pytest.mark.parametrize(
    ("memory", "inputs", "state", "stream", "px4_request", "refusal_part"),
    [
        # idle: arming needs link and preflight, else a visible reason
        (at("idle"), replace(GOOD, command="arm", link_up=False), "idle", "none", "", "no link"),
        (
            at("idle"),
            replace(GOOD, command="arm", preflight_ok=False, preflight_reason="mocap rate 50 Hz"),
            "idle",
            "none",
            "",
            "mocap rate 50 Hz",
        ),
        (at("idle"), replace(GOOD, command="arm"), "preflight", "ground", "", ""),
        (at("idle"), replace(GOOD, command="takeoff"), "idle", "none", "", "arm first"),
        (at("idle"), replace(GOOD, command="land"), "idle", "none", "", ""),
        # preflight: stream > 1 s before OFFBOARD, then arm once in OFFBOARD
        (
            at("preflight", streaming_since_s=0.0),
            replace(GOOD, now_s=0.5),
            "preflight",
            "ground",
            "",
            "",
        ),
        (
            at("preflight", streaming_since_s=0.0),
            replace(GOOD, now_s=1.3),
            "preflight",
            "ground",
            "offboard",
            "",
        ),
        (
            at("preflight", streaming_since_s=0.0, offboard_requested=True),
            replace(GOOD, now_s=1.5, offboard=True),
            "preflight",
            "ground",
            "arm",
            "",
        ),
        (
            at("preflight", streaming_since_s=0.0, offboard_requested=True, arm_requested_s=1.5),
            replace(GOOD, now_s=3.0, offboard=True, armed=True, arm_result="accepted"),
            "armed",
            "ground",
            "",
            "",
        ),
        (
            at("preflight", streaming_since_s=0.0, offboard_requested=True, arm_requested_s=1.5),
            replace(GOOD, now_s=3.0, offboard=True, arm_result="rejected:DENIED"),
            "idle",
            "none",
            "",
            "DENIED",
        ),
        (
            at("preflight", streaming_since_s=0.0, preflight_bad_s=0.0),
            replace(GOOD, now_s=0.5, preflight_ok=False, preflight_reason="EV not fused"),
            "idle",
            "none",
            "",
            "EV not fused",
        ),
        # ... but a failing check shorter than preflight_grace_s (a mocap blip) is ridden out.
        (
            at("preflight", streaming_since_s=0.0),
            replace(GOOD, now_s=0.5, preflight_ok=False, preflight_reason="no fresh mocap"),
            "preflight",
            "ground",
            "",
            "",
        ),
        # A HEARTBEAT saying armed + OFFBOARD is not enough: only the ACK of this preflight's
        # own arm request is (a stale HEARTBEAT from before a disarm once flew a disarmed trial).
        (
            at("preflight", streaming_since_s=0.0),
            replace(GOOD, now_s=0.2, armed=True, offboard=True),
            "preflight",
            "ground",
            "",
            "",
        ),
        (
            at("preflight", streaming_since_s=0.0, offboard_requested=True),
            replace(GOOD, now_s=1.5, armed=True, offboard=True),
            "preflight",
            "ground",
            "arm",
            "",
        ),
        (
            at("preflight", streaming_since_s=0.0, offboard_requested=True, arm_requested_s=1.5),
            replace(GOOD, now_s=1.6, armed=True, offboard=True, arm_result=""),
            "preflight",
            "ground",
            "",
            "",
        ),
        # Disarmed under us during a flight state: stop commanding.
        (at("trial"), replace(AIR, armed=False), "landed", "none", "", ""),
        (
            at("hold", mocap_lost_s=1.0, resume_state="trial"),
            replace(AIR, now_s=1.1, mocap_fresh=False, armed=False),
            "landed",
            "none",
            "",
            "",
        ),
        # armed on the ground
        (
            at("armed"),
            replace(GOOD, armed=True, offboard=True, command="takeoff"),
            "takeoff",
            "takeoff",
            "",
            "",
        ),
        # on the ground at the start point (a take-off trial): the trial starts at once
        (
            at("armed"),
            replace(GOOD, armed=True, offboard=True, near_start=True, command="start_trial"),
            "trial",
            "trial",
            "",
            "",
        ),
        (
            at("armed"),
            replace(GOOD, armed=True, offboard=True, command="abort"),
            "landed",
            "ground",
            "disarm",
            "",
        ),
        (at("armed"), replace(GOOD, armed=True, offboard=False), "idle", "none", "disarm", ""),
        # take-off: trial starts after holding near the start point
        (
            at("takeoff", near_since_s=None),
            replace(AIR, now_s=5.0, near_start=True),
            "takeoff",
            "takeoff",
            "",
            "",
        ),
        (
            at("takeoff", near_since_s=5.0),
            replace(AIR, now_s=6.1, near_start=True),
            "trial",
            "trial",
            "",
            "",
        ),
        (
            at("takeoff", near_since_s=5.0),
            replace(AIR, now_s=6.1, near_start=False),
            "takeoff",
            "takeoff",
            "",
            "",
        ),
        (at("takeoff"), replace(AIR, command="arm"), "takeoff", "takeoff", "", "already flying"),
        # trial -> landing -> landed
        (at("trial"), replace(AIR, trial_done=True), "landing", "landing", "", ""),
        (at("trial"), replace(AIR, command="start_trial"), "trial", "trial", "", "trial running"),
        (
            at("landing", ground_since_s=None),
            replace(AIR, now_s=10.0, on_ground=True),
            "landing",
            "landing",
            "",
            "",
        ),
        (
            at("landing", ground_since_s=10.0),
            replace(AIR, now_s=10.6, on_ground=True, px4_landed=True),
            "landed",
            "ground",
            "disarm",
            "",
        ),
        # ... but before PX4's land detector reports landed no disarm is asked for
        (
            at("landing", ground_since_s=10.0),
            replace(AIR, now_s=10.6, on_ground=True),
            "landed",
            "ground",
            "",
            "",
        ),
        # faults in the air
        (at("trial"), replace(AIR, link_up=False), "abort", "none", "", ""),
        (at("trial"), replace(AIR, geofence_ok=False), "px4_land", "trial", "px4_land", ""),
        (
            at("trial"),
            replace(AIR, solver_fallbacks_in_row=15),
            "px4_land",
            "trial",
            "px4_land",
            "",
        ),
        (at("trial"), replace(AIR, mocap_fresh=False), "hold", "hold", "", ""),
        (
            at("hold", mocap_lost_s=1.0, resume_state="trial"),
            replace(AIR, now_s=1.2, mocap_fresh=True),
            "trial",
            "trial",
            "",
            "",
        ),
        (
            at("hold", mocap_lost_s=1.0, resume_state="trial"),
            replace(AIR, now_s=1.3, mocap_fresh=False),
            "hold",
            "hold",
            "",
            "",
        ),
        (
            at("hold", mocap_lost_s=1.0, resume_state="trial"),
            replace(AIR, now_s=1.6, mocap_fresh=False),
            "px4_land",
            "hold",
            "px4_land",
            "",
        ),
        (at("trial"), replace(AIR, command="abort"), "px4_land", "trial", "px4_land", ""),
        (at("trial"), replace(AIR, command="stop"), "px4_land", "trial", "px4_land", ""),
        (at("landing"), replace(AIR, command="stop"), "px4_land", "landing", "px4_land", ""),
        (at("trial"), replace(AIR, offboard=False), "abort", "none", "", ""),
        # hand-over: keep streaming until PX4 reports AUTO.LAND, then stop
        (at("px4_land"), replace(AIR, px4_landing=False), "px4_land", "landing", "", ""),
        (
            at("px4_land"),
            replace(AIR, px4_landing=True, offboard=False),
            "px4_land",
            "none",
            "",
            "",
        ),
        (at("px4_land"), replace(AIR, px4_landing=True, armed=False), "landed", "none", "", ""),
        (at("abort"), replace(AIR, offboard=False), "abort", "none", "px4_land", ""),
        # a pilot's RC mode: hands off (no land request), in abort and during the hand-over
        (at("abort"), replace(AIR, offboard=False, pilot_mode=True), "abort", "none", "", ""),
        (
            at("abort", pilot_took=True),
            replace(AIR, offboard=False, pilot_mode=False),
            "abort",
            "none",
            "",
            "",
        ),
        (at("px4_land"), replace(AIR, offboard=False, pilot_mode=True), "abort", "none", "", ""),
        (at("abort", pilot_took=True), replace(AIR, armed=False), "landed", "none", "", ""),
    ],
)
def test_transitions(
    memory: FsmState,
    inputs: FsmInputs,
    state: str,
    stream: str,
    px4_request: str,
    refusal_part: str,
) -> None:
    _assert_step(CFG, memory, inputs, state, stream, px4_request, refusal_part)


def _assert_step(
    cfg: FsmConfig,
    memory: FsmState,
    inputs: FsmInputs,
    state: str,
    stream: str,
    px4_request: str,
    refusal_part: str,
) -> str:
    """Step ``memory`` on ``inputs``: its state, stream, PX4 request and refusal ('' = none)
    as given; the step's event."""
    m, action = step(cfg, memory, inputs)
    assert (m.state, action.stream, action.request or "") == (state, stream, px4_request)
    if refusal_part:
        assert refusal_part in action.refusal
    else:
        assert action.refusal == ""
    return "; ".join(action.events)


def test_full_flight_sequence_on_a_fake_clock() -> None:
    """idle -> ... -> landed with a PX4 that does what it is asked one tick later."""
    fsm = FlightStateMachine(CFG)
    t, dt = 0.0, 1.0 / 30.0
    armed = offboard = False
    z = 0.0
    seen = [fsm.state]
    cmd: CommandKind | None = CommandKind.ARM
    arm_result = ""
    for _ in range(3000):
        inp = replace(
            GOOD,
            now_s=t,
            armed=armed,
            offboard=offboard,
            on_ground=z < 0.05,
            px4_landed=z < 0.05,
            near_start=z > 0.95,
            trial_done=fsm.state == "trial" and t - fsm.memory.since_s > 3.0,
            command=cmd,
            arm_result=arm_result,
        )
        cmd = None
        a = fsm.update(inp)
        if a.request == "offboard":
            offboard = True
        if a.request == "arm":
            armed = True
            arm_result = "accepted"
        if a.request == "disarm":
            armed = False
        if fsm.state == "armed":
            cmd = CommandKind.TAKEOFF
        if a.stream == "takeoff":
            z = min(1.0, z + 0.02)
        if a.stream == "landing":
            z = max(0.0, z - 0.02)
        if fsm.state != seen[-1]:
            seen.append(fsm.state)
        if fsm.state == "landed":
            break
        t += dt
    assert seen == ["idle", "preflight", "armed", "takeoff", "trial", "landing", "landed"]
    assert not armed


def test_streaming_never_stops_in_the_air_before_px4_confirms_land() -> None:
    """From every airborne state, an abort keeps setpoints flowing until PX4 reports AUTO.LAND."""
    for s in ("takeoff", "trial", "landing", "hold"):
        m, a = step(
            CFG,
            at(s, mocap_lost_s=0.0, resume_state="trial"),
            replace(AIR, command="abort", mocap_fresh=s != "hold"),
        )
        assert m.state == "px4_land" and a.request == "px4_land" and a.stream != "none"
        m2, a2 = step(CFG, m, replace(AIR, now_s=0.1))
        assert a2.stream != "none"
        _, a3 = step(CFG, m2, replace(AIR, now_s=0.2, px4_landing=True))
        assert a3.stream == "none"


@pytest.mark.parametrize(
    ("memory", "inputs", "state", "stream", "px4_request"),
    [
        # A hold ends when someone else takes the vehicle (PX4 left OFFBOARD): stop commanding.
        (
            at("hold", mocap_lost_s=1.0, resume_state="trial"),
            replace(AIR, now_s=1.1, mocap_fresh=False, offboard=False),
            "abort",
            "none",
            "",
        ),
        # The hand-over to PX4 land is asked again while PX4 does not report AUTO.LAND ...
        (
            at("px4_land", since_s=0.0),
            replace(AIR, now_s=CFG.handover_retry_s - 0.1),
            "px4_land",
            "landing",
            "",
        ),
        (
            at("px4_land", since_s=0.0),
            replace(AIR, now_s=CFG.handover_retry_s),
            "px4_land",
            "landing",
            "px4_land",
        ),
        (
            at("px4_land", since_s=0.0, request_s=CFG.handover_retry_s),
            replace(AIR, now_s=CFG.handover_retry_s + 1.0),
            "px4_land",
            "landing",
            "",
        ),
        # ... but without a link nothing arrives: PX4's own failsafe lands it (abort).
        (
            at("px4_land", since_s=0.0),
            replace(AIR, now_s=5.0, link_up=False),
            "abort",
            "none",
            "",
        ),
        # After an abort, PX4 land is asked at most every handover_retry_s.
        (at("abort", request_s=1.0), replace(AIR, now_s=1.5, offboard=False), "abort", "none", ""),
        (
            at("abort", request_s=1.0),
            replace(AIR, now_s=1.0 + CFG.handover_retry_s, offboard=False),
            "abort",
            "none",
            "px4_land",
        ),
        # A disarm we asked for: PX4 is fed idle setpoints on the ground in OFFBOARD until its
        # HEARTBEAT says disarmed, and asked again if it did not carry it out ...
        (
            at("landed", since_s=0.0, request_s=0.0, disarm_wanted=True),
            replace(GOOD, now_s=CFG.handover_retry_s - 0.1, armed=True, offboard=True),
            "landed",
            "ground",
            "",
        ),
        (
            at("landed", since_s=0.0, request_s=0.0, disarm_wanted=True),
            replace(GOOD, now_s=CFG.handover_retry_s, armed=True, offboard=True, px4_landed=True),
            "landed",
            "ground",
            "disarm",
        ),
        # ... only while PX4 reports landed (before, PX4 denies it: "not landed") ...
        (
            at("landed", since_s=0.0, request_s=0.0, disarm_wanted=True),
            replace(GOOD, now_s=CFG.handover_retry_s, armed=True, offboard=True),
            "landed",
            "ground",
            "",
        ),
        # ... and a vehicle PX4 never reports landed goes to PX4 land (its detector disarms).
        (
            at("landed", since_s=0.0, disarm_wanted=True),
            replace(GOOD, now_s=CFG.disarm_timeout_s, armed=True, offboard=True),
            "px4_land",
            "ground",
            "px4_land",
        ),
        (
            at("idle", request_s=0.0, disarm_wanted=True),
            replace(GOOD, now_s=0.5, armed=True, offboard=False),
            "idle",
            "none",
            "",
        ),
        (
            at("landed", disarm_wanted=True),
            replace(GOOD, now_s=9.0, armed=False),
            "landed",
            "none",
            "",
        ),
        # ... but a vehicle someone else armed (no disarm of ours pending) is left alone.
        (at("idle"), replace(GOOD, now_s=9.0, armed=True), "idle", "none", ""),
    ],
)
def test_pending_px4_requests_are_repeated_and_paced(
    memory: FsmState, inputs: FsmInputs, state: str, stream: str, px4_request: str
) -> None:
    m, action = step(CFG, memory, inputs)
    assert (m.state, action.stream, action.request or "") == (state, stream, px4_request)


def test_entering_a_state_forgets_the_previous_states_pending_request() -> None:
    """A request time left from an abort must not delay the next hand-over's retry."""
    m, a = step(CFG, at("trial", request_s=-100.0), replace(AIR, now_s=10.0, command="abort"))
    assert m.state == "px4_land" and a.request == "px4_land" and m.request_s is None
    m2, a2 = step(CFG, m, replace(AIR, now_s=10.0 + CFG.handover_retry_s - 0.05))
    assert a2.request is None
    _, a3 = step(CFG, m2, replace(AIR, now_s=10.0 + CFG.handover_retry_s))
    assert a3.request == "px4_land"


def test_a_lost_px4_land_request_is_retried_until_px4_reports_it() -> None:
    """On a fake clock: PX4 ignores the first two requests (lost); the stream never stops in
    the air before PX4 reports AUTO.LAND, and the requests come handover_retry_s apart."""
    fsm = FlightStateMachine(CFG)
    fsm.memory = at("trial")
    t, dt = 0.0, 1.0 / 30.0
    requests: list[float] = []
    landing = False
    cmd: CommandKind | None = CommandKind.ABORT
    for _ in range(600):
        a = fsm.update(replace(AIR, now_s=t, px4_landing=landing, command=cmd))
        cmd = None
        if a.request == "px4_land":
            requests.append(t)
            landing = len(requests) >= 3
        if not landing:
            assert a.stream != "none"
        t += dt
    assert len(requests) == 3
    gaps = [b - a for a, b in itertools.pairwise(requests)]
    assert all(abs(g - CFG.handover_retry_s) <= dt + 1e-9 for g in gaps)


def test_disarm_wanted_is_set_by_a_disarm_request_and_cleared_by_the_heartbeat() -> None:
    m, a = step(
        CFG,
        at("landing", ground_since_s=10.0),
        replace(AIR, now_s=10.6, on_ground=True, px4_landed=True),
    )
    assert a.request == "disarm" and m.disarm_wanted and m.request_s == 10.6
    m2, a2 = step(CFG, m, replace(GOOD, now_s=11.0, armed=True, offboard=True))
    assert m2.disarm_wanted and a2.stream == "ground"
    m3, a3 = step(CFG, m2, replace(GOOD, now_s=11.5, armed=False, offboard=True))
    assert not m3.disarm_wanted and a3.stream == "none"


def test_every_state_that_waits_has_a_timeout_with_a_response() -> None:
    from groundstation.core.flight_fsm import RESTING_STATES, STATE_TIMEOUTS, STATES

    covered = {s for t in STATE_TIMEOUTS for s in t.states}
    for s in STATES:
        assert s in covered or s in RESTING_STATES, f"{s}: no timeout"
    for t in STATE_TIMEOUTS:
        assert t.response
        if t.limit:
            value = getattr(CFG, t.limit)
            assert isinstance(value, float) and value > 0.0
        else:
            assert t.states == ("trial",)  # the trial's limit is the mission's duration


def _takeoff_run(
    cfg: FsmConfig, distance_at: Callable[[float], float], until_s: float
) -> tuple[FlightStateMachine, list[tuple[float, str]]]:
    """A take-off at t = 0 on a fake clock whose distance to the start point is ``distance_at(t)``."""
    fsm = FlightStateMachine(cfg)
    fsm.memory = at("takeoff", since_s=0.0)
    t, dt = 0.0, 1.0 / 30.0
    events: list[tuple[float, str]] = []
    while t <= until_s and fsm.state == "takeoff":
        d = distance_at(t)
        a = fsm.update(
            replace(
                AIR,
                now_s=t,
                near_start=d < cfg.arrive_tolerance_m,
                near_start_wide=d < cfg.takeoff_wide_tolerance_m,
            )
        )
        if a.event:
            events.append((t, a.event))
        t += dt
    return fsm, events


def test_a_take_off_that_cannot_converge_starts_the_trial_in_the_wider_band() -> None:
    """PX4's position control hovering 0.13-0.35 m around the start: inside 0.10 m only for
    single ticks, never for the hold time. After takeoff_timeout_s: a warning, then the trial
    starts at the first tick within the wider band."""

    def wobble(t: float) -> float:
        return 0.2 + 0.15 * math.sin(2.0 * t)  # 0.05 .. 0.35 m, below 0.10 m for < 0.5 s

    fsm, events = _takeoff_run(CFG, wobble, 60.0)
    assert fsm.state == "trial"
    warn = [t for t, e in events if e.startswith("warning: take-off")]
    assert len(warn) == 1 and abs(warn[0] - CFG.takeoff_timeout_s) < 0.05
    start = [t for t, e in events if e.startswith("trial start")]
    assert len(start) == 1 and CFG.takeoff_timeout_s <= start[0] < CFG.takeoff_timeout_s + 3.2
    assert wobble(start[0]) < CFG.takeoff_wide_tolerance_m


def test_a_take_off_never_near_the_start_lands_at_its_second_timeout() -> None:
    fsm, events = _takeoff_run(CFG, lambda t: 0.5, 120.0)
    assert fsm.state == "landing"
    last_t, last = events[-1]
    assert last.startswith("fault: take-off not within")
    assert abs(last_t - CFG.takeoff_land_timeout_s) < 0.05


def test_a_take_off_that_converges_is_not_affected_by_its_timeouts() -> None:
    fsm, events = _takeoff_run(CFG, lambda t: max(0.0, 1.0 - 0.5 * t), 60.0)
    assert fsm.state == "trial"
    assert [e for _, e in events] == ["trial start"]
    # within 0.10 m from t = 1.8 s, then the hold time
    assert abs(fsm.memory.since_s - (1.8 + CFG.takeoff_hold_s)) < 0.05


@pytest.mark.parametrize(
    ("memory", "inputs", "state", "px4_request", "event_part"),
    [
        # preflight that never gets PX4 into OFFBOARD
        (
            at("preflight", since_s=0.0, streaming_since_s=0.0, offboard_requested=True),
            replace(GOOD, now_s=CFG.preflight_timeout_s),
            "idle",
            "",
            "",
        ),
        # armed on the ground and nobody takes off
        (
            at("armed", since_s=0.0),
            replace(GOOD, now_s=CFG.armed_timeout_s, armed=True, offboard=True),
            "idle",
            "disarm",
            "without a take-off",
        ),
        # a landing that never reaches the ground
        (
            at("landing", since_s=0.0),
            replace(AIR, now_s=CFG.landing_timeout_s),
            "px4_land",
            "px4_land",
            "not on the ground",
        ),
        # PX4 land that never disarms
        (
            at("px4_land", since_s=0.0),
            replace(AIR, now_s=CFG.px4_land_timeout_s, px4_landing=True),
            "abort",
            "",
            "PX4 keeps the vehicle",
        ),
    ],
)
def test_each_timeout_has_its_response(
    memory: FsmState, inputs: FsmInputs, state: str, px4_request: str, event_part: str
) -> None:
    m, a = step(CFG, memory, inputs)
    assert (m.state, a.request or "") == (state, px4_request)
    assert event_part in a.event
    before, _ = step(CFG, memory, replace(inputs, now_s=inputs.now_s - 0.05))
    assert before.state == memory.state


def test_a_landing_never_asks_for_a_disarm_before_px4_reports_landed() -> None:
    """Touchdown on a fake clock; PX4's land detector fires 1.5 s later and PX4 disarms by itself
    2 s after that (COM_DISARM_LAND) unless our disarm came first: every disarm we ask for is
    asked while PX4 reports landed, and none is forced (the machine has no forced disarm)."""
    fsm = FlightStateMachine(CFG)
    fsm.memory = at("landing", since_s=0.0)
    t, dt = 0.0, 1.0 / 30.0
    armed, landed_at = True, 1.5 + CFG.touchdown_hold_s
    disarms: list[tuple[float, bool]] = []
    while t < 20.0 and armed:
        landed = t >= landed_at
        a = fsm.update(replace(AIR, now_s=t, on_ground=True, armed=armed, px4_landed=landed))
        if a.request == "disarm":
            disarms.append((t, landed))
            armed = False
        t += dt
    assert disarms and all(landed for _, landed in disarms)
    assert fsm.state == "landed"


def test_a_pilot_who_takes_the_vehicle_is_never_asked_to_hand_it_back() -> None:
    """PX4 leaves OFFBOARD for POSCTL (an RC switch) mid-trial: we stop streaming and, for as long
    as the vehicle is armed, send no request at all, even when the pilot later picks a mode that
    is not a pilot's (AUTO.LOITER); the flight ends when PX4 disarms."""
    m, a = step(CFG, at("trial", since_s=0.0), replace(AIR, now_s=1.0, offboard=False))
    assert m.state == "abort" and a.stream == "none"
    requests = []
    for k in range(200):  # 20 s at 10 Hz, the pilot in POSCTL then in AUTO.LOITER
        pilot = k < 100
        m, a = step(CFG, m, replace(AIR, now_s=1.1 + 0.1 * k, offboard=False, pilot_mode=pilot))
        requests.append(a.request)
    assert m.pilot_took and requests == [None] * 200
    m, a = step(CFG, m, replace(AIR, now_s=30.0, offboard=False, armed=False))
    assert m.state == "landed" and not m.pilot_took


def test_a_command_that_names_none_raises() -> None:
    """A typo in a command is an error where it is made, not a tick that silently does nothing."""
    with pytest.raises(ValueError, match="disarm"):
        replace(GOOD, command="disarm")
    assert replace(GOOD, command="arm").command is CommandKind.ARM


ON_CMD = replace(CFG, start_on_command=True)
READY = dict(ready_since_s=5.0, at_start=True)
AT_START = replace(AIR, near_start=True, near_start_wide=True)


def _case(
    memory: FsmState,
    inputs: FsmInputs,
    state: str,
    stream: str | None = None,
    px4_request: str = "",
    *,
    refusal: str = "",
    event: str = "",
    cfg: FsmConfig = CFG,
) -> tuple[FsmConfig, FsmState, FsmInputs, str, str, str, str, str]:
    """A row of the table below: ``memory`` stepped on ``inputs`` under ``cfg`` is in ``state``,
    streams ``stream`` (``state``'s name if None) and asks PX4 ``px4_request``; its refusal and
    event contain ``refusal`` and ``event`` ('' = none)."""
    return (
        cfg,
        memory,
        inputs,
        state,
        state if stream is None else stream,
        px4_request,
        refusal,
        event,
    )


_on_cmd = partial(_case, cfg=ON_CMD)
"""A :func:`_case` under ``start_on_command``."""


@pytest.mark.parametrize(
    ("cfg", "memory", "inputs", "state", "stream", "px4_request", "refusal_part", "event_part"),
    [
        # hold in each airborne state -> loiter, the controller on the hold's reference
        _case(at("takeoff"), replace(AIR, command="hold"), "loiter", event="take-off"),
        _case(at("trial"), replace(AIR, command="hold"), "loiter", event="ended by"),
        _case(at("landing"), replace(AIR, command="hold"), "loiter", event="landing"),
        # ... but not once the landing is on the ground, nor where nothing of ours flies
        _case(
            at("landing"),
            replace(AIR, command="hold", on_ground=True),
            "landing",
            refusal="on the ground",
        ),
        _case(at("idle"), replace(GOOD, command="hold"), "idle", "none", refusal="idle"),
        _case(
            at("armed"),
            replace(GOOD, armed=True, offboard=True, command="hold"),
            "armed",
            "ground",
            refusal="armed",
        ),
        _case(at("px4_land"), replace(AIR, command="hold"), "px4_land", "landing", refusal="px4_"),
        # from loiter: land, abort/stop, and every air fault as in the other airborne states
        _case(at("loiter"), replace(AIR, command="land"), "landing", event="land"),
        _case(at("loiter"), replace(AIR, command="hold"), "loiter"),
        _case(at("loiter"), AIR, "loiter"),
        *(
            _case(at("loiter"), inputs, "px4_land", "loiter", "px4_land", event=event)
            for inputs, event in (
                (replace(AIR, command="abort"), "abort"),
                (replace(AIR, command="stop"), "stop"),
                (replace(AIR, geofence_ok=False), "geofence"),
                (
                    replace(AIR, solver_fallbacks_in_row=CFG.max_solver_fallbacks),
                    "controller failing",
                ),
            )
        ),
        _case(at("loiter"), replace(AIR, command="start_trial"), "loiter", refusal="land"),
        _case(at("loiter"), replace(AIR, command="takeoff"), "loiter", refusal="land"),
        _case(at("loiter"), replace(AIR, mocap_fresh=False), "hold", event="mocap"),
        _case(at("loiter"), replace(AIR, offboard=False), "abort", "none", event="left OFFBOARD"),
        _case(at("loiter"), replace(AIR, armed=False), "landed", "none", event="disarmed"),
        _case(at("loiter"), replace(AIR, link_up=False), "abort", "none", event="link lost"),
        # a mocap hold resumes into loiter; a hold asked during a mocap hold resumes into loiter
        _case(
            at("hold", mocap_lost_s=1.0, resume_state="loiter"),
            replace(AIR, now_s=1.2),
            "loiter",
            event="resuming",
        ),
        _case(
            at("hold", mocap_lost_s=1.0, resume_state="trial"),
            replace(AIR, now_s=1.2, command="hold"),
            "loiter",
            event="resuming",
        ),
        _case(
            at("hold", mocap_lost_s=1.0, resume_state="loiter"),
            replace(AIR, now_s=1.0 + CFG.mocap_hold_s, mocap_fresh=False),
            "px4_land",
            "hold",
            "px4_land",
            event="mocap lost",
        ),
        # start on command: arriving makes the take-off ready instead of starting the trial
        _on_cmd(
            at("takeoff", near_since_s=5.0), replace(AT_START, now_s=6.1), "takeoff", event="ready"
        ),
        _on_cmd(
            at("takeoff", near_since_s=5.0),
            replace(AT_START, now_s=6.1, command="start_trial"),
            "trial",
            event="trial start",
        ),
        _on_cmd(
            at("takeoff", since_s=0.0, takeoff_late=True),
            replace(AIR, now_s=25.0, near_start_wide=True),
            "takeoff",
            event="ready",
        ),
        _on_cmd(
            at("takeoff", near_since_s=None),
            replace(AIR, now_s=3.0, command="start_trial"),
            "takeoff",
            refusal="not at the start point yet",
        ),
        _on_cmd(at("takeoff", **READY), replace(AT_START, now_s=9.0), "takeoff"),
        _on_cmd(
            at("takeoff", **READY),
            replace(AT_START, now_s=9.0, command="start_trial"),
            "trial",
            event="on command",
        ),
        _on_cmd(
            at("takeoff", **READY),
            replace(AIR, now_s=9.0, command="start_trial"),
            "takeoff",
            refusal="from the start point",
            event="drifted",
        ),
        _on_cmd(
            at("takeoff", ready_since_s=5.0, at_start=False),
            replace(AT_START, now_s=9.0),
            "takeoff",
            event="back at the start",
        ),
        _on_cmd(at("takeoff", **READY), replace(AT_START, command="land"), "landing", event="land"),
        _on_cmd(at("takeoff", **READY), replace(AT_START, command="hold"), "loiter", event="hold"),
        _on_cmd(
            at("takeoff", **READY),
            replace(AT_START, command="abort"),
            "px4_land",
            "takeoff",
            "px4_land",
            event="abort",
        ),
        # waiting outlives the take-off's own timeouts: only start_wait_timeout_s applies
        _on_cmd(
            at("takeoff", since_s=0.0, takeoff_late=True, ready_since_s=30.0, at_start=False),
            replace(AIR, now_s=50.0),
            "takeoff",
        ),
        # on the ground at a take-off trial's start: take-off makes it ready, start_trial starts
        _on_cmd(
            at("armed", since_s=0.0),
            replace(GOOD, now_s=1.0, armed=True, offboard=True, near_start=True, command="takeoff"),
            "armed",
            "ground",
            event="ready on the ground",
        ),
        _on_cmd(
            at("armed", since_s=0.0, **READY),
            replace(GOOD, now_s=6.0, armed=True, offboard=True, near_start=True),
            "armed",
            "ground",
        ),
        _on_cmd(
            at("armed", since_s=0.0, **READY),
            replace(
                GOOD, now_s=6.0, armed=True, offboard=True, near_start=True, command="start_trial"
            ),
            "trial",
            event="trial start",
        ),
        # ... and without start_on_command a take-off there starts the trial, as it always did
        _case(
            at("armed", since_s=0.0),
            replace(GOOD, now_s=1.0, armed=True, offboard=True, near_start=True, command="takeoff"),
            "trial",
            event="trial start",
        ),
    ],
)
def test_hold_and_start_on_command_transitions(
    cfg: FsmConfig,
    memory: FsmState,
    inputs: FsmInputs,
    state: str,
    stream: str,
    px4_request: str,
    refusal_part: str,
    event_part: str,
) -> None:
    event = _assert_step(cfg, memory, inputs, state, stream, px4_request, refusal_part)
    assert event_part in event
    if not event_part:
        assert event == ""


@pytest.mark.parametrize(
    ("cfg", "memory", "inputs", "limit_s", "event_part"),
    [
        (CFG, at("loiter", since_s=0.0), AIR, CFG.loiter_timeout_s, "held"),
        (
            ON_CMD,
            at("takeoff", since_s=0.0, ready_since_s=0.0, at_start=True),
            AT_START,
            ON_CMD.start_wait_timeout_s,
            "no start_trial",
        ),
        # the wait's timeout runs even while drifted off the start point
        (
            ON_CMD,
            at("takeoff", since_s=0.0, ready_since_s=0.0, at_start=False),
            AIR,
            ON_CMD.start_wait_timeout_s,
            "no start_trial",
        ),
    ],
)
def test_loiter_and_start_wait_timeouts_land(
    cfg: FsmConfig, memory: FsmState, inputs: FsmInputs, limit_s: float, event_part: str
) -> None:
    before, a0 = step(cfg, memory, replace(inputs, now_s=limit_s - 0.05))
    assert before.state == memory.state and a0.stream != "landing"
    m, a = step(cfg, memory, replace(inputs, now_s=limit_s))
    assert (m.state, a.stream, a.request) == ("landing", "landing", None)
    assert event_part in a.event


def test_ready_for_trial_only_while_waiting_at_the_start() -> None:
    fsm = FlightStateMachine(ON_CMD)
    fsm.memory = at("takeoff", since_s=0.0)
    t, seen = 0.0, []
    while t < 4.0:
        fsm.update(replace(AT_START, now_s=t))
        seen.append((round(t, 3), fsm.memory.ready_for_trial))
        t += 0.25
    ready_at = [tt for tt, r in seen if r]
    assert ready_at and ready_at[0] == pytest.approx(CFG.takeoff_hold_s, abs=1e-9)
    assert fsm.state == "takeoff"
    fsm.update(replace(AIR, now_s=4.0))  # drifted past the wide band: not ready
    assert not fsm.memory.ready_for_trial
    fsm.update(replace(AT_START, now_s=4.1))
    assert fsm.memory.ready_for_trial
    fsm.update(replace(AT_START, now_s=4.2, command="start_trial"))
    assert fsm.state == "trial" and not fsm.memory.ready_for_trial
    # a new flight's arm forgets the last one's readiness
    m = at("preflight", streaming_since_s=0.0, offboard_requested=True, arm_requested_s=1.0)
    m = replace(m, ready_since_s=2.0, at_start=True)
    m2, _ = step(
        ON_CMD, m, replace(GOOD, now_s=3.0, armed=True, offboard=True, arm_result="accepted")
    )
    assert m2.state == "armed" and not m2.ready_for_trial


def test_start_on_command_off_keeps_todays_take_off() -> None:
    """The default starts the trial on arrival: a start_trial during the take-off is accepted
    and changes nothing, as before."""
    _, a = step(
        CFG, at("takeoff", near_since_s=None), replace(AIR, now_s=1.0, command="start_trial")
    )
    assert a.refusal == "" and a.stream == "takeoff"
    m, a = step(CFG, at("takeoff", near_since_s=0.0), replace(AT_START, now_s=CFG.takeoff_hold_s))
    assert m.state == "trial" and a.start_trial


DT_S = 1.0 / 30.0
"""The live tick's period."""


def _flicker(stale_s: float, period_s: float) -> Callable[[float], bool]:
    """Mocap fresh except for ``stale_s`` at the end of every ``period_s`` (from t = 0.5 s)."""
    return lambda t: t < 0.5 or (t - 0.5) % period_s < period_s - stale_s


def _tick_flicker(t: float) -> bool:
    """Mocap fresh on every other tick only: every hold is short, none reaches mocap_hold_s."""
    return round(t / DT_S) % 2 == 0


def _flight_run(
    memory: FsmState,
    distance_at: Callable[[float], float],
    fresh_at: Callable[[float], bool],
    until_s: float,
    on_ground_at: Callable[[float], bool] = lambda t: False,
) -> tuple[FlightStateMachine, list[tuple[float, str]]]:
    """From ``memory`` at t = 0 on a fake clock at the tick's rate: the distance to the start
    point, mocap's freshness and the touchdown detector given by time; every event of every
    tick, in order, until the machine leaves ``memory``'s state and the holds inside it."""
    fsm = FlightStateMachine(CFG)
    fsm.memory = memory
    k, events = 0, []
    while k * DT_S <= until_s and fsm.state in (memory.state, "hold"):
        t = k * DT_S
        d = distance_at(t)
        a = fsm.update(
            replace(
                AIR,
                now_s=t,
                mocap_fresh=fresh_at(t),
                near_start=d < CFG.arrive_tolerance_m,
                near_start_wide=d < CFG.takeoff_wide_tolerance_m,
                on_ground=on_ground_at(t),
            )
        )
        events += [(t, e) for e in a.events]
        k += 1
    return fsm, events


FLICKERS = pytest.mark.parametrize(
    "fresh_at",
    [_flicker(0.2, 1.0), _flicker(0.4, 0.5), _tick_flicker],
    ids=["0.2s-stale-every-1s", "0.4s-stale-every-0.5s", "every-other-tick"],
)


@FLICKERS
def test_a_flickering_mocap_does_not_stretch_a_take_off_that_never_arrives(
    fresh_at: Callable[[float], bool],
) -> None:
    """Take-off time counts from the take-off's start through every mocap hold: one never near
    the start lands at takeoff_land_timeout_s, at the latest one hold later, however mocap
    flickers (each hold shorter than mocap_hold_s, so none ends the flight by itself)."""
    fsm, events = _flight_run(at("takeoff", since_s=0.0), lambda t: 0.5, fresh_at, 120.0)
    assert fsm.state == "landing"
    land = [t for t, e in events if e.startswith("fault: take-off not within")]
    assert len(land) == 1
    assert CFG.takeoff_land_timeout_s <= land[0] <= CFG.takeoff_land_timeout_s + CFG.mocap_hold_s
    warn = [t for t, e in events if e.startswith("warning: take-off")]
    assert len(warn) == 1
    assert CFG.takeoff_timeout_s <= warn[0] <= CFG.takeoff_timeout_s + CFG.mocap_hold_s


@FLICKERS
def test_a_flickering_mocap_does_not_stretch_a_take_off_that_arrives_late(
    fresh_at: Callable[[float], bool],
) -> None:
    """Hovering 0.2 m from the start (inside the wider band, never within 0.10 m): the late
    trial starts at takeoff_timeout_s, at the latest one hold later, with its warning."""
    fsm, events = _flight_run(at("takeoff", since_s=0.0), lambda t: 0.2, fresh_at, 120.0)
    assert fsm.state == "trial"
    start = [t for t, e in events if e.startswith("trial start (late")]
    assert len(start) == 1
    assert CFG.takeoff_timeout_s <= start[0] <= CFG.takeoff_timeout_s + CFG.mocap_hold_s
    assert any(e.startswith("warning: take-off") for t, e in events if t == start[0])


@FLICKERS
def test_a_flickering_mocap_does_not_stretch_a_loiter(fresh_at: Callable[[float], bool]) -> None:
    fsm, events = _flight_run(at("loiter", since_s=0.0), lambda t: 1.0, fresh_at, 120.0)
    assert fsm.state == "landing"
    held = [t for t, e in events if e.startswith("held")]
    assert len(held) == 1
    assert CFG.loiter_timeout_s <= held[0] <= CFG.loiter_timeout_s + CFG.mocap_hold_s


@FLICKERS
def test_a_flickering_mocap_does_not_stretch_a_landing_that_never_touches_down(
    fresh_at: Callable[[float], bool],
) -> None:
    fsm, events = _flight_run(at("landing", since_s=0.0), lambda t: 1.0, fresh_at, 120.0)
    assert fsm.state == "px4_land"
    fault = [t for t, e in events if e.startswith("fault: not on the ground")]
    assert len(fault) == 1
    assert CFG.landing_timeout_s <= fault[0] <= CFG.landing_timeout_s + CFG.mocap_hold_s


def test_time_near_the_start_before_a_mocap_hold_does_not_count_towards_arrival() -> None:
    """Within 0.10 m from t = 0, mocap lost over 0.8-1.1 s: the hold time (no position seen)
    must be seen again in full after the hold, not completed by the time before it."""
    fsm, events = _flight_run(
        at("takeoff", since_s=0.0), lambda t: 0.05, lambda t: not 0.8 <= t < 1.1, 10.0
    )
    start = [t for t, e in events if e.startswith("trial start")]
    assert fsm.state == "trial" and len(start) == 1
    assert 1.1 + CFG.takeoff_hold_s - DT_S <= start[0] <= 1.1 + CFG.takeoff_hold_s + DT_S


def test_the_late_take_off_warning_is_there_on_the_tick_the_late_trial_starts() -> None:
    """Within the wider band at takeoff_timeout_s: that one tick both warns that the take-off
    was late and starts the trial; both events are in its action, the warning first."""
    m = at("takeoff", since_s=0.0)
    late = replace(AIR, now_s=CFG.takeoff_timeout_s, near_start_wide=True)
    m2, a = step(CFG, m, late)
    assert m2.state == "trial" and a.start_trial
    assert len(a.events) == 2
    assert a.events[0].startswith("warning: take-off not")
    assert a.events[1].startswith("trial start (late")
    # start_on_command: the tick that warns makes it ready instead; the warning stays
    m3, a3 = step(ON_CMD, m, late)
    assert m3.ready_for_trial
    assert a3.events[0].startswith("warning: take-off not") and "ready" in a3.events[1]


def test_a_take_off_to_a_start_point_on_the_floor_arrives_where_tube_mpc_can_hold() -> None:
    """The take-off trial's start point is on the floor; Tube-MPC hovers no lower than its
    tightened set's floor (a tube half-width up, more than the arrive tolerance). Taking off
    from 0.2 m beside the start, it arrives at the start point clipped into what it holds: the
    trial starts one hold time after it gets there, not late after takeoff_timeout_s."""
    mission = load_mission(REPO / "missions" / "takeoff.toml")
    cal = load_calibration(str(REPO / "calibration"))
    box = make_controller("tube-mpc", cal.controllers, cal.params, mission).holdable_box_m
    start = Reference(mission).start_position()
    floor_m = float(box[0][2])
    assert start[2] == 0.0 and floor_m > CFG.arrive_tolerance_m  # the raw start: unreachable
    target = takeoff_target(start, box)
    np.testing.assert_allclose(target, [start[0], start[1], floor_m], atol=1e-12)
    # on the ground at the start itself it is still there (the trial starts from the ground) ...
    assert start_distance_m(start, start, box) < 1e-12
    # ... and 0.2 m beside it, it is not: it takes off
    beside = start + np.array([0.2, 0.0, 0.0])
    assert start_distance_m(beside, start, box) > CFG.arrive_tolerance_m

    def p_at(t: float) -> np.ndarray:
        """Up to the floor of X_bar in 1.5 s, across to the target in 1.5 s, then hovering
        there within 2 cm, no lower."""
        up, across = min(t / 1.5, 1.0), min(max(t - 1.5, 0.0) / 1.5, 1.0)
        p = beside + np.array([across * (target[0] - beside[0]), 0.0, up * floor_m])
        wobble = np.array([0.02 * math.sin(3.0 * t), 0.0, 0.005 * (1.0 + math.cos(2.0 * t))])
        return p + (wobble if t >= 3.0 else 0.0)

    always = lambda t: True  # noqa: E731
    fsm, events = _flight_run(
        at("takeoff", since_s=0.0), lambda t: start_distance_m(p_at(t), start, box), always, 30.0
    )
    assert fsm.state == "trial" and [e for _, e in events] == ["trial start"]
    near_s = next(k * DT_S for k in range(900) if np.linalg.norm(p_at(k * DT_S) - target) < 0.1)
    assert abs(events[0][0] - (near_s + CFG.takeoff_hold_s)) <= 1.5 * DT_S
    # measured to the raw start point instead, the same flight arrives only late
    raw = lambda t: float(np.linalg.norm(p_at(t) - start))  # noqa: E731
    _, late = _flight_run(at("takeoff", since_s=0.0), raw, always, 30.0)
    assert [e.split(":")[0] for _, e in late] == ["warning", "trial start (late, within 0.3 m)"]
