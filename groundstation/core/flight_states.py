"""The flight state machine's vocabulary (pure): its states, streams, PX4 requests, timings and
their timeout table, inputs, actions and memory. The transitions are in
:mod:`groundstation.core.flight_fsm`."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import StrEnum

from groundstation.core.live_view import CommandKind


class FlightState(StrEnum):
    """The machine's states (see the module docstring for the transitions)."""

    IDLE = "idle"
    PREFLIGHT = "preflight"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    TRIAL = "trial"
    LANDING = "landing"
    LOITER = "loiter"
    """Holding the position where an operator's (or the formation's) hold began."""
    LANDED = "landed"
    HOLD = "hold"
    PX4_LAND = "px4_land"
    ABORT = "abort"


class Stream(StrEnum):
    """What the service streams to PX4 in a state (``Action.stream``)."""

    NONE = "none"
    GROUND = "ground"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    TRIAL = "trial"
    LANDING = "landing"
    LOITER = "loiter"


class Px4Request(StrEnum):
    """A request the service sends PX4 (``Action.request``)."""

    OFFBOARD = "offboard"
    ARM = "arm"
    DISARM = "disarm"
    PX4_LAND = "px4_land"


STATES = tuple(FlightState)
"""Every state."""


@dataclass(frozen=True)
class FsmConfig:
    """Timings and thresholds of the state machine."""

    stream_before_offboard_s: float = 1.2
    """Setpoints must stream this long before the OFFBOARD request (PX4 needs > 1 s)."""
    arm_deadline_s: float = 15.0
    """How long arming may be TEMPORARILY_REJECTED (EKF aligning) before giving up."""
    preflight_grace_s: float = 0.5
    """Once preflight streams, a failing check must persist this long to cancel it (a mocap
    blip must not disarm a vehicle that is arming), s."""
    takeoff_hold_s: float = 1.0
    """Time within ``arrive_tolerance_m`` of the start point before the trial starts."""
    arrive_tolerance_m: float = 0.10
    """Distance to the start point that counts as arrived, m."""
    mocap_hold_s: float = 0.5
    """Open-loop hold after mocap is lost before handing to PX4 land, s."""
    max_solver_fallbacks: int = 15
    """Consecutive controller fallbacks (0.5 s at 30 Hz) before landing."""
    touchdown_hold_s: float = 0.5
    """Time on the ground (low, slow) before disarming."""
    handover_retry_s: float = 2.0
    """A PX4 land (or disarm) request not reflected in the HEARTBEAT is repeated this often, s."""
    preflight_timeout_s: float = 25.0
    """Preflight (streaming, OFFBOARD, arm) must end armed in OFFBOARD within this, s (covers
    ``stream_before_offboard_s`` + ``arm_deadline_s`` and the ACKs)."""
    armed_timeout_s: float = 8.0
    """Armed on the ground without a take-off this long: disarm (PX4 itself disarms after
    COM_DISARM_PRFLT, 10 s by default), s."""
    takeoff_timeout_s: float = 20.0
    """Take-off not converged within ``arrive_tolerance_m`` after this long: a warning, and the
    trial starts at the first tick within ``takeoff_wide_tolerance_m`` (no hold time), s."""
    takeoff_wide_tolerance_m: float = 0.30
    """The wider band a late take-off's trial starts in, m."""
    takeoff_land_timeout_s: float = 40.0
    """Take-off not even within the wider band after this long: land, s."""
    landing_timeout_s: float = 30.0
    """A landing not on the ground after this long is handed to PX4 land, s."""
    disarm_timeout_s: float = 10.0
    """On the ground, PX4 still armed this long after our disarm was due (its land detector
    never reported landed, or it refused): hand to PX4 land, whose land detector disarms, s."""
    px4_land_timeout_s: float = 60.0
    """PX4 land still armed after this long: stop asking (abort; PX4 keeps the vehicle), s."""
    loiter_timeout_s: float = 30.0
    """A hold (loiter) not followed by a land (or abort) this long: land, s."""
    start_on_command: bool = False
    """A take-off that arrives at the start point waits there, ready, for ``start_trial``
    instead of starting the trial (a formation starts every vehicle's trial on one tick)."""
    start_wait_timeout_s: float = 60.0
    """Ready at the start point (``start_on_command``) without a ``start_trial`` this long:
    land, s."""


@dataclass(frozen=True)
class FsmInputs:
    """What the service knows at one instant."""

    now_s: float
    """Service clock, s."""
    link_up: bool
    """PX4 heartbeat fresh."""
    mocap_fresh: bool
    """A pose newer than the staleness limit."""
    preflight_ok: bool
    """Every preflight check passes (mocap rate, EV fused, battery, parameters)."""
    preflight_reason: str
    """Why not, when ``preflight_ok`` is False."""
    armed: bool
    """PX4 armed (HEARTBEAT)."""
    offboard: bool
    """PX4 in OFFBOARD (HEARTBEAT)."""
    px4_landing: bool
    """PX4 in AUTO.LAND (HEARTBEAT)."""
    near_start: bool
    """Within the arrive tolerance of the trial's start point."""
    trial_done: bool
    """Mission time past the trial's duration."""
    on_ground: bool
    """Touchdown detector: low and slow."""
    geofence_ok: bool
    """Inside the mission's geofence box."""
    solver_fallbacks_in_row: int
    """Consecutive controller fallbacks."""
    command: CommandKind | None = None
    """Operator/auto request this instant (None: none)."""
    arm_result: str = ""
    """Result of the last arm attempt: '', 'accepted', 'rejected:<reason>'."""
    px4_landed: bool = False
    """PX4's land detector reports landed (EXTENDED_SYS_STATE landed_state ON_GROUND)."""
    near_start_wide: bool = False
    """Within ``takeoff_wide_tolerance_m`` of the trial's start point."""
    pilot_mode: bool = False
    """PX4 is in a mode a pilot flies (MANUAL, STABILIZED, ACRO, ALTCTL, POSCTL): an RC switch."""

    def __post_init__(self) -> None:
        # A command given as text (a test's table) must name one: a typo raises here.
        if self.command is not None and not isinstance(self.command, CommandKind):
            object.__setattr__(self, "command", CommandKind(self.command))


@dataclass(frozen=True)
class Action:
    """What the service must do now."""

    stream: Stream
    """What to stream to PX4 now."""
    request: Px4Request | None = None
    """PX4 request to issue now (None: none)."""
    start_trial: bool = False
    """Start the mission clock now."""
    event: str = ""
    """A state change or fault to log ("" if none): the last of this instant's (``events``)."""
    refusal: str = ""
    """Why the operator's command was refused ("" if it was not)."""
    prior_events: tuple[str, ...] = ()
    """Events of this instant before ``event``, in order: a late take-off's warning on the tick
    its trial starts, "mocap back" before what the resumed state did on that tick."""

    @property
    def events(self) -> tuple[str, ...]:
        """Every event of this instant to log, in order."""
        return (*self.prior_events, self.event) if self.event else self.prior_events


@dataclass(frozen=True)
class FsmState:
    """The machine's memory."""

    state: FlightState = FlightState.IDLE
    """The current state."""
    since_s: float = 0.0
    """When the state was entered, s; a mocap hold inside it does not restart it (resuming
    restores it), so the state's timeouts run on through holds."""
    streaming_since_s: float | None = None
    """When ground setpoints started streaming (preflight), s."""
    offboard_requested: bool = False
    """OFFBOARD asked for in this preflight."""
    arm_requested_s: float | None = None
    """When arming was first asked for in this preflight, s."""
    preflight_bad_s: float | None = None
    """Since when the preflight checks have been failing (None: they pass), s."""
    near_since_s: float | None = None
    """When the vehicle came near the start point, s."""
    mocap_lost_s: float | None = None
    """When mocap went stale in the air, s."""
    ground_since_s: float | None = None
    """When the touchdown detector first said on ground, s."""
    resume_state: FlightState = FlightState.TAKEOFF
    """Where a mocap hold returns to (set on entering ``hold``)."""
    resume_since_s: float = 0.0
    """The ``since_s`` the hold's ``resume_state`` gets back when mocap returns (that state's
    start: the hold pauses none of its timeouts), s."""
    request_s: float | None = None
    """When the pending PX4 request (land hand-over, disarm) was last issued, s."""
    disarm_wanted: bool = False
    """We want PX4 disarmed (asked, or waiting for its land detector) and it still reports
    armed."""
    takeoff_late: bool = False
    """The take-off passed ``takeoff_timeout_s``: the trial starts in the wider band."""
    pilot_took: bool = False
    """A pilot's mode was seen after we stopped commanding: hands off until disarmed."""
    ready_since_s: float | None = None
    """``start_on_command``: when this take-off (or arm on the ground at the start) first became
    ready for the trial (None: not yet), s."""
    at_start: bool = False
    """``start_on_command``, once ready: still at the start point on the last update."""

    @property
    def ready_for_trial(self) -> bool:
        """``start_on_command``: waiting at the start point for ``start_trial`` now (in take-off,
        or armed on the ground at a take-off trial's start)."""
        waiting = self.state in (FlightState.TAKEOFF, FlightState.ARMED)
        return waiting and self.ready_since_s is not None and self.at_start


AIRBORNE = (FlightState.TAKEOFF, FlightState.TRIAL, FlightState.LANDING, FlightState.LOITER)
"""States where our controller flies the vehicle (the air faults and the mocap hold apply)."""


@dataclass(frozen=True)
class StateTimeout:
    """How long a state may wait for what it waits for, and what happens then."""

    states: tuple[FlightState, ...]
    """The state(s) the row is about."""
    waits_for: str
    """What ends the state normally (``{field}`` placeholders: :class:`FsmConfig` values)."""
    limit: str
    """The :class:`FsmConfig` field holding the timeout ('' for the trial: the mission's
    duration)."""
    response: str
    """What the machine does when the time is up (placeholders as in ``waits_for``)."""


STATE_TIMEOUTS = (
    StateTimeout(
        (FlightState.PREFLIGHT,),
        "armed in OFFBOARD (stream, OFFBOARD, arm ACK)",
        "preflight_timeout_s",
        "back to idle, arm refused with the reason (disarm if PX4 armed)",
    ),
    StateTimeout(
        (FlightState.ARMED,),
        "a take-off command (`start_on_command`, on the ground at a take-off trial's start: "
        "`start_trial`)",
        "armed_timeout_s",
        "disarm, back to idle",
    ),
    StateTimeout(
        (FlightState.TAKEOFF,),
        "{takeoff_hold_s:g} s within {arrive_tolerance_m:g} m of the start point, as near it as "
        "the controller holds (Tube-MPC: clipped into X_bar, a tube half-width above a floor)",
        "takeoff_timeout_s",
        "warning; the trial starts at the first tick within {takeoff_wide_tolerance_m:g} m",
    ),
    StateTimeout(
        (FlightState.TAKEOFF,),
        "(late take-off) within {takeoff_wide_tolerance_m:g} m",
        "takeoff_land_timeout_s",
        "land (our landing, no trial)",
    ),
    StateTimeout(
        (FlightState.TAKEOFF,),
        "(`start_on_command`, ready at the start point) `start_trial`",
        "start_wait_timeout_s",
        "land (our landing, no trial)",
    ),
    StateTimeout((FlightState.TRIAL,), "the mission's end", "", "land"),
    StateTimeout(
        (FlightState.LANDING,),
        "{touchdown_hold_s:g} s on the ground",
        "landing_timeout_s",
        "hand to PX4 land",
    ),
    StateTimeout(
        (FlightState.LOITER,),
        "a land (or abort) command",
        "loiter_timeout_s",
        "land (our landing, from where it holds)",
    ),
    StateTimeout(
        (FlightState.LANDED, FlightState.IDLE),
        "PX4 disarmed (by COM_DISARM_LAND, or our normal disarm once PX4 reports landed)",
        "disarm_timeout_s",
        "hand to PX4 land (its land detector disarms); never a forced disarm",
    ),
    StateTimeout(
        (FlightState.HOLD,),
        "fresh mocap: back to the state it interrupted, whose timeouts ran on through the hold "
        "(counted from that state's start: a flickering mocap stretches none of them)",
        "mocap_hold_s",
        "hand to PX4 land",
    ),
    StateTimeout(
        (FlightState.PX4_LAND,),
        "PX4 disarmed after its landing",
        "px4_land_timeout_s",
        "abort: stop asking, PX4 keeps the vehicle",
    ),
)
"""Every state that waits, its timeout and its response (the README's table is made from this)."""

RESTING_STATES = (FlightState.IDLE, FlightState.LANDED, FlightState.ABORT)
"""States that wait for nothing: on the ground disarmed (idle, landed), or handed to PX4 for good
(abort: nothing is commanded; PX4's own failsafes fly). Idle and landed have a row above only
while a disarm is pending."""


def timeout_rows(c: FsmConfig) -> list[tuple[str, str, str, str]]:
    """(states, waits for, timeout, response) of :data:`STATE_TIMEOUTS` with ``c``'s values."""
    rows = []
    for t in STATE_TIMEOUTS:
        limit = f"{getattr(c, t.limit):g} s (`{t.limit}`)" if t.limit else "the mission's duration"
        states = ", ".join(str(s) for s in t.states)
        if set(t.states) <= set(RESTING_STATES):
            states += " (PX4 still armed)"
        values = asdict(c)
        rows.append((states, t.waits_for.format(**values), limit, t.response.format(**values)))
    return rows
