"""What the live service shows an operator, and what an operator can ask of it.

The service publishes a :class:`LiveSnapshot` at >= 10 Hz to its views (the viser dashboard,
replay); views send :class:`OperatorCommand` back through a thread-safe ``submit`` callable that
the service provides (it posts into the service's asyncio loop; a view never calls the
controller). The flight state machine answers each command by accepting it or refusing it with a
reason, shown in the next snapshots (``last_command_result``).

Selecting a mission or a controller is a command too (``select_mission`` with a mission file's
path, ``select_controller`` with a controller name): the service honours it only on the ground,
disarmed, and shows the selection it actually has in ``mission_source``/``controller``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from groundstation.core.missions import Mission, Reference

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class CommandKind(StrEnum):
    """What can be asked of the flight: a view's buttons and selectors, and the service's stop."""

    ARM = "arm"
    TAKEOFF = "takeoff"
    START_TRIAL = "start_trial"
    LAND = "land"
    ABORT = "abort"
    HOLD = "hold"
    """In the air (take-off, trial, landing): hover where the vehicle is (loiter) until a land,
    an abort or the loiter timeout; a trial it interrupts has ended, not completed."""
    SELECT_MISSION = "select_mission"
    SELECT_CONTROLLER = "select_controller"
    STOP = "stop"
    """The service's own (a signal, the end of the run): lands as abort does; never a view's."""


COMMAND_KINDS = tuple(k for k in CommandKind if k is not CommandKind.STOP)
"""What a view may send."""

SELECT_KINDS = (CommandKind.SELECT_MISSION, CommandKind.SELECT_CONTROLLER)
"""Commands that change what is flown (mission, controller) rather than how it flies."""


def command_kind(text: str) -> CommandKind | None:
    """The view command named ``text`` (None if it names none: a view refuses it in one line)."""
    try:
        kind = CommandKind(text)
    except ValueError:
        return None
    return kind if kind in COMMAND_KINDS else None


@dataclass(frozen=True)
class OperatorCommand:
    """A request from a view (a click)."""

    kind: CommandKind
    """What is asked (a view sends one of COMMAND_KINDS)."""
    arg: str = ""
    """Mission path for select_mission, controller name for select_controller, else ''."""
    client_id: int = -1
    """The view's client that sent it (one operator holds control at a time)."""

    def __post_init__(self) -> None:
        # A kind given as text (a test, a pickled command from an older view) must name one.
        if not isinstance(self.kind, CommandKind):
            object.__setattr__(self, "kind", CommandKind(self.kind))


@dataclass(frozen=True)
class MissionView:
    """The static part of a trial, sent once per mission."""

    name: str
    """Mission name."""
    reference_path_world_m: tuple[Vec3, ...]
    """The trial's reference positions, sampled in time, world ENU, m."""
    geofence_min_m: Vec3
    """Geofence lower corner, m."""
    geofence_max_m: Vec3
    """Geofence upper corner, m."""
    fan_position_world_m: Vec3 | None
    """Fan centre (fan trials), m."""
    fan_direction_world: Vec3 | None
    """Fan blowing direction (unit)."""


def _vec3(v: object) -> Vec3:
    a = np.asarray(v, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


def mission_view(mission: Mission, samples: int = 400) -> MissionView:
    """The static part of a trial: its reference path (the start point, then ``samples``
    positions evenly spaced over the trial), geofence and fan."""
    ref = Reference(mission)
    duration_s = max(mission.duration_s, 1e-3)
    path = tuple(
        _vec3(ref.sample(float(t)).p_world_m) for t in np.linspace(0.0, duration_s, samples)
    )
    start = _vec3(ref.start_position())
    if path and start != path[0]:
        # A take-off trial starts on the floor, below its first reference point.
        path = (start, *path)
    fan = mission.disturbance.fan
    return MissionView(
        name=mission.name,
        reference_path_world_m=path,
        geofence_min_m=mission.geofence.min_m,
        geofence_max_m=mission.geofence.max_m,
        fan_position_world_m=None if fan is None else fan.position_world_m,
        fan_direction_world=None if fan is None else fan.direction_world,
    )


@dataclass(frozen=True)
class LiveSnapshot:
    """The live state at one instant (driver clock ``t_s``)."""

    t_s: float
    """Service clock, s."""
    flight_state: str
    """A :class:`~groundstation.core.flight_fsm.FlightState`: idle, preflight, armed, takeoff,
    trial, landing, loiter, landed, hold, px4_land, abort."""
    mission_name: str
    """Selected mission."""
    controller: str
    """Selected position controller."""
    p_world_m: Vec3 | None
    """Newest mocap position, world ENU, m (None without mocap)."""
    q_world_body: Quat | None
    """Newest mocap attitude, body FLU -> world ENU (w, x, y, z)."""
    reference_p_world_m: Vec3 | None
    """Reference position now, m."""
    nominal_p_world_m: tuple[Vec3, ...]
    """Nominal predicted positions over the horizon (Tube-MPC/MPC), m; empty otherwise."""
    tube_halfwidth_m: Vec3 | None
    """Half-width of the tube S in position per axis, m (Tube-MPC only)."""
    tube_violation: bool
    """True while the measured position is outside the tube around the nominal state."""
    tube_violations: int
    """Control ticks so far with the measured position outside the tube."""
    position_error_m: Vec3 | None
    """p - p_ref, world ENU, m."""
    thrust_n: float | None
    """Commanded collective thrust, N."""
    solve_time_s: float | None
    """Solver time of the last control step, s."""
    link_up: bool
    """MAVLink heartbeat fresh."""
    link_rate_hz: float
    """MAVLink messages per second received."""
    mocap_rate_hz: float
    """Accepted mocap poses per second."""
    ev_rate_hz: float
    """External-vision messages per second sent to PX4."""
    px4_mode: str
    """PX4 mode name from HEARTBEAT ("OFFBOARD", "AUTO.LAND", ...; "" if unknown)."""
    armed: bool
    """PX4 armed flag."""
    battery_pct: float | None
    """Battery remaining, % (None if unknown)."""
    operator_client_id: int
    """View client holding control (-1 if nobody)."""
    last_command_result: str
    """"<kind>: accepted" or "<kind>: refused: <reason>" (empty before the first command); a
    selection shows "<kind>: building ..." until it is accepted or refused."""
    mission_source: str = ""
    """Path of the selected mission's file, as given to the service ('' if unknown): the
    mission selector's option, where the name alone may be ambiguous."""
    ready_for_trial: bool = False
    """Waiting at the start point for ``start_trial`` (``FsmConfig.start_on_command``)."""
