"""The fleet plays the operator of its vehicles (pure: no sockets, no clock reads).

:class:`FleetOperator.step` is given every vehicle's :class:`VehicleStatus` at one instant and
returns the commands to queue (each vehicle's state machine may still refuse them, with its
reason logged) and the fleet's events. Each vehicle's own service runs its state machine with
``start_on_command`` (a take-off that arrives hovers at its start point, ready, until
``start_trial``) and without an operator of its own.

The sequence (``fly`` without ``--operator``; with it, a formation command from a view starts
the same sequence: "start trial" on the ground means arm, take off, start):

- **arm** every vehicle once every one passes its arming checks (or is arming already); a
  vehicle that drops back to the ground unarmed (an arm refused, the state machine's armed
  timeout) is asked again while the others wait. Not all armed within ``arm_timeout_s``: the
  fleet does not fly; :attr:`FleetStep.give_up` ends every vehicle's run (the service's stop
  disarms those armed on the ground and cancels those arming), exit NOT_ARMED;
- **take off** every vehicle once all are armed;
- **start** every trial on the same tick once all are ready at their start points (each vehicle
  takes the command at its next control tick, within one control period of the others);
- **land**: each vehicle's state machine lands when its trial ends.

A vehicle **leaves the formation** when, after take-off was commanded: PX4 land (a failsafe, a
mocap loss the hold did not ride out) or abort; on the way down or on the ground without having
completed its trial (landed early, disarmed under us); its control tick failing in the air
(its service hovers it open loop; no command reaches it); holding position (``LOITER``) that the
formation did not ask for (a view's hold for that vehicle: its trial has ended); its run ended
before it completed its trial; not in its trial ``resend_s`` after the start command (it did
not start with the others: the fleet lands it; a start it missed while riding out a mocap
hold is queued again every ``start_retry_s`` while it is ready). Then the others follow the
formation's rule: ``land`` (land where they are; armed on the ground: disarm) or ``hold`` (hover
where they are, ``LOITER``, for ``hold_timeout_s``, then land; one that is not flying, on the
ground armed or landing on the ground, is landed instead). The vehicle that left is not
commanded (but for the one that did not start): its own state machine (or PX4) has it. Vehicles
that leave at the same instant are one departure: one event, the rule for the rest.

A **view's command for one vehicle** while the fleet's sequence runs (every phase but waiting):
land, abort, stop and hold reach it (a safety command always gets through; the vehicle then
leaves the formation); arm, take off, start trial and a controller selection are refused (the
sequence flies it); a mission selection is always refused (it flies its formation mission).

A **stop** (:meth:`FleetOperator.stop`: a signal, a vehicle's run that raised, the fleet's
monitor failing) ends the sequence: every vehicle's own service lands it (PX4 land in the air)
and the operator commands nothing more, logs no departure, takes no formation command.

A **separation breach** (two airborne vehicles' newest mocap positions closer than the
formation's minimum) is a fleet event and the formation rule applied to every vehicle: no one
vehicle is to blame, and stopping every relative motion is the response that does not depend on
guessing which one strayed. The rule is applied once per flight; later departures are events.

Commands are queued, not sent over a wire, so none is lost; one the state machine has not acted
on (a vehicle in a mocap hold ignores commands) is queued again every ``resend_s``.

Exit code (:func:`fleet_exit_code`): 0 only if every vehicle completed its trial and landed;
NOT_ARMED if the fleet gave up arming; otherwise the code of the first vehicle that left the
formation (the cause), else the first non-zero code in formation order (a stop signal: 130);
ENDED_EARLY where that would be 0 but the fleet's monitor failed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

from groundstation.core.flight_fsm import GROUND_STATES, HOLDABLE, FlightState
from groundstation.core.formation import FormationRule, separation_breaches
from groundstation.core.live_view import SELECT_KINDS, CommandKind
from groundstation.live.events import Event
from groundstation.live.settings import ExitCode

Vec3 = tuple[float, float, float]

FLYING = HOLDABLE
"""In the air under our control (the separation is monitored between these); a hold command
holds position in each (LOITER; from a mocap hold, once mocap is back)."""
GONE = (FlightState.PX4_LAND, FlightState.ABORT)
"""Handed to PX4 or to nobody: out of the formation."""


class FleetPhase(StrEnum):
    """Where the fleet's sequence is."""

    WAITING = "waiting"
    """Operator mode: waiting for a formation command."""
    ARMING = "arming"
    TAKEOFF = "takeoff"
    """Taking off; the trials start when every vehicle is ready."""
    TRIAL = "trial"
    """Every trial started; each vehicle lands at its trial's end."""
    RULE = "rule"
    """The formation's rule applies (a vehicle left, or a separation breach)."""
    GAVE_UP = "gave_up"
    """Not all armed in time: the fleet does not fly."""
    STOPPED = "stopped"
    """Stopped (a signal, a failure): each vehicle's service lands it; nothing is commanded."""


@dataclass(frozen=True)
class VehicleStatus:
    """One vehicle as its service shows it at one instant."""

    name: str
    state: FlightState
    armed: bool = False
    """PX4 reports armed."""
    preflight_ok: bool = False
    """Its arming checks pass now."""
    ready_for_trial: bool = False
    """Hovering at its start point, waiting for ``start_trial``."""
    flew: bool = False
    """Has been airborne."""
    trial_completed: bool = False
    """Its trial ran to its end."""
    ended: bool = False
    """Its run is over (its service stopped)."""
    p_world_m: Vec3 | None = None
    """Its newest mocap position, world ENU, m (None before the first, or stale)."""
    tick_failing: bool = False
    """Its controller keeps failing: as many failures in a row as hand it to PX4 land
    (``ControlTick.controller_failing``), true from the tick it hands over (a tick that keeps
    raising stays in its flying state: its state machine is not running)."""


@dataclass(frozen=True)
class FleetConfig:
    """What the fleet's operator follows."""

    rule: FormationRule
    """What the others do when one vehicle leaves the formation."""
    hold_timeout_s: float
    """``hold``: how long they hover before landing, s."""
    min_separation_m: float
    """Airborne vehicles closer than this: a breach, m."""
    arm_timeout_s: float
    """All armed within this of the arming's start, or the fleet does not fly, s."""
    auto: bool = True
    """Fly the sequence from start-up (``fly`` without ``--operator``)."""
    resend_s: float = 1.0
    """A command the vehicle has not acted on is queued again after this, s; a vehicle not in
    its trial this long after the start command did not start with the others."""
    start_retry_s: float = 0.1
    """A start the vehicle has not acted on (a mocap hold it rode out took that tick) is
    queued again after this while it is ready, s: a few control periods, so that it starts
    within ``resend_s`` of the others or not at all."""


@dataclass(frozen=True)
class FleetStep:
    """What the fleet does at one instant."""

    commands: tuple[tuple[str, CommandKind], ...] = ()
    """(vehicle, command) to queue now, in order."""
    events: tuple[Event, ...] = ()
    """Fleet events to log."""
    give_up: bool = False
    """End every vehicle's run now (exit NOT_ARMED)."""


@dataclass
class _Wanted:
    kind: CommandKind
    sent_s: float


@dataclass
class _Io:
    """One step: its instant, the vehicles as they show, and what the step gives."""

    now_s: float
    by_name: Mapping[str, VehicleStatus]
    cmds: list[tuple[str, CommandKind]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)


@dataclass
class FleetOperator:
    """The fleet's operator: one :meth:`step` per control period, :meth:`formation_command` for
    a view's command to the whole formation (both on the fleet's loop)."""

    config: FleetConfig
    names: tuple[str, ...]
    phase: FleetPhase = FleetPhase.WAITING
    out: list[str] = field(default_factory=list)
    """Vehicles that left the formation, in order."""
    rule_since_s: float | None = None
    """When the rule (or a formation land/abort/hold) began to apply (None: it does not)."""
    _goal: CommandKind = CommandKind.START_TRIAL
    """Where the sequence ends: START_TRIAL (the flight), ARM (operator: armed, then wait)."""
    _arm_t0_s: float | None = None
    _started_s: float | None = None
    """When every trial was told to start."""
    _land_at_s: float | None = None
    _held: tuple[str, ...] = ()
    _wanted: dict[str, _Wanted] = field(default_factory=dict)
    _pending: list[CommandKind] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.config.auto and self.phase == FleetPhase.WAITING:
            self.phase = FleetPhase.ARMING

    # ---- a view's command ---------------------------------------------------------------------

    def formation_command(self, kind: CommandKind) -> Event | None:
        """A view's command for every vehicle, acted on at the next :meth:`step`; the refusal
        to log (None: accepted)."""
        if kind in SELECT_KINDS:
            return _refused(
                f"{kind}: refused for a formation: it flies its formation mission "
                "(fly another mission file to change it)"
            )
        if self.phase == FleetPhase.STOPPED:
            return _refused(f"formation {kind}: refused: the formation is stopping")
        self._pending.append(kind)
        return None

    def vehicle_command_refusal(self, name: str, kind: CommandKind) -> Event | None:
        """Why a view's command for vehicle ``name`` alone must not reach it (None: it may)."""
        if kind == CommandKind.SELECT_MISSION:
            return _refused(f"{name}: {kind}: refused: it flies its formation mission")
        if kind in _SEQUENCE_COMMANDS and self.phase != FleetPhase.WAITING:
            return _refused(
                f"{name}: {kind}: refused: the formation's sequence flies it ({self.phase}); "
                "land, abort or hold reach one vehicle, the formation's controls all"
            )
        return None

    def stop(self) -> None:
        """The sequence ends (a signal, a failure): nothing more is commanded."""
        self.phase = FleetPhase.STOPPED
        self._wanted.clear()
        self._pending.clear()
        self._land_at_s = None

    # ---- one instant ----------------------------------------------------------------------------

    def step(self, now_s: float, vehicles: Sequence[VehicleStatus]) -> FleetStep:
        """The commands and events at ``now_s``."""
        if self.phase == FleetPhase.STOPPED:
            return FleetStep()
        io = _Io(now_s, {v.name: v for v in vehicles})
        for kind in self._pending:
            self._on_formation_command(io, kind)
        self._pending.clear()
        if self.phase in (FleetPhase.TAKEOFF, FleetPhase.TRIAL, FleetPhase.RULE):
            self._watch(io)
            if not self.config.auto and _all_down(io.by_name):
                # Operator mode: the flight is over; the next one is the operator's.
                self.phase, self._land_at_s = FleetPhase.WAITING, None
                io.events.append(Event("formation", "every vehicle on the ground: waiting"))
        give_up = False
        if self.phase == FleetPhase.ARMING:
            give_up = self._arming(io)
        elif self.phase == FleetPhase.TAKEOFF:
            self._takeoff(io)
        self._resend(io)
        return FleetStep(tuple(io.cmds), tuple(io.events), give_up=give_up)

    def _on_formation_command(self, io: _Io, kind: CommandKind) -> None:
        if kind in (CommandKind.ARM, CommandKind.START_TRIAL) and _all_down(io.by_name):
            self.phase, self._arm_t0_s, self._goal = FleetPhase.ARMING, None, kind
            self.rule_since_s, self._land_at_s, self.out = None, None, []
            self._started_s = None
            what = "arm together" if kind == CommandKind.ARM else "arm, take off, start together"
            io.events.append(Event("formation", f"formation {kind}: {what}"))
            return
        if kind in (CommandKind.TAKEOFF, CommandKind.START_TRIAL) and self.phase in (
            FleetPhase.WAITING,
            FleetPhase.ARMING,
            FleetPhase.TAKEOFF,
        ):
            if kind == CommandKind.START_TRIAL:
                self._goal = kind
            if self.phase == FleetPhase.TAKEOFF or not self._all_armed(io.by_name):
                if self.phase == FleetPhase.WAITING:
                    io.events.append(
                        Event("refused", f"formation {kind}: refused: not every vehicle armed", 3)
                    )
                return
            self._start_takeoff(io)
            return
        if kind in (CommandKind.TAKEOFF, CommandKind.START_TRIAL, CommandKind.ARM):
            io.events.append(Event("refused", f"formation {kind}: refused in {self.phase}", 3))
            return
        # land, abort, hold: to every vehicle at once; the sequence stops there.
        self.rule_since_s, self._land_at_s = io.now_s, None
        self._all_to(io, FleetPhase.RULE, kind, f"formation {kind}: to every vehicle")

    def _all_armed(self, by_name: Mapping[str, VehicleStatus]) -> bool:
        return all(v.state == FlightState.ARMED for v in by_name.values())

    def _start_takeoff(self, io: _Io) -> None:
        text = "every vehicle armed: take-off"
        self._all_to(io, FleetPhase.TAKEOFF, CommandKind.TAKEOFF, text)

    def _all_to(self, io: _Io, phase: FleetPhase, kind: CommandKind, text: str) -> None:
        """The fleet enters ``phase`` with ``kind`` to every vehicle on the same step."""
        self.phase = phase
        self._wanted.clear()
        io.events.append(Event("formation", text))
        for name in self.names:
            self._send(io, name, kind)

    def _arming(self, io: _Io) -> bool:
        """True: give up (auto)."""
        if self._arm_t0_s is None:
            self._arm_t0_s = io.now_s
        if self._all_armed(io.by_name):
            if self.config.auto or self._goal == CommandKind.START_TRIAL:
                self._start_takeoff(io)
            else:
                self.phase = FleetPhase.WAITING
                io.events.append(Event("formation", "every vehicle armed"))
            return False
        if io.now_s - self._arm_t0_s > self.config.arm_timeout_s:
            waiting = [
                f"{v.name} ({v.state})" for v in io.by_name.values() if v.state != FlightState.ARMED
            ]
            io.events.append(
                Event(
                    "formation_gave_up",
                    f"not every vehicle armed within {self.config.arm_timeout_s:g} s "
                    f"(fly --arm-timeout): {', '.join(waiting)}; the formation does not fly: "
                    "disarming those armed",
                    4,
                )
            )
            if self.config.auto:
                self.phase = FleetPhase.GAVE_UP
                self._wanted.clear()  # every run ends now: nothing is asked again
                return True
            self.phase = FleetPhase.WAITING
            for v in io.by_name.values():
                if v.state in (FlightState.PREFLIGHT, FlightState.ARMED):
                    self._send(io, v.name, CommandKind.LAND)
            return False
        arming = (FlightState.PREFLIGHT, FlightState.ARMED)
        if all(v.state in arming or v.preflight_ok for v in io.by_name.values()):
            for v in io.by_name.values():
                w = self._wanted.get(v.name)
                if v.state in GROUND_STATES and not v.armed and w is None:
                    self._send(io, v.name, CommandKind.ARM)
        return False

    def _takeoff(self, io: _Io) -> None:
        started = self.config.auto or self._goal == CommandKind.START_TRIAL
        if started and all(v.ready_for_trial for v in io.by_name.values()):
            self._started_s = io.now_s
            text = "every vehicle ready: the trials start"
            self._all_to(io, FleetPhase.TRIAL, CommandKind.START_TRIAL, text)

    def _watch(self, io: _Io) -> None:
        ruled = self.rule_since_s is not None
        start_missed = (
            self.phase == FleetPhase.TRIAL
            and self._started_s is not None
            and io.now_s - self._started_s >= self.config.resend_s
        )
        left = [
            (v.name, why)
            for v in io.by_name.values()
            if v.name not in self.out
            and (why := _left_because(v, self.phase, following=ruled, start_missed=start_missed))
        ]
        if left:
            self.out.extend(name for name, _ in left)
            text = "; ".join(f"{name} left the formation ({why})" for name, why in left)
            if ruled:
                io.events.append(Event("formation", text, 3))
            else:
                io.events.append(
                    Event("formation_failsafe", f"{text}: the others {self.config.rule}", 4)
                )
                self._apply_rule(io)
                for name, why in left:
                    if why == _NOT_STARTED:
                        self._send(io, name, CommandKind.LAND)
        if self.rule_since_s is None:
            airborne = {
                v.name: v.p_world_m
                for v in io.by_name.values()
                if v.state in FLYING and v.p_world_m is not None
            }
            breaches = separation_breaches(airborne, self.config.min_separation_m)
            if breaches:
                text = ", ".join(f"{a}-{b} {d:.2f} m" for a, b, d in breaches)
                io.events.append(
                    Event(
                        "separation_breach",
                        f"{text} < {self.config.min_separation_m:g} m: every vehicle "
                        f"{self.config.rule}",
                        4,
                    )
                )
                self._apply_rule(io)
        if self._land_at_s is not None and io.now_s >= self._land_at_s:
            self._land_at_s = None
            io.events.append(
                Event("formation", f"held {self.config.hold_timeout_s:g} s: the others land")
            )
            for name in self._held:
                if name not in self.out:
                    self._send(io, name, CommandKind.LAND)

    def _apply_rule(self, io: _Io) -> None:
        """The formation's rule on every vehicle still in it and still ours (not out, not
        handed to PX4, not done): ``hold`` holds those flying and lands the others."""
        self.phase, self.rule_since_s = FleetPhase.RULE, io.now_s
        hold = self.config.rule == FormationRule.HOLD
        self._wanted.clear()
        targets = [
            v
            for n in self.names
            if n not in self.out
            and not (v := io.by_name[n]).trial_completed
            and not v.ended
            and v.state not in GONE
        ]
        held = []
        for v in targets:
            holds = hold and _holds(v)
            self._send(io, v.name, CommandKind.HOLD if holds else CommandKind.LAND)
            if holds:
                held.append(v.name)
        if hold:
            self._held, self._land_at_s = tuple(held), io.now_s + self.config.hold_timeout_s

    def _retry_s(self, kind: CommandKind, v: VehicleStatus) -> float:
        if kind == CommandKind.START_TRIAL and v.ready_for_trial:
            return self.config.start_retry_s
        return self.config.resend_s

    def _send(self, io: _Io, name: str, kind: CommandKind) -> None:
        """Queue now, and again every ``resend_s`` until the vehicle acts on it."""
        io.cmds.append((name, kind))
        self._wanted[name] = _Wanted(kind, io.now_s)

    def _resend(self, io: _Io) -> None:
        for name, w in list(self._wanted.items()):
            v = io.by_name.get(name)
            if w.kind == CommandKind.HOLD and v is not None and v.state not in HOLDABLE:
                w.kind = CommandKind.LAND  # nothing to hold on the ground (armed: disarm)
            if v is None or v.ended or _acted_on(w.kind, v):
                del self._wanted[name]
            elif io.now_s - w.sent_s >= self._retry_s(w.kind, v):
                io.cmds.append((name, w.kind))
                w.sent_s = io.now_s


_SEQUENCE_COMMANDS = (
    CommandKind.ARM,
    CommandKind.TAKEOFF,
    CommandKind.START_TRIAL,
    CommandKind.SELECT_CONTROLLER,
)
"""A view's commands for one vehicle that the fleet's running sequence refuses."""

_NOT_STARTED = "did not start its trial with the others"


def _all_down(by_name: Mapping[str, VehicleStatus]) -> bool:
    """Every vehicle on the ground, disarmed, nothing in progress."""
    return all(v.state in GROUND_STATES and not v.armed for v in by_name.values())


def _refused(text: str) -> Event:
    return Event("refused", text, 3)


def _holds(v: VehicleStatus) -> bool:
    """A hold command would hold ``v`` (it flies; a vehicle landing low may be on the ground,
    where its state machine refuses a hold, so a landing one is landed on)."""
    return v.state in HOLDABLE and v.state != FlightState.LANDING


def _acted_on(kind: CommandKind, v: VehicleStatus) -> bool:
    """The vehicle is where ``kind`` takes it (or past it)."""
    s = v.state
    if kind == CommandKind.ARM:
        return s not in GROUND_STATES
    if kind == CommandKind.TAKEOFF:
        return s != FlightState.ARMED or v.ready_for_trial
    if kind == CommandKind.START_TRIAL:
        # A mocap hold drops the commands it gets: the start waits for the hold to end.
        return s not in (FlightState.TAKEOFF, FlightState.ARMED, FlightState.HOLD)
    if kind == CommandKind.HOLD:
        return s in (FlightState.LOITER, FlightState.HOLD, *GONE)
    # land, abort, stop: down or going down, or handed over.
    return s in (FlightState.LANDING, *GONE) or (s in GROUND_STATES and not v.armed)


def _left_because(
    v: VehicleStatus, phase: FleetPhase, following: bool, start_missed: bool = False
) -> str:
    """Why ``v`` is out of the formation now ('' if it is not), once take-off was commanded;
    ``following``: the rule applies, and landing is what it asks; ``start_missed``: the start
    command is ``resend_s`` old, so a vehicle still waiting to start did not start with them."""
    if v.state in GONE:
        return str(v.state)
    if v.trial_completed or following:
        return ""
    if v.ended:
        return "its run ended"
    if v.tick_failing and v.state in FLYING:
        return "its control tick keeps failing"
    if v.state == FlightState.LOITER:
        return "holding position, out of its trial"
    if start_missed and v.state in (FlightState.TAKEOFF, FlightState.ARMED):
        return _NOT_STARTED
    if v.flew and v.state in (FlightState.LANDING, *GROUND_STATES):
        return "landed early" if v.state != FlightState.LANDING else "landing early"
    if phase in (FleetPhase.TAKEOFF, FleetPhase.TRIAL) and v.state in GROUND_STATES:
        return "back on the ground unarmed" if not v.armed else f"on the ground ({v.state})"
    return ""


def fleet_exit_code(
    codes: Mapping[str, int],
    names: Sequence[str],
    out: Sequence[str],
    gave_up: bool,
    monitor_failed: bool = False,
) -> int:
    """The fleet's exit code from each vehicle's (see the module docstring)."""
    if gave_up:
        return ExitCode.NOT_ARMED
    for name in (*out, *names):
        code = codes.get(name, ExitCode.ENDED_EARLY)
        if code != ExitCode.OK:
            return code
    return ExitCode.ENDED_EARLY if monitor_failed else ExitCode.OK
