"""One live control tick as a step: no sockets, no clock reads.

``ControlTick.step(inputs) -> TickOutput``. Inputs: the tick's instant, the estimate predicted
to it (once), the newest pose, PX4's state, the operator's command and the arming checks'
verdict. Outputs: the attitude setpoint or position target to send (or nothing), the PX4
request to issue, the events to log, the command's result, and what the log records need.

The step runs the flight state machine, then streams what its action asks for:
- ``ground`` / ``hold``: level at the current heading, idle thrust on the ground, hover thrust
  in a hold (the ``px4`` baseline holds its position on the ground instead);
- ``takeoff`` / ``trial`` / ``landing`` / ``loiter``: the pipeline (reference -> controller ->
  attitude mapping) on a take-off move, the mission, a landing move, or a stationary reference
  at the position where the hold began (the mission's yaw); below the touchdown height the
  landing is flown by the touchdown loop; the ``px4`` baseline sends the reference as a
  position target. Each move starts with a controller reset.
Setpoints only ever come from a fresh tick; the state machine decides when streaming stops.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from groundstation.core.controllers.base import PositionController
from groundstation.core.estimator import PoseEstimator
from groundstation.core.flight_fsm import (
    AIRBORNE,
    FlightState,
    FlightStateMachine,
    FsmInputs,
    Px4Request,
    Stream,
)
from groundstation.core.live_view import CommandKind
from groundstation.core.maneuvers import (
    HoldableBox,
    ReferenceSource,
    StationaryReference,
    landing_move,
    start_distance_m,
    takeoff_move,
)
from groundstation.core.missions import Reference
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.pipeline import ControlPipeline, TickResult
from groundstation.core.rotations import euler_to_quat, yaw_of_quat
from groundstation.core.signals import (
    AttitudeSetpoint,
    Estimate,
    FloatArray,
    ReferenceSample,
)
from groundstation.live.events import Event
from groundstation.live.selection import ControlSetup
from groundstation.live.settings import LiveSettings
from groundstation.live.touchdown import TouchdownLaw, on_ground

PREFLIGHT_STATES = (FlightState.IDLE, FlightState.LANDED, FlightState.PREFLIGHT)
"""States where the arming checks decide something (elsewhere they are not evaluated)."""


@dataclass(frozen=True)
class Px4State:
    """PX4 as the newest HEARTBEAT shows it."""

    link_up: bool = False
    """A heartbeat is fresh."""
    armed: bool = False
    """Armed."""
    offboard: bool = False
    """In OFFBOARD."""
    auto_land: bool = False
    """In AUTO.LAND."""
    mode: str = ""
    """The mode's name ('' before the first heartbeat)."""
    landed: bool = False
    """PX4's land detector says landed (EXTENDED_SYS_STATE landed_state ON_GROUND)."""
    pilot: bool = False
    """In a mode a pilot flies (MANUAL, STABILIZED, ACRO, ALTCTL, POSCTL)."""


@dataclass(frozen=True)
class TickInputs:
    """What one tick is given."""

    now_s: float
    """The tick's instant, service clock, s."""
    estimate: Estimate | None
    """The estimate predicted to ``now_s`` (None before the first pose)."""
    pose: MocapSample | None
    """The newest accepted pose (None before the first)."""
    px4: Px4State
    """PX4's state."""
    command: CommandKind | None = None
    """The operator's (or the automatic operator's) command this tick (None: none)."""
    arm_result: str = ""
    """Result of this preflight's arm request: '', 'accepted', 'rejected:<reason>'."""
    preflight_refusal: str = ""
    """Why arming must wait ('' if it need not; only evaluated in ``PREFLIGHT_STATES``)."""


class Output(StrEnum):
    """What a tick sends."""

    NOTHING = "nothing"
    LEVEL = "level"
    """A level attitude at a fixed thrust (ground, hold, touchdown)."""
    POSITION = "position"
    """A position target (the ``px4`` baseline)."""
    CONTROL = "control"
    """The pipeline's attitude setpoint."""


@dataclass(frozen=True)
class PositionTarget:
    """A SET_POSITION_TARGET_LOCAL_NED for PX4's own position controller (world ENU)."""

    p_world_m: npt.NDArray[np.float64]
    """Position, m."""
    yaw_rad: float
    """Yaw (0 = east, counter-clockwise), rad."""
    v_world_mps: npt.NDArray[np.float64] | None = None
    """Velocity feed-forward, m/s (None: ignored)."""
    a_world_mps2: npt.NDArray[np.float64] | None = None
    """Acceleration feed-forward, m/s^2 (None: ignored)."""


@dataclass(frozen=True)
class Sent:
    """What a tick sends to PX4, and what its log records need."""

    output: Output
    """What is sent."""
    phase: str
    """The stream kind served ("touchdown" for the touchdown loop), as logged."""
    setpoint: AttitudeSetpoint | None = None
    """Attitude setpoint (stamped with the tick's instant): sent for ``LEVEL`` and ``CONTROL``;
    for the ``px4`` baseline on the ground only logged beside its position target."""
    thrust_normalized: float = 0.0
    """Its thrust as PX4 receives it."""
    position_target: PositionTarget | None = None
    """For ``POSITION``."""
    reference: ReferenceSample | None = None
    """The reference a ``POSITION`` tick served."""
    reference_t_s: float = 0.0
    """The time the reference was sampled at (mission time in the trial), s."""
    control: TickResult | None = None
    """The pipeline's result for ``CONTROL``."""
    tube_violation: bool = False
    """The newest pose is outside the tube around the nominal's first point."""

    @property
    def mission_t_s(self) -> float:
        """Mission time of the reference, -1 outside the trial, s."""
        return self.reference_t_s if self.phase == Stream.TRIAL else -1.0

    @property
    def timed(self) -> bool:
        """A tick whose compute time is measured (the controller or the reference ran)."""
        return self.control is not None or self.reference is not None


@dataclass(frozen=True)
class TickOutput:
    """What one tick asks the service to do and to log."""

    now_s: float
    """The tick's instant, s."""
    state: FlightState
    """The flight state after the tick."""
    previous_state: FlightState
    """The flight state before it."""
    sent: Sent
    """What to send and log."""
    request: Px4Request | None = None
    """PX4 request to issue now."""
    events: tuple[Event, ...] = ()
    """To log, in order."""
    result: str | None = None
    """The operator command's result to show (None: unchanged)."""


@dataclass(frozen=True)
class ErrorResponse:
    """What to do after a tick raised (:meth:`ControlTick.after_error`)."""

    setpoint: AttitudeSetpoint | None
    """A level hover setpoint to send (None: send nothing)."""
    request: Px4Request | None = None
    """Hand to PX4: the state machine has not (the tick raises before or inside it)."""


class ControlTick:
    """The live tick's memory: the state machine, the trial clock, the take-off and landing
    moves, the touchdown loop and the controller-failure counters."""

    def __init__(self, settings: LiveSettings, setup: ControlSetup, estimator: PoseEstimator):
        self.fsm = FlightStateMachine(settings.fsm)
        self._estimator = estimator
        self.touchdown = TouchdownLaw(settings.touchdown)
        self.trial_t0_s: float | None = None
        """When the trial started (None: not running), s."""
        self.trial_completed = False
        """A trial ran to its end and the landing began."""
        self.flew = False
        """The vehicle has been airborne."""
        self.ended_by = ""
        """What ended the flight early: a hold, a hand-over to PX4, an abort ('' if nothing)."""
        self.loiter_p_world_m: FloatArray | None = None
        """Where the loiter holds (kept through a mocap hold inside it; None: no loiter)."""
        self.abort_t_s: float | None = None
        """When the abort state was entered (None: not in it), s."""
        self.last_control: TickResult | None = None
        """The newest pipeline result (None after a selection)."""
        self.tube_violation = False
        self.tube_violations = 0
        self.fallbacks_in_row = 0
        self._error_handover_s: float | None = None
        self._phase = ""
        self._maneuver: ReferenceSource | None = None
        self._maneuver_t0_s = 0.0
        self.install(setup)

    def install(self, setup: ControlSetup) -> None:
        """Fly ``setup`` from the next tick; what the previous controller produced is forgotten
        (no stale nominal plan or tube on the dashboard). The estimator is the vehicle's, not
        the mission's: it keeps its state across the swap."""
        self.s = setup.settings
        self.reference: Reference = setup.reference
        self.controller: PositionController | None = setup.controller
        self.pipeline: ControlPipeline | None = (
            ControlPipeline(
                self.reference, setup.controller, self._estimator, self.s.calibration.params
            )
            if setup.controller is not None
            else None
        )
        self.last_control = None
        self.tube_violation = False
        self.tube_violations = 0
        self.fallbacks_in_row = 0
        self._maneuver = None
        self._phase = ""

    @property
    def state(self) -> FlightState:
        """The flight state."""
        return self.fsm.state

    @property
    def controller_failing(self) -> bool:
        """As many controller failures in a row (fallbacks, or ticks that raised) as hand the
        vehicle to PX4 land (``FsmConfig.max_solver_fallbacks``): on the tick that makes it
        true, :meth:`after_error` hands over (a tick that raised), or the state machine does on
        the next one (its solver-failure rule, on the same count). The fleet reads it as the
        vehicle leaving the formation."""
        return self.fallbacks_in_row >= self.s.fsm.max_solver_fallbacks

    @property
    def ready_for_trial(self) -> bool:
        """Waiting at the start point for ``start_trial`` (``FsmConfig.start_on_command``): in
        take-off hovering there, or armed on the ground at a take-off trial's start."""
        return self.fsm.memory.ready_for_trial

    def on_ground(self, est: Estimate) -> bool:
        """The on-ground detector on ``est``."""
        return on_ground(self.s.touchdown, float(est.p_world_m[2]), float(est.v_world_mps[2]))

    def step(self, i: TickInputs) -> TickOutput:
        """One tick at ``i.now_s``."""
        now, s = i.now_s, self.s
        events: list[Event] = []
        fsm_in = self._fsm_inputs(i)
        prev = self.fsm.state
        action = self.fsm.update(fsm_in)
        state = self.fsm.state
        if state != prev:
            events.append(Event(f"state:{state}", f"{prev} -> {state}"))
            if state in AIRBORNE:
                self.flew = True
            if prev == FlightState.TRIAL and state == FlightState.LANDING and fsm_in.trial_done:
                self.trial_completed = True
            early = (FlightState.PX4_LAND, FlightState.ABORT, FlightState.LOITER)
            if state in early and not self.ended_by:
                self.ended_by = action.event or state
            self.abort_t_s = now if state == FlightState.ABORT else None
        for message in action.events:
            serious = message.startswith(("fault", "warning"))
            events.append(Event("fsm", message, 3 if serious else 2))
        result: str | None = None
        if action.refusal:
            result = action.refusal
            events.append(Event("refused", action.refusal, 3))
        elif i.command is not None and i.command != CommandKind.STOP:
            result = f"{i.command}: accepted"
        if action.start_trial:
            self.trial_t0_s = now
            if prev != FlightState.TAKEOFF and self.controller is not None:
                # Straight from the ground: no take-off move has reset it since its last flight.
                self.controller.reset()
            events.append(Event("trial_start", f"trial {s.mission.name} starts"))
        if self.trial_t0_s is not None and state not in (FlightState.TRIAL, FlightState.HOLD):
            # A mocap hold pauses nothing: the mission clock runs on, the trial resumes after it.
            why = "ended by hold, not completed" if state == FlightState.LOITER else action.event
            events.append(Event("trial_end", f"trial {s.mission.name} ends ({why})"))
            self.trial_t0_s = None
        if state not in (FlightState.LOITER, FlightState.HOLD):
            self.loiter_p_world_m = None
        sent = self._stream(i, action.stream, events)
        return TickOutput(
            now_s=now,
            state=state,
            previous_state=prev,
            sent=sent,
            request=action.request,
            events=tuple(events),
            result=result,
        )

    def hover_setpoint(self, now_s: float, pose: MocapSample | None) -> AttitudeSetpoint | None:
        """After a tick raised: a level hover setpoint if the vehicle may be in the air (None on
        the ground). Counts as a controller failure."""
        self.fallbacks_in_row += 1
        if self.fsm.state not in (*AIRBORNE, FlightState.HOLD, FlightState.PX4_LAND):
            return None
        p = self.s.calibration.params
        yaw = self.s.mission.yaw_rad if pose is None else yaw_of_quat(pose.q_world_body)
        return AttitudeSetpoint(
            now_s, euler_to_quat(0.0, 0.0, yaw), p.normalized_to_thrust_n(p.hover_throttle)
        )

    def after_error(self, now_s: float, pose: MocapSample | None, px4: Px4State) -> ErrorResponse:
        """After a tick raised: hover (:meth:`hover_setpoint`) and, once ``max_solver_fallbacks``
        ticks in a row have failed in the air, hand to PX4 land here, repeated every
        ``handover_retry_s`` until PX4 reports AUTO.LAND, after which nothing is sent. A tick
        that raises before or inside the state machine never lets it see the failures, so the
        hand-over its solver-failure rule would make is made here."""
        sp = self.hover_setpoint(now_s, pose)
        c = self.s.fsm
        if sp is None or not self.controller_failing:
            return ErrorResponse(sp)
        if px4.auto_land:
            return ErrorResponse(None)
        last = self._error_handover_s
        if last is not None and now_s - last < c.handover_retry_s:
            return ErrorResponse(sp)
        self._error_handover_s = now_s
        return ErrorResponse(sp, Px4Request.PX4_LAND)

    def _fsm_inputs(self, i: TickInputs) -> FsmInputs:
        s, now, est = self.s, i.now_s, i.estimate
        fresh = i.pose is not None and i.pose.fresh(now, s.mocap_stale_s)
        d_start = (
            start_distance_m(est.p_world_m, self.reference.start_position(), self._holdable_m())
            if est is not None
            else float("inf")
        )
        inside = True
        if est is not None:
            p, fence = est.p_world_m, s.mission.geofence
            inside = all(fence.min_m[k] <= p[k] <= fence.max_m[k] for k in range(2)) and (
                fence.min_m[2] - s.geofence_floor_margin_m <= p[2] <= fence.max_m[2]
            )
        return FsmInputs(
            now_s=now,
            link_up=i.px4.link_up,
            mocap_fresh=fresh,
            preflight_ok=not i.preflight_refusal,
            preflight_reason=i.preflight_refusal,
            armed=i.px4.armed,
            offboard=i.px4.offboard,
            px4_landing=i.px4.auto_land,
            near_start=d_start < s.fsm.arrive_tolerance_m,
            near_start_wide=d_start < s.fsm.takeoff_wide_tolerance_m,
            trial_done=self.trial_t0_s is not None
            and now - self.trial_t0_s >= s.mission.duration_s,
            on_ground=est is not None and self.on_ground(est),
            geofence_ok=inside,
            solver_fallbacks_in_row=self.fallbacks_in_row,
            command=i.command,
            arm_result=i.arm_result,
            px4_landed=i.px4.landed,
            pilot_mode=i.px4.pilot,
        )

    def _stream(self, i: TickInputs, kind: Stream, events: list[Event]) -> Sent:
        s, now, est = self.s, i.now_s, i.estimate
        p = s.calibration.params
        if kind != Stream.LANDING:
            self.touchdown.reset()
        if kind == Stream.NONE:
            self._phase = kind
            return Sent(output=Output.NOTHING, phase=kind)
        if kind == Stream.LANDING and est is not None and self.pipeline is not None:
            was_above = self.touchdown.started_s is None
            thrust = self.touchdown.thrust(
                now,
                float(est.p_world_m[2]),
                float(est.v_world_mps[2]),
                p.hover_throttle,
                s.idle_thrust_normalized,
            )
            if thrust is not None:
                if was_above:
                    td = s.touchdown
                    events.append(
                        Event(
                            "touchdown",
                            f"landing below {td.height_m:g} m: descending at "
                            f"{td.speed_mps:g} m/s to the ground",
                        )
                    )
                self._phase = kind
                return self._level(now, yaw_of_quat(est.q_world_body), thrust, "touchdown")
        if kind in (Stream.GROUND, Stream.HOLD) or est is None:
            self._phase = kind
            yaw = s.mission.yaw_rad if est is None else yaw_of_quat(est.q_world_body)
            thrust = s.idle_thrust_normalized if kind == Stream.GROUND else p.hover_throttle
            level = self._level(now, yaw, thrust, kind)
            if self.controller is None and kind == Stream.GROUND and est is not None:
                target = PositionTarget(est.p_world_m, s.mission.yaw_rad)
                return replace(level, output=Output.POSITION, position_target=target)
            return level
        ref, ref_t = self._reference_for(kind, now, est.p_world_m)
        if self.pipeline is None:
            r = ref.sample(ref_t)
            return Sent(
                output=Output.POSITION,
                phase=kind,
                position_target=PositionTarget(
                    r.p_world_m, r.yaw_rad, r.v_world_mps, r.a_world_mps2
                ),
                reference=r,
                reference_t_s=ref_t,
            )
        res = self.pipeline.tick(now, ref_t, ref, estimate=est)
        if res is None:
            return Sent(output=Output.NOTHING, phase=kind)
        self.last_control = res
        status = res.output.diagnostics.status
        self.fallbacks_in_row = self.fallbacks_in_row + 1 if status.startswith("fallback") else 0
        self._check_tube(res, i.pose)
        return Sent(
            output=Output.CONTROL,
            phase=kind,
            setpoint=res.setpoint,
            thrust_normalized=p.thrust_n_to_normalized(res.setpoint.thrust_n),
            control=res,
            reference_t_s=ref_t,
            tube_violation=self.tube_violation,
        )

    def _level(self, now: float, yaw_rad: float, thrust: float, phase: str) -> Sent:
        p = self.s.calibration.params
        sp = AttitudeSetpoint(
            now, euler_to_quat(0.0, 0.0, yaw_rad), p.normalized_to_thrust_n(thrust)
        )
        return Sent(output=Output.LEVEL, phase=phase, setpoint=sp, thrust_normalized=thrust)

    def _reference_for(
        self, kind: Stream, now: float, p_now: npt.NDArray[np.float64]
    ) -> tuple[ReferenceSource, float]:
        if kind == Stream.TRIAL and self.trial_t0_s is not None:
            return self.reference, now - self.trial_t0_s
        if kind != self._phase or self._maneuver is None:
            self._maneuver_t0_s = now
            s = self.s
            if kind == Stream.LOITER:
                if self.loiter_p_world_m is None:
                    self.loiter_p_world_m = np.asarray(p_now, dtype=np.float64).copy()
                self._maneuver = StationaryReference(self.loiter_p_world_m, s.mission.yaw_rad)
            elif kind == Stream.TAKEOFF:
                self._maneuver = takeoff_move(
                    p_now,
                    self.reference.start_position(),
                    s.takeoff_speed_mps,
                    s.mission.yaw_rad,
                    0.0,
                    self._holdable_m(),
                )
            else:
                self._maneuver = landing_move(p_now, s.landing_speed_mps, s.mission.yaw_rad, 0.0)
            if self.controller is not None:
                self.controller.reset()
        self._phase = kind
        return self._maneuver, now - self._maneuver_t0_s

    def _holdable_m(self) -> HoldableBox | None:
        # Tube-MPC holds only inside its tightened set (holdable_box_m); other controllers
        # any point they are given.
        return getattr(self.controller, "holdable_box_m", None)

    def _check_tube(self, res: TickResult, pose: MocapSample | None) -> None:
        d = res.output.diagnostics
        if d.tube_halfwidth_m is None or d.nominal_p_world_m is None or pose is None:
            self.tube_violation = False
            return
        err = np.abs(pose.p_world_m - d.nominal_p_world_m[0])
        self.tube_violation = bool(np.any(err > d.tube_halfwidth_m))
        if self.tube_violation:
            self.tube_violations += 1
