"""The flight state machine (pure): ``update(inputs) -> Action`` on whatever clock it is given.

States and transitions (table-tested in tests/test_flight_fsm.py)::

    idle --arm--> preflight --checks ok, stream > 1 s, OFFBOARD, arm ACK + armed--> armed
    armed --takeoff--> takeoff --at start point for hold time--> trial --trial done--> landing
    armed --takeoff, on the ground at the start point (a take-off trial)--> trial
    landing --touchdown--> landed (disarm once PX4 reports landed)   any --abort--> abort
    preflight --checks fail for preflight_grace_s / arm refused past deadline--> idle (reason shown)
    takeoff, trial, landing --hold--> loiter --land / loiter_timeout_s--> landing
    loiter --mocap stale--> hold --mocap back within mocap_hold_s--> loiter

Start on command (``FsmConfig.start_on_command``): a take-off arriving at the start point does
not start the trial; it hovers there, ready (``FsmState.ready_for_trial``)::

    takeoff --at start point for hold time--> takeoff (ready) --start_trial--> trial
    takeoff (ready) --start_wait_timeout_s--> landing
    armed --takeoff, on the ground at the start point--> armed (ready) --start_trial--> trial

On the ground at a take-off trial's start there is nowhere to hover: it waits armed at idle
thrust, within ``armed_timeout_s`` of the arm (PX4 disarms by itself after COM_DISARM_PRFLT).
A ``hold`` ends a trial without completing it; where nothing of ours flies it is refused.

Every state that waits for something has a timeout and a response (:data:`STATE_TIMEOUTS`, the
table in the README is made from it). A mocap hold pauses none of them: a state's time counts
from its start through every hold inside it, and the state resumed on fresh mocap takes its step
on that same tick, so a take-off (landing, loiter) under a flickering mocap still ends by its
timeout, at the latest one hold (``mocap_hold_s``) later.

Arrival at the start point (``near_start``, ``near_start_wide``) is measured by the driver to
the start point as near as the controller can hold it (``core.maneuvers.start_distance_m``):
Tube-MPC hovers no lower than its tightened set's floor, a tube half-width above a take-off
trial's start on the floor.

Disarming: after a touchdown the machine never forces a disarm. PX4 denies a normal disarm
("Disarming denied: not landed") until its land detector reports landed (EXTENDED_SYS_STATE
landed_state ON_GROUND, ``px4_landed``), and disarms by itself COM_DISARM_LAND after that. So a
disarm is asked for only once PX4 reports landed (and repeated while it does), PX4 may beat us to
it, and a vehicle PX4 never reports landed is handed to PX4 land after ``disarm_timeout_s``.

What the service must do in each state is the action's ``stream``:
- "none": send no setpoints (on the ground, disarmed, or handed to PX4);
- "ground": stream a level attitude with idle thrust (PX4 needs setpoints > 1 s before OFFBOARD,
  and keeps needing them in OFFBOARD until a disarm we asked for shows in its HEARTBEAT);
- "takeoff" / "trial" / "landing": run the controller on that reference;
- "hold": mocap lost: level attitude at hover thrust, open loop, for at most ``mocap_hold_s``.

Faults and their responses (each one tested):
- mocap stale in the air -> hold; back within ``mocap_hold_s`` -> resume; else hand to PX4 land;
- link lost -> abort (nothing reaches PX4; its own COM_OF_LOSS_T failsafe takes over);
- PX4 disarmed during a flight state -> landed, no more setpoints;
- solver failing ``max_solver_fallbacks`` ticks in a row -> hand to PX4 land;
- geofence breach -> hand to PX4 land;
- operator abort in the air, or a stop signal -> hand to PX4 land; on the ground -> disarm;
- PX4 leaves OFFBOARD in the air (RC, a GCS, its own failsafe) -> stop commanding (abort); from
  abort, PX4 is asked to land unless a pilot flies it (a pilot's mode: MANUAL, STABILIZED, ACRO,
  ALTCTL, POSCTL): once a pilot has the vehicle in this flight, we never ask PX4 for anything
  again and wait for the disarm.
"Hand to PX4 land" = request AUTO.LAND, keep streaming until PX4 reports the mode, then stop; the
request is repeated every ``handover_retry_s`` until PX4 reports it (a lost command or ACK must
not leave the vehicle with us for ever). A disarm that PX4 did not carry out is repeated alike.
"""

from __future__ import annotations

from dataclasses import replace

from groundstation.core.flight_states import (
    AIRBORNE,
    RESTING_STATES,
    STATE_TIMEOUTS,
    STATES,
    Action,
    FlightState,
    FsmConfig,
    FsmInputs,
    FsmState,
    Px4Request,
    StateTimeout,
    Stream,
    timeout_rows,
)
from groundstation.core.live_view import CommandKind

__all__ = [
    "AIRBORNE",
    "GROUND_STATES",
    "HOLDABLE",
    "RESTING_STATES",
    "STATES",
    "STATE_TIMEOUTS",
    "Action",
    "FlightState",
    "FlightStateMachine",
    "FsmConfig",
    "FsmInputs",
    "FsmState",
    "Px4Request",
    "StateTimeout",
    "Stream",
    "reconfigure_refusal",
    "step",
    "timeout_rows",
]


HOLDABLE = (*AIRBORNE, FlightState.HOLD)
"""States a ``hold`` command applies in (elsewhere it is refused: nothing of ours flies)."""

GROUND_STATES = (FlightState.IDLE, FlightState.LANDED)
"""States on the ground with nothing in progress: no preflight, no trial, no hand-over."""


def reconfigure_refusal(state: str, px4_armed: bool) -> str:
    """Why the mission or the controller may not be changed now ('' if it may).

    Only on the ground and disarmed (``GROUND_STATES`` and PX4 not armed): there the state
    machine streams nothing (``Action.stream == "none"``), so swapping the reference and the
    controller cannot starve PX4 or change a flight under way.
    """
    if state == "trial":
        return "trial running: change it on the ground, disarmed"
    if state in (*AIRBORNE, FlightState.HOLD, FlightState.PX4_LAND, FlightState.ABORT):
        return f"flying ({state}): change it on the ground, disarmed"
    if state not in GROUND_STATES:
        return f"flight state {state}: change it on the ground, disarmed (idle or landed)"
    if px4_armed:
        return "PX4 reports armed: disarm first"
    return ""


class FlightStateMachine:
    """Holds an :class:`FsmState`; :meth:`update` is the pure transition function's wrapper."""

    def __init__(self, config: FsmConfig) -> None:
        self.config = config
        self.memory = FsmState()

    @property
    def state(self) -> FlightState:
        """The current state name."""
        return self.memory.state

    def update(self, inp: FsmInputs) -> Action:
        """Advance on ``inp``; returns the action for this instant."""
        self.memory, action = step(self.config, self.memory, inp)
        return action


def _enter(m: FsmState, state: FlightState, now: float, **kw: object) -> FsmState:
    # A new state starts with no pending PX4 request of its own.
    return replace(m, state=state, since_s=now, request_s=None, **kw)  # type: ignore[arg-type]


def step(c: FsmConfig, m: FsmState, i: FsmInputs) -> tuple[FsmState, Action]:
    """The transition function: (memory, inputs) -> (memory', action)."""
    m2, action = _step(c, m, i)
    if i.command == CommandKind.HOLD and m.state not in HOLDABLE and not action.refusal:
        action = replace(
            action,
            refusal=f"hold: refused: {m.state}: only a vehicle we fly can hold (take-off, trial, "
            "landing)",
        )
    if action.request == Px4Request.DISARM:
        return replace(m2, disarm_wanted=True, request_s=i.now_s), action
    if m2.disarm_wanted and not i.armed:
        return replace(m2, disarm_wanted=False), action
    return m2, action


def _step(c: FsmConfig, m: FsmState, i: FsmInputs) -> tuple[FsmState, Action]:
    now, cmd, s = i.now_s, i.command, m.state

    # Faults and aborts first: they apply in every state that flies.
    if s in AIRBORNE or s == FlightState.HOLD:
        if not i.link_up:
            return _enter(m, FlightState.ABORT, now), Action(
                Stream.NONE, event="fault: link lost: PX4 offboard-loss failsafe takes over"
            )
        if not i.armed:
            # Disarmed under us (kill switch, another GCS, PX4): nothing left to command.
            return _enter(m, FlightState.LANDED, now), Action(
                Stream.NONE, event="fault: PX4 disarmed during the flight: stopped streaming"
            )
        if cmd in (CommandKind.ABORT, CommandKind.STOP):
            return _enter(m, FlightState.PX4_LAND, now), Action(
                _stream_of(s, m), Px4Request.PX4_LAND, event=f"{cmd}: handing over to PX4 land"
            )
        if not i.geofence_ok:
            return _enter(m, FlightState.PX4_LAND, now), Action(
                _stream_of(s, m), Px4Request.PX4_LAND, event="fault: geofence breach: PX4 land"
            )
        if i.solver_fallbacks_in_row >= c.max_solver_fallbacks:
            return _enter(m, FlightState.PX4_LAND, now), Action(
                _stream_of(s, m), Px4Request.PX4_LAND, event="fault: controller failing: PX4 land"
            )
    if s in AIRBORNE and not i.mocap_fresh:
        # What was seen before the hold (near the start, on the ground) must be seen again
        # after it: nothing is known of the position while it lasts.
        held = _enter(
            m,
            FlightState.HOLD,
            now,
            mocap_lost_s=now,
            resume_state=s,
            resume_since_s=m.since_s,
            near_since_s=None,
            ground_since_s=None,
        )
        return held, Action(
            Stream.HOLD, event="fault: mocap stale: holding attitude and hover thrust"
        )
    if s == "hold":
        if not i.offboard:
            return _enter(m, FlightState.ABORT, now), Action(
                Stream.NONE, event="PX4 left OFFBOARD during a mocap hold: stopped streaming"
            )
        if cmd == CommandKind.HOLD and m.resume_state != FlightState.LOITER:
            m = replace(m, resume_state=FlightState.LOITER, resume_since_s=now)
        if i.mocap_fresh:
            # Back in the state the hold interrupted, with its start time (its timeouts ran on
            # through the hold), and that state's step on this same tick: a timeout due during
            # the hold fires now, even if mocap is lost again on the next tick.
            back = replace(
                m, state=m.resume_state, since_s=m.resume_since_s, request_s=None, mocap_lost_s=None
            )
            m2, action = _step(c, back, i)
            return m2, _after("mocap back: resuming", action)
        if m.mocap_lost_s is not None and now - m.mocap_lost_s >= c.mocap_hold_s:
            return _enter(m, FlightState.PX4_LAND, now), Action(
                Stream.HOLD, Px4Request.PX4_LAND, event="fault: mocap lost: PX4 land"
            )
        return m, Action(Stream.HOLD)

    if s in ("idle", "landed") and m.disarm_wanted and i.armed and cmd != CommandKind.ARM:
        # Waiting for a disarm: on the ground in OFFBOARD keep PX4 fed (idle thrust) until the
        # HEARTBEAT says disarmed. A (normal) disarm is asked for only while PX4 reports landed,
        # since PX4 denies it before; PX4 may also disarm by itself (COM_DISARM_LAND).
        stream = Stream.GROUND if i.offboard and i.on_ground else Stream.NONE
        if i.link_up and now - m.since_s >= c.disarm_timeout_s:
            return _enter(m, FlightState.PX4_LAND, now, disarm_wanted=False), Action(
                stream,
                Px4Request.PX4_LAND,
                event=f"fault: PX4 still armed {c.disarm_timeout_s:g} s after the disarm was due "
                "(its land detector did not report landed): PX4 land",
            )
        last = m.request_s
        if i.link_up and i.px4_landed and (last is None or now - last >= c.handover_retry_s):
            return m, Action(
                stream,
                Px4Request.DISARM,
                event="PX4 reports landed: disarming"
                if last is None
                else "still armed on the ground: disarming again",
            )
        return m, Action(stream)

    if s == "idle" or s == "landed":
        if cmd == CommandKind.ARM:
            if not i.link_up:
                return m, Action(Stream.NONE, refusal="arm: refused: no link to PX4")
            if not i.preflight_ok:
                return m, Action(
                    Stream.NONE, refusal=f"arm: refused: preflight: {i.preflight_reason}"
                )
            return _enter(
                m,
                FlightState.PREFLIGHT,
                now,
                streaming_since_s=now,
                offboard_requested=False,
                arm_requested_s=None,
                preflight_bad_s=None,
            ), Action(Stream.GROUND, event="preflight: streaming setpoints before OFFBOARD")
        if cmd in (CommandKind.TAKEOFF, CommandKind.START_TRIAL):
            return m, Action(Stream.NONE, refusal=f"{cmd}: refused: arm first")
        if cmd in (CommandKind.LAND, CommandKind.ABORT, CommandKind.STOP):
            return m, Action(Stream.NONE)
        return m, Action(Stream.NONE)

    if s == "preflight":
        if cmd in (CommandKind.ABORT, CommandKind.STOP, CommandKind.LAND):
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.GROUND if i.armed and i.offboard else Stream.NONE,
                Px4Request.DISARM if i.armed else None,
                event=f"{cmd}: preflight cancelled",
            )
        if not i.link_up:
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.NONE, event="preflight: link lost"
            )
        if now - m.since_s >= c.preflight_timeout_s:
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.GROUND if i.armed and i.offboard else Stream.NONE,
                Px4Request.DISARM if i.armed else None,
                refusal=f"arm: refused: not armed in OFFBOARD within {c.preflight_timeout_s:g} s",
            )
        if not i.preflight_ok:
            bad = m.preflight_bad_s if m.preflight_bad_s is not None else now
            if now - bad < c.preflight_grace_s:
                return replace(m, preflight_bad_s=bad), Action(Stream.GROUND)
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.GROUND if i.armed and i.offboard else Stream.NONE,
                Px4Request.DISARM if i.armed else None,
                refusal=f"arm: refused: preflight: {i.preflight_reason}",
            )
        if m.preflight_bad_s is not None:
            m = replace(m, preflight_bad_s=None)
        streamed = now - (m.streaming_since_s if m.streaming_since_s is not None else now)
        if not m.offboard_requested and streamed >= c.stream_before_offboard_s:
            return replace(m, offboard_requested=True), Action(Stream.GROUND, Px4Request.OFFBOARD)
        if m.offboard_requested and i.offboard and m.arm_requested_s is None:
            # Asked even if a (possibly stale) HEARTBEAT says armed: only an ACK to *this*
            # request proves the vehicle armed for this flight.
            return replace(m, arm_requested_s=now), Action(Stream.GROUND, Px4Request.ARM)
        if i.arm_result.startswith("rejected"):
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.NONE, refusal=f"arm: refused: {i.arm_result}"
            )
        if m.arm_requested_s is not None and i.arm_result == "accepted" and i.armed and i.offboard:
            return _enter(m, FlightState.ARMED, now, ready_since_s=None, at_start=False), Action(
                Stream.GROUND, event="armed in OFFBOARD"
            )
        if m.arm_requested_s is not None and now - m.arm_requested_s > c.arm_deadline_s + 2.0:
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.NONE, refusal="arm: refused: PX4 did not arm in time"
            )
        return m, Action(Stream.GROUND)

    if s == "armed":
        if cmd in (CommandKind.ABORT, CommandKind.STOP, CommandKind.LAND):
            return _enter(m, FlightState.LANDED, now), Action(
                Stream.GROUND, Px4Request.DISARM, event=f"{cmd}: disarming on the ground"
            )
        if not i.armed:
            return _enter(m, FlightState.IDLE, now), Action(Stream.NONE, event="PX4 disarmed")
        if not i.offboard:
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.NONE, Px4Request.DISARM, event="PX4 left OFFBOARD on the ground"
            )
        if (
            (cmd == CommandKind.TAKEOFF or cmd == CommandKind.START_TRIAL)
            and i.near_start
            and i.on_ground
        ):
            # A start point on the ground (a take-off trial): there is nothing to fly to, and a
            # take-off towards it could not arrive (a controller that keeps a margin above the
            # floor, as Tube-MPC's tightened set does, hovers that margin away from it). With
            # start_on_command a take-off there makes it ready on the ground: it waits, armed at
            # idle thrust, for start_trial within armed_timeout_s (counted from the arm, as PX4's
            # COM_DISARM_PRFLT is), never hovering at a start point it could not arrive at.
            if c.start_on_command and cmd == CommandKind.TAKEOFF:
                return replace(m, ready_since_s=now, at_start=True), Action(
                    Stream.GROUND,
                    event="ready on the ground at the start point: waiting for start_trial",
                )
            return _enter(m, FlightState.TRIAL, now), Action(
                Stream.TRIAL, start_trial=True, event="trial start (on the ground at its start)"
            )
        if cmd == CommandKind.TAKEOFF or cmd == CommandKind.START_TRIAL:
            return _enter(
                m,
                FlightState.TAKEOFF,
                now,
                near_since_s=None,
                takeoff_late=False,
                ready_since_s=None,
                at_start=False,
            ), Action(Stream.TAKEOFF, event="take-off")
        if m.ready_since_s is not None:
            m = replace(m, at_start=i.near_start and i.on_ground)
        if cmd == CommandKind.ARM:
            return m, Action(Stream.GROUND, refusal="arm: refused: already armed")
        if now - m.since_s >= c.armed_timeout_s:
            return _enter(m, FlightState.IDLE, now), Action(
                Stream.GROUND,
                Px4Request.DISARM,
                event=f"armed {c.armed_timeout_s:g} s without a take-off: disarming",
            )
        return m, Action(Stream.GROUND)

    if not i.offboard and s in AIRBORNE:
        # Someone (RC, QGC, PX4 failsafe) took the vehicle: we stop commanding.
        return _enter(m, FlightState.ABORT, now), Action(
            Stream.NONE, event="PX4 left OFFBOARD: stopped streaming"
        )

    if s == "takeoff":
        if cmd == CommandKind.LAND:
            return _enter(m, FlightState.LANDING, now, ground_since_s=None), Action(
                Stream.LANDING, event="land requested"
            )
        if cmd == CommandKind.HOLD:
            return _loiter(m, now), Action(
                Stream.LOITER, event="hold requested: take-off stopped, holding position"
            )
        if m.ready_since_s is not None:
            return _wait_for_start(c, m, i, m.ready_since_s)
        near = m.near_since_s if i.near_start else None
        if i.near_start and near is None:
            near = now
        if near is not None and now - near >= c.takeoff_hold_s:
            return _arrive(c, m, i, "trial start")
        flown = now - m.since_s
        event = ""
        if not m.takeoff_late and flown >= c.takeoff_timeout_s:
            m = replace(m, takeoff_late=True)
            event = (
                f"warning: take-off not {c.takeoff_hold_s:g} s within {c.arrive_tolerance_m:g} m "
                f"of the start after {c.takeoff_timeout_s:g} s: the trial starts within "
                f"{c.takeoff_wide_tolerance_m:g} m"
            )
        if m.takeoff_late:
            # The warning is this tick's too when the late trial starts (or it lands) on it.
            if i.near_start_wide:
                m2, arrived = _arrive(
                    c, m, i, f"trial start (late, within {c.takeoff_wide_tolerance_m:g} m)"
                )
                return m2, _after(event, arrived)
            if flown >= c.takeoff_land_timeout_s:
                return _enter(m, FlightState.LANDING, now, ground_since_s=None), _after(
                    event,
                    Action(
                        Stream.LANDING,
                        event=f"fault: take-off not within {c.takeoff_wide_tolerance_m:g} m of "
                        f"the start after {c.takeoff_land_timeout_s:g} s: landing",
                    ),
                )
        refusal = ""
        if cmd in (CommandKind.ARM, CommandKind.TAKEOFF):
            refusal = f"{cmd}: refused: already flying"
        elif cmd == CommandKind.START_TRIAL and c.start_on_command:
            refusal = "start_trial: refused: not at the start point yet"
        return replace(m, near_since_s=near), Action(Stream.TAKEOFF, event=event, refusal=refusal)

    if s == "trial":
        if cmd == CommandKind.LAND or i.trial_done:
            return _enter(m, FlightState.LANDING, now, ground_since_s=None), Action(
                Stream.LANDING,
                event="trial end" if i.trial_done else "land requested: trial cut short",
            )
        if cmd == CommandKind.HOLD:
            return _loiter(m, now), Action(
                Stream.LOITER, event="hold requested: trial ended by hold, holding position"
            )
        if cmd in (CommandKind.ARM, CommandKind.TAKEOFF, CommandKind.START_TRIAL):
            return m, Action(Stream.TRIAL, refusal=f"{cmd}: refused: trial running")
        return m, Action(Stream.TRIAL)

    if s == "landing":
        if cmd == CommandKind.HOLD and not i.on_ground:
            return _loiter(m, now), Action(
                Stream.LOITER, event="hold requested: landing stopped, holding position"
            )
        if cmd == CommandKind.HOLD:
            return m, Action(Stream.LANDING, refusal="hold: refused: on the ground, landing")
        g = m.ground_since_s if i.on_ground else None
        if i.on_ground and g is None:
            g = now
        if g is not None and now - g >= c.touchdown_hold_s:
            if i.px4_landed:
                return _enter(m, FlightState.LANDED, now, disarm_wanted=True), Action(
                    Stream.GROUND,
                    Px4Request.DISARM,
                    event="touchdown: PX4 reports landed: disarming",
                )
            return _enter(m, FlightState.LANDED, now, disarm_wanted=True), Action(
                Stream.GROUND, event="touchdown: waiting for PX4's land detector"
            )
        if now - m.since_s >= c.landing_timeout_s:
            return _enter(m, FlightState.PX4_LAND, now), Action(
                Stream.LANDING,
                Px4Request.PX4_LAND,
                event=f"fault: not on the ground after {c.landing_timeout_s:g} s of landing: "
                "PX4 land",
            )
        return replace(m, ground_since_s=g), Action(Stream.LANDING)

    if s == "loiter":
        if cmd == CommandKind.LAND or now - m.since_s >= c.loiter_timeout_s:
            why = (
                "land requested"
                if cmd == CommandKind.LAND
                else f"held {c.loiter_timeout_s:g} s without a land command: landing"
            )
            return _enter(m, FlightState.LANDING, now, ground_since_s=None), Action(
                Stream.LANDING, event=why
            )
        if cmd in (CommandKind.ARM, CommandKind.TAKEOFF, CommandKind.START_TRIAL):
            return m, Action(Stream.LOITER, refusal=f"{cmd}: refused: holding position (land)")
        return m, Action(Stream.LOITER)

    if s == "px4_land":
        # Stream until PX4 confirms AUTO.LAND, so offboard never starves before the hand-over.
        if not i.armed:
            return _enter(m, FlightState.LANDED, now), Action(
                Stream.NONE, event="PX4 landed and disarmed"
            )
        if now - m.since_s >= c.px4_land_timeout_s:
            return _enter(m, FlightState.ABORT, now), Action(
                Stream.NONE,
                event=f"fault: PX4 still armed {c.px4_land_timeout_s:g} s after the hand-over "
                "to PX4 land: abort (PX4 keeps the vehicle)",
            )
        if i.px4_landing:
            return m, Action(Stream.NONE)
        if not i.link_up:
            return _enter(m, FlightState.ABORT, now), Action(
                Stream.NONE, event="fault: link lost before PX4 took over: its failsafe lands"
            )
        if i.pilot_mode:
            return _enter(m, FlightState.ABORT, now, pilot_took=True), Action(
                Stream.NONE,
                event="a pilot took the vehicle during the hand-over to PX4 land (RC mode): "
                "not asking again",
            )
        stream = Stream.HOLD if not i.mocap_fresh else Stream.LANDING
        last = m.request_s if m.request_s is not None else m.since_s
        if now - last >= c.handover_retry_s:
            return replace(m, request_s=now), Action(
                stream, Px4Request.PX4_LAND, event="PX4 has not reported AUTO.LAND: asking again"
            )
        return m, Action(stream)

    if s == "abort":
        if i.armed and i.pilot_mode and not m.pilot_took:
            return replace(m, pilot_took=True), Action(
                Stream.NONE,
                event="a pilot flies the vehicle (RC mode): not asking PX4 for anything until "
                "it is disarmed",
            )
        if i.link_up and i.armed and not i.px4_landing and not m.pilot_took:
            if m.request_s is None or now - m.request_s >= c.handover_retry_s:
                return replace(m, request_s=now), Action(Stream.NONE, Px4Request.PX4_LAND)
            return m, Action(Stream.NONE)
        if not i.armed:
            return _enter(m, FlightState.LANDED, now, pilot_took=False), Action(
                Stream.NONE, event="disarmed after abort"
            )
        return m, Action(Stream.NONE)

    raise ValueError(f"unknown state {s!r}")


def _loiter(m: FsmState, now: float) -> FsmState:
    return _enter(m, FlightState.LOITER, now)


def _after(event: str, action: Action) -> Action:
    """``action`` with ``event`` ('' = none) logged before its own events."""
    if not event:
        return action
    return replace(action, prior_events=(event, *action.prior_events))


def _arrive(c: FsmConfig, m: FsmState, i: FsmInputs, event: str) -> tuple[FsmState, Action]:
    """The take-off has arrived at the start point: the trial starts, or (``start_on_command``)
    the vehicle hovers there, ready, until ``start_trial``."""
    if not c.start_on_command or i.command == CommandKind.START_TRIAL:
        return _enter(m, FlightState.TRIAL, i.now_s), Action(
            Stream.TRIAL, start_trial=True, event=event
        )
    return replace(m, ready_since_s=i.now_s, at_start=True, near_since_s=None), Action(
        Stream.TAKEOFF, event="at the start point: ready, waiting for start_trial"
    )


def _wait_for_start(
    c: FsmConfig, m: FsmState, i: FsmInputs, ready_since_s: float
) -> tuple[FsmState, Action]:
    """Ready at the start point (``start_on_command``): ``start_trial`` starts the trial while
    within ``takeoff_wide_tolerance_m`` of it; no command within ``start_wait_timeout_s`` of
    the arrival lands."""
    now, cmd = i.now_s, i.command
    at = i.near_start_wide
    if cmd == CommandKind.START_TRIAL and at:
        return _enter(m, FlightState.TRIAL, now), Action(
            Stream.TRIAL, start_trial=True, event="trial start (on command)"
        )
    if now - ready_since_s >= c.start_wait_timeout_s:
        return _enter(m, FlightState.LANDING, now, ground_since_s=None), Action(
            Stream.LANDING,
            event=f"no start_trial {c.start_wait_timeout_s:g} s after reaching the start: landing",
        )
    event = ""
    if at != m.at_start:
        event = (
            "back at the start point: ready"
            if at
            else f"warning: drifted over {c.takeoff_wide_tolerance_m:g} m from the start point "
            "while waiting: not ready"
        )
    refusal = ""
    if cmd in (CommandKind.ARM, CommandKind.TAKEOFF):
        refusal = f"{cmd}: refused: already flying"
    elif cmd == CommandKind.START_TRIAL:
        refusal = (
            f"start_trial: refused: more than {c.takeoff_wide_tolerance_m:g} m from the start point"
        )
    return replace(m, at_start=at), Action(Stream.TAKEOFF, event=event, refusal=refusal)


def _stream_of(s: FlightState, m: FsmState) -> Stream:
    if s == FlightState.HOLD:
        return Stream.HOLD
    return Stream(s) if s in AIRBORNE else Stream.NONE
