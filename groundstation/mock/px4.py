"""PX4 as the mock vehicle plays it: commander, EKF2's vision gate, offboard, land, parameters.

A state machine with time as an argument (``handle(t, rx)``, ``step(t)``, ``telemetry(t)``), so
it runs the same on the wall clock (``mock/service.py``) and on a fake clock in tests. It speaks
only the plain dataclasses of :mod:`groundstation.edges.mavlink.px4_vehicle_side` (our frames);
the UDP link and pymavlink stay there. Its airframe is a :class:`SimulatedVehicle` (the fast
sim's model and attitude loop): OFFBOARD attitude setpoints go straight to the vehicle's attitude
loop; everything else (OFFBOARD position setpoints, hold, take-off, land) goes through
:class:`Px4PositionControl`, a PX4-like cascade on the true state (the ``px4`` baseline).

What is modelled after PX4 v1.15 (each rule cites its source beside it):

* COMMAND_ACK results (``Commander::handle_command``): arming and mode switches refused ->
  TEMPORARILY_REJECTED, a wrongly addressed command -> FAILED (``mavlink_receiver.cpp``
  evaluate_target_ok), unknown commands -> UNSUPPORTED, termination while disarmed -> DENIED;
  forced disarm with param2 = 21196 always accepted; forced *arming* over MAVLink still runs the
  checks.
* Health and arming checks at 10 Hz (``Commander::run``): arming needs a global origin
  (SET_GPS_GLOBAL_ORIGIN or MAV_CMD_DO_SET_GLOBAL_ORIGIN) and EKF2's vision estimate converged
  (:mod:`~groundstation.core.ekf2`: no vision fused for ``ekf2_fusion_delay_s`` after boot, then
  ``ev_alignment_s`` of gap-free fusion); refusals say "Preflight Fail: ..." then "Arming
  denied: Resolve system health failures first" as PX4's checks and commander do. "Ready for
  takeoff" is said at the first check (PX4 says it before vision is fused: it is not a promise
  that arming will be accepted). Vision is ODOMETRY with estimator_type VISION/VIO/UNKNOWN
  (MOCAP-typed odometry goes to a topic EKF2 ignores) or VISION_POSITION_ESTIMATE.
* Offboard (``offboardCheck.cpp``): available while the newest setpoint is younger than
  COM_OF_LOSS_T (position setpoints also need a valid local position), as the last health check
  saw it; no minimum stream time, so MAVSDK's set-then-start 0.5 s later is accepted. Mode
  switches are free while disarmed; AUTO.LAND is always accepted. SET_ATTITUDE_TARGET without
  thrust, or addressed to another system, is ignored.
* Offboard loss: COM_OF_LOSS_T without setpoints -> hold for COM_FAIL_ACT_T -> the
  COM_OBL_RC_ACT action (lab default 4 = land).
* Land detector (:mod:`~groundstation.mock.land_detector`, MulticopterLandDetector.cpp, LNDMC_*);
  a normal disarm is refused with "Disarming denied: not landed" unless it says landed or maybe
  landed (``Commander::disarm``); auto-disarm COM_DISARM_LAND after landing, or COM_DISARM_PRFLT
  after arming without taking off (``Commander::checkForAutoDisarm``).
* Parameters with PX4's byte-wise integer encoding; TIMESYNC answered and sent; the messages
  outside the common dialect PX4 streams (:mod:`~groundstation.mock.foreign_dialect`).

Simplifications (stated): no RC, so manual modes (MANUAL, STABILIZED, ACRO, ALTCTL, POSCTL) fly
as POSCTL with centred sticks (hold); RTL flies home at its current height, then lands; attitude
is not estimated (the controllers see the true attitude); body-rate-only attitude setpoints hold
the last attitude setpoint.
"""

from __future__ import annotations

import math

from groundstation.core.controllers.px4_position import Px4PositionControl
from groundstation.core.ekf2 import Ekf2Vision
from groundstation.core.rotations import Quat, Vec3, yaw_of_quat
from groundstation.core.vehicle import (
    IDLE_COMMAND,
    SimulatedVehicle,
    VehicleCommand,
)
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.px4_modes import (
    AUTO_RTL,
    AUTO_TAKEOFF,
    TERMINATION,
    Px4AutoSubMode,
    Px4MainMode,
    Px4Mode,
)
from groundstation.edges.mavlink.vehicle_messages import (
    AttitudeTargetIn,
    AutopilotVersionOut,
    CommandAckOut,
    CommandIn,
    HeartbeatIn,
    Outbound,
    ParamRequestListIn,
    ParamRequestReadIn,
    ParamSetIn,
    PingIn,
    PingOut,
    PositionTargetIn,
    Received,
    SetGlobalOriginIn,
    SetModeIn,
    StatusTextOut,
    TimesyncIn,
    TimesyncOut,
    UnhandledIn,
    VisionPoseIn,
)
from groundstation.edges.mavlink.wire import (
    ARM_DISARM_FORCE_MAGIC,
    GlobalOrigin,
    MavCmd,
    MavResult,
    Severity,
    message_name,
)
from groundstation.mock.land_detector import LandDetector
from groundstation.mock.params import ParamTable
from groundstation.mock.px4_config import DEFAULT_PARAMS, MockPx4Config
from groundstation.mock.px4_ground import Px4Ground
from groundstation.mock.px4_inputs import Px4Inputs, SetpointKind
from groundstation.mock.px4_telemetry import EARTH_RADIUS_M, Home, Px4Telemetry, _Stream

FORCE_MAGIC = ARM_DISARM_FORCE_MAGIC
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming."""


_NO_POSITION_MODES = frozenset({modes.AUTO_LAND, TERMINATION, modes.OFFBOARD})
"""Modes that can run without a local position (OFFBOARD depends on the setpoint type)."""
_NOT_USER_INTENTIONS = frozenset({modes.AUTO_LAND, AUTO_RTL, TERMINATION})
"""Modes PX4 does not return to after a disarm (they prevent arming)."""


def _int_param(value: float) -> int:
    """A command parameter as an integer; NaN (MAVSDK's "unused") counts as 0."""
    return round(value) if math.isfinite(value) else 0


class MockPx4(Px4Inputs, Px4Ground, Px4Telemetry):
    """The PX4 look-alike: feed it with :meth:`handle`, run it with :meth:`step`, read
    :meth:`telemetry`. All times are seconds on one clock (the vehicle's)."""

    def __init__(self, config: MockPx4Config, vehicle: SimulatedVehicle) -> None:
        self._c = config
        self._vehicle = vehicle
        self._t_boot = vehicle.t_s
        self._t_last_step = vehicle.t_s
        self._params = ParamTable(DEFAULT_PARAMS)
        self._params.set("MPC_THR_HOVER", vehicle.params.hover_throttle)
        self._params.set("MAV_SYS_ID", config.system_id)
        for name, value in config.param_overrides:
            self._params.set(name, value)
        self._streams: dict[str, _Stream] = {
            name: _Stream(name, hz, hz, self._t_boot) for name, hz in config.stream_rates_hz
        }
        self._outbox: list[Outbound] = []
        self.events: list[tuple[float, str]] = []
        """(t_s, text) of every state change and refusal, for logs and tests."""
        self.counters: dict[str, int] = {}
        """Ignored or rejected input by reason (never an exception)."""
        # Commander
        self._armed = False
        self._armed_t = 0.0
        self._mode: Px4Mode = modes.POSCTL
        self._user_mode: Px4Mode = modes.POSCTL
        self._failsafe: str | None = None
        self._failsafe_action_t: float | None = None
        self._have_taken_off = False
        self._next_check_t = vehicle.t_s
        self._said_ready = False
        # Land detector
        self._land = LandDetector()
        self._landed = True
        self._landed_since = vehicle.t_s
        self._v_prev = vehicle.state.v_world_mps
        # Estimator
        self._origin: GlobalOrigin | None = None
        self._home: Home | None = None
        self._ekf = Ekf2Vision(
            vehicle.t_s,
            config.ekf2_fusion_delay_s,
            config.ev_alignment_s,
            config.ev_timeout_s,
            config.imu_accel_noise_mps2,
            config.imu_bias_mps2,
            config.seed,
        )
        self._ev_error_m = 0.0
        # Offboard
        self._offboard_ok = False
        self._sp_last_t: float | None = None
        self._sp_kind: SetpointKind | None = None
        self._att_sp_q: Quat | None = None
        self._att_sp_thrust = 0.0
        self._pos_sp: PositionTargetIn | None = None
        # Flight logic
        self._pos_ctl = Px4PositionControl()
        self._hold_p_world: Vec3 = vehicle.state.p_world_m
        self._hold_yaw = yaw_of_quat(vehicle.state.q_world_body)
        self._rtl_landing = False
        self._yaw_sp = self._hold_yaw
        self._command: VehicleCommand = IDLE_COMMAND
        # Battery
        self._consumed_mah = 0.0
        self._current_a = config.battery.idle_current_a
        self._remaining_override: float | None = None
        # Timesync
        self._gcs_heartbeat_t: float | None = None
        # Messages outside the dialect
        self._next_foreign_t = vehicle.t_s + 1.0
        self._event_sequence = 0

    # -- read-only views ----------------------------------------------------------------------

    @property
    def config(self) -> MockPx4Config:
        """The configuration."""
        return self._c

    @property
    def vehicle(self) -> SimulatedVehicle:
        """The airframe."""
        return self._vehicle

    @property
    def armed(self) -> bool:
        """Motors armed."""
        return self._armed

    @property
    def mode(self) -> Px4Mode:
        """Current navigation mode (what HEARTBEAT reports)."""
        return self._mode

    @property
    def landed(self) -> bool:
        """Land detector's verdict."""
        return self._landed

    @property
    def land_detector(self) -> LandDetector:
        """The land detector's three stages."""
        return self._land

    @property
    def ekf2(self) -> Ekf2Vision:
        """The estimator (fusion state and the estimate)."""
        return self._ekf

    @property
    def origin(self) -> GlobalOrigin | None:
        """The global origin, once set."""
        return self._origin

    @property
    def home(self) -> Home | None:
        """Home, once set."""
        return self._home

    @property
    def failsafe(self) -> str | None:
        """Active failsafe reason ("offboard_loss", "position_loss") or None."""
        return self._failsafe

    @property
    def last_command(self) -> VehicleCommand:
        """What the vehicle was last told (attitude setpoint and normalized thrust)."""
        return self._command

    def param(self, name: str) -> float | int:
        """Current value of a parameter (KeyError if unknown)."""
        return self._params[name]

    def set_param(self, name: str, value: float | int) -> None:
        """Set a parameter locally (as if from the PX4 shell); KeyError if unknown."""
        self._params.set(name, value)

    def set_battery_remaining(self, fraction: float | None) -> None:
        """Force the reported state of charge (fault injection); None returns to the model."""
        self._remaining_override = fraction

    def position_valid(self, t_s: float) -> bool:
        """The local position estimate is valid: vision fused, or vision not required (a test
        configuration in which the estimator is taken to know the true state)."""
        return self.ev_fused(t_s) or not self._c.require_vision

    def p_local_of_world(self, p_world_m: Vec3) -> Vec3:
        """World ENU -> PX4's local frame (ENU axes), with the origin-set z jump."""
        return (p_world_m[0], p_world_m[1], p_world_m[2] + self._local_offset_up())

    def p_world_of_local(self, p_local_m: Vec3) -> Vec3:
        """Inverse of :meth:`p_local_of_world`."""
        return (p_local_m[0], p_local_m[1], p_local_m[2] - self._local_offset_up())

    # -- inbound ------------------------------------------------------------------------------

    def handle(self, t_s: float, rx: Received) -> list[Outbound]:
        """React to one inbound message at ``t_s``; returns what to send right away."""
        msg = rx.message
        if isinstance(msg, CommandIn):
            return self._on_command(t_s, rx, msg)
        if isinstance(msg, AttitudeTargetIn):
            self._on_attitude_target(t_s, msg)
        elif isinstance(msg, PositionTargetIn):
            self._on_position_target(t_s, msg)
        elif isinstance(msg, VisionPoseIn):
            self._on_vision(t_s, msg)
        elif isinstance(msg, SetGlobalOriginIn):
            if msg.target_system != self._c.system_id:
                self._count("origin_wrong_target")
                return []
            return self._set_origin(t_s, msg.origin)  # no ACK exists for the message
        elif isinstance(msg, ParamRequestListIn):
            if self._addressed(msg.target_system, msg.target_component):
                return list(self._params.all_messages())
            self._count("param_wrong_target")
        elif isinstance(msg, ParamRequestReadIn):
            return self._on_param_read(msg)
        elif isinstance(msg, ParamSetIn):
            return self._on_param_set(t_s, msg)
        elif isinstance(msg, TimesyncIn):
            if msg.tc1_ns == 0:
                return [TimesyncOut(tc1_ns=self._now_ns(t_s), ts1_ns=msg.ts1_ns)]
        elif isinstance(msg, PingIn):
            if msg.target_system == 0 and msg.target_component == 0:
                return [PingOut(msg.time_usec, msg.seq, rx.system_id, rx.component_id)]
        elif isinstance(msg, HeartbeatIn):
            self._gcs_heartbeat_t = t_s
        elif isinstance(msg, SetModeIn):
            if msg.target_system == self._c.system_id:
                mode = modes.decode_custom_mode(msg.custom_mode)
                self._set_mode_request(t_s, msg.base_mode, mode.main, mode.sub)
            else:
                self._count("set_mode_wrong_target")
        elif isinstance(msg, UnhandledIn):
            self._count(f"unhandled:{msg.name}")
        return []

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _event(self, t_s: float, text: str, severity: Severity | None = None) -> None:
        self.events.append((t_s, text))
        if severity is not None:
            self._outbox.append(StatusTextOut(severity, text))
            # PX4 sends each report as an event too; CURRENT_EVENT_SEQUENCE carries the newest.
            self._event_sequence = (self._event_sequence + 1) & 0xFFFF

    def _addressed(self, target_system: int, target_component: int) -> bool:
        return target_system == self._c.system_id and target_component in (
            0,
            self._c.component_id,
        )

    def _set_origin(self, t_s: float, origin: GlobalOrigin) -> list[Outbound]:
        """Store the origin and answer GPS_GLOBAL_ORIGIN; nothing (counted) if EKF2 would
        refuse it."""
        if not origin.in_range():
            self._count("origin_out_of_range")
            return []
        self._origin = origin
        o = origin
        self._event(t_s, f"global origin set: {o.lat_deg:.7f} {o.lon_deg:.7f} {o.alt_m:.2f}")
        return [self._origin_message(t_s)]

    def _local_offset_up(self) -> float:
        return self._c.origin_z_jump_m if self._origin is not None else 0.0

    # -- parameters ---------------------------------------------------------------------------

    def _on_param_read(self, msg: ParamRequestReadIn) -> list[Outbound]:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("param_wrong_target")
            return []
        out = self._params.read(msg)
        if out is None:
            self._count("param_unknown")
            return []
        return [out]

    def _on_param_set(self, t_s: float, msg: ParamSetIn) -> list[Outbound]:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("param_wrong_target")
            return []
        written = self._params.write(msg)
        if written is None:
            self._count("param_unknown")
            return []
        out, type_matched = written
        if not type_matched:
            self._count("param_set_type_mismatch")
        self._event(t_s, f"param {out.param_id} = {out.value}")
        return [out]

    # -- commands -----------------------------------------------------------------------------

    def _on_command(self, t_s: float, rx: Received, cmd: CommandIn) -> list[Outbound]:
        def ack(result: MavResult) -> CommandAckOut:
            return CommandAckOut(cmd.command, result, rx.system_id, rx.component_id)

        broadcast_ok = cmd.command in (
            MavCmd.REQUEST_AUTOPILOT_CAPABILITIES,
            MavCmd.REQUEST_PROTOCOL_VERSION,
        )
        if broadcast_ok:
            target_ok = cmd.target_system in (0, self._c.system_id)
        else:
            target_ok = cmd.target_system in (0, self._c.system_id) and cmd.target_component in (
                0,
                self._c.component_id,
            )
        if not target_ok:
            self._count("command_wrong_target")
            return [ack(MavResult.FAILED)]
        p = cmd.params
        extra: list[Outbound] = []
        c = cmd.command
        if c == MavCmd.COMPONENT_ARM_DISARM:
            result = self._arm_disarm_command(t_s, p[0], p[1])
        elif c == MavCmd.DO_SET_MODE:
            result = self._set_mode_request(
                t_s, _int_param(p[0]), _int_param(p[1]), _int_param(p[2])
            )
        elif c == MavCmd.NAV_LAND:
            result = self._user_mode_change(t_s, modes.AUTO_LAND)
        elif c == MavCmd.NAV_TAKEOFF:
            result = self._user_mode_change(t_s, AUTO_TAKEOFF)
        elif c == MavCmd.NAV_RETURN_TO_LAUNCH:
            result = self._user_mode_change(t_s, AUTO_RTL)
        elif c == MavCmd.DO_FLIGHTTERMINATION:
            result = MavResult.DENIED
            if p[0] > 0.5 and self._armed:
                self._enter_mode(t_s, TERMINATION, user=True)
                self._disarm(t_s, "flight termination")
                result = MavResult.ACCEPTED
        elif c == MavCmd.DO_SET_GLOBAL_ORIGIN:
            # EKF2.cpp answers FAILED when Ekf::setEkfGlobalOrigin refuses the origin.
            origin = GlobalOrigin(p[4], p[5], p[6] if math.isfinite(p[6]) else 0.0)
            extra = self._set_origin(t_s, origin)
            result = MavResult.ACCEPTED if extra else MavResult.FAILED
        elif c == MavCmd.DO_SET_HOME:
            result = self._set_home_command(t_s, p)
        elif c in (MavCmd.REQUEST_AUTOPILOT_CAPABILITIES,):
            extra = [AutopilotVersionOut(self._c.flight_sw_version, self._c.uid)]
            result = MavResult.ACCEPTED
        elif c == MavCmd.REQUEST_MESSAGE:
            name = message_name(_int_param(p[0]))
            out = None if name is None else self._build(name, t_s, requested=True)
            if out is not None:
                extra = [out]
                result = MavResult.ACCEPTED
            elif name is not None and name in self._streams:
                result = MavResult.FAILED
            else:
                result = MavResult.UNSUPPORTED
        elif c == MavCmd.GET_HOME_POSITION:
            home = self._build("HOME_POSITION", t_s, requested=True)
            extra = [] if home is None else [home]
            result = MavResult.ACCEPTED
        elif c == MavCmd.SET_MESSAGE_INTERVAL:
            result = self._set_interval(t_s, _int_param(p[0]), p[1] if math.isfinite(p[1]) else 0.0)
        else:
            result = MavResult.UNSUPPORTED
        self._event(t_s, f"command {c} ({p[0]:g}) -> {result.name}")
        return [ack(result), *extra]

    def _set_home_command(self, t_s: float, p: tuple[float, ...]) -> MavResult:
        if p[0] > 0.5:
            if not self.position_valid(t_s):
                return MavResult.TEMPORARILY_REJECTED
            self._set_home(t_s)
            return MavResult.ACCEPTED
        # Commander::handle_command denies a position that is not finite; the mock also denies
        # one EKF2 would not take as an origin (HOME_POSITION could not carry it).
        if self._origin is None or not GlobalOrigin(p[4], p[5], p[6]).in_range():
            return MavResult.DENIED
        north = math.radians(p[4] - self._origin.lat_deg) * EARTH_RADIUS_M
        east = (
            math.radians(p[5] - self._origin.lon_deg)
            * EARTH_RADIUS_M
            * math.cos(math.radians(self._origin.lat_deg))
        )
        up = p[6] - self._origin.alt_m
        self._home = Home((east, north, up), yaw_of_quat(self._vehicle.state.q_world_body))
        return MavResult.ACCEPTED

    def _set_home(self, t_s: float) -> None:
        s = self._vehicle.state
        self._home = Home(self.p_local_of_world(s.p_world_m), yaw_of_quat(s.q_world_body))
        self._event(t_s, "home set")

    def _arm_disarm_command(self, t_s: float, p1: float, p2: float) -> MavResult:
        action = _int_param(p1) if math.isfinite(p1) else -1
        forced = _int_param(p2) == FORCE_MAGIC
        if action == 1:
            # PX4 runs the preflight checks for every arming request coming over MAVLink.
            return self._arm(t_s)
        if action == 0:
            if not self._armed:
                return MavResult.ACCEPTED
            # Commander::disarm: a normal disarm needs the land detector's landed or maybe
            # landed; forced (21196) is for emergencies and always goes through.
            if not forced and not (self._land.landed or self._land.maybe_landed):
                self._event(t_s, "Disarming denied: not landed", Severity.CRITICAL)
                return MavResult.TEMPORARILY_REJECTED
            self._disarm(t_s, "command (forced)" if forced else "command")
            return MavResult.ACCEPTED
        self._count("arm_disarm_bad_param")
        return MavResult.UNSUPPORTED

    def _arming_refusal(self, t_s: float) -> str | None:
        """Why arming is refused now (PX4's preflight and mode checks), or None."""
        if self._c.require_vision and not self.ev_fused(t_s):
            # modeCheck.cpp: position modes need a valid local position estimate.
            return "Preflight Fail: No valid local position estimate"
        if self._c.require_vision and not self.ev_aligned(t_s):
            # estimatorCheck.cpp: EKF2's pre-flight innovation filter has not settled.
            return "Preflight Fail: horizontal position unstable"
        if self._c.require_global_origin and self._origin is None:
            # With vision only there is no global position until an origin is set.
            return "Preflight Fail: No valid global position estimate"
        if not self._mode_can_run(t_s, self._mode):
            # modeCheck.cpp, for OFFBOARD: "No offboard signal".
            return "Preflight Fail: No offboard signal"
        return None

    def _arm(self, t_s: float) -> MavResult:
        if self._armed:
            return MavResult.ACCEPTED
        refusal = self._arming_refusal(t_s)
        if refusal is not None:
            self._event(t_s, refusal, Severity.CRITICAL)
            # Commander::arm's own refusal after the checks' reason.
            self._event(
                t_s, "Arming denied: Resolve system health failures first", Severity.CRITICAL
            )
            return MavResult.TEMPORARILY_REJECTED
        self._armed = True
        self._armed_t = t_s
        self._have_taken_off = False
        self._failsafe = None
        self._failsafe_action_t = None
        self._set_home(t_s)
        self._enter_mode(t_s, self._mode, user=False)
        self._event(t_s, "Armed by external command", Severity.INFO)
        return MavResult.ACCEPTED

    def _disarm(self, t_s: float, reason: str) -> None:
        self._armed = False
        self._have_taken_off = False
        self._failsafe = None
        self._failsafe_action_t = None
        self._event(t_s, f"Disarmed by {reason}", Severity.INFO)
        if self._mode != self._user_mode:
            self._enter_mode(t_s, self._user_mode, user=False)

    def _mode_can_run(self, t_s: float, mode: Px4Mode) -> bool:
        if mode == modes.OFFBOARD:
            return self.offboard_available(t_s)
        if mode in _NO_POSITION_MODES:
            return True
        return self.position_valid(t_s)

    def _set_mode_request(self, t_s: float, base_mode: int, main: int, sub: int) -> MavResult:
        """MAV_CMD_DO_SET_MODE / SET_MODE as PX4's commander decodes them."""
        if not base_mode & modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            # PX4 maps bare base modes to nav states; the mock only speaks custom modes.
            return MavResult.UNSUPPORTED
        try:
            main_mode = Px4MainMode(main)
        except ValueError:
            # PX4 leaves an unknown main mode alone and still answers ACCEPTED.
            return MavResult.ACCEPTED
        if main_mode is Px4MainMode.AUTO:
            if sub == 0:
                sub = Px4AutoSubMode.MISSION
            if sub not in (
                Px4AutoSubMode.TAKEOFF,
                Px4AutoSubMode.LOITER,
                Px4AutoSubMode.RTL,
                Px4AutoSubMode.LAND,
            ):
                # Missions, follow-target, precision land... are not modelled.
                self._event(t_s, f"Unsupported auto mode {sub}", Severity.ERROR)
                return MavResult.TEMPORARILY_REJECTED
            mode = Px4Mode(main_mode, sub)
        elif main_mode is Px4MainMode.POSCTL:
            mode = modes.POSCTL
        elif main_mode in (
            Px4MainMode.MANUAL,
            Px4MainMode.ALTCTL,
            Px4MainMode.ACRO,
            Px4MainMode.STABILIZED,
            Px4MainMode.OFFBOARD,
        ):
            mode = Px4Mode(main_mode)
        else:
            return MavResult.ACCEPTED
        return self._user_mode_change(t_s, mode)

    def _user_mode_change(self, t_s: float, mode: Px4Mode) -> MavResult:
        """PX4's UserModeIntention::change: free while disarmed, can_run while armed, LAND
        always."""
        if self._mode == TERMINATION and self._armed:
            return MavResult.TEMPORARILY_REJECTED
        forced = mode == modes.AUTO_LAND
        if self._armed and not forced and not self._mode_can_run(t_s, mode):
            self._event(t_s, f"Mode switch to {mode.name} rejected", Severity.CRITICAL)
            return MavResult.TEMPORARILY_REJECTED
        self._failsafe = None
        self._failsafe_action_t = None
        self._enter_mode(t_s, mode, user=True)
        return MavResult.ACCEPTED

    def _enter_mode(self, t_s: float, mode: Px4Mode, *, user: bool) -> None:
        if user and mode not in _NOT_USER_INTENTIONS:
            self._user_mode = mode
        s = self._nav_state(t_s)
        if mode != self._mode:
            self._event(t_s, f"mode {self._mode.name} -> {mode.name}")
            self._pos_ctl.reset()
        self._mode = mode
        self._hold_p_world = s.p_world_m
        self._hold_yaw = yaw_of_quat(s.q_world_body)
        self._yaw_sp = self._hold_yaw
        self._rtl_landing = False

    # -- stepping -----------------------------------------------------------------------------

    def step(self, t_s: float) -> None:
        """Run PX4's logic at ``t_s`` (estimator, health checks, land detector, failsafes,
        battery), then fly the vehicle to ``t_s`` with the resulting command."""
        dt = max(0.0, t_s - self._t_last_step)
        self._t_last_step = t_s
        v = self._vehicle.state.v_world_mps
        if dt > 0.0:
            a_true = tuple((v[i] - self._v_prev[i]) / dt for i in range(3))
            self._ekf.predict(t_s, (a_true[0], a_true[1], a_true[2]))
        self._v_prev = v
        if t_s >= self._next_check_t:
            self._next_check_t = t_s + self._c.health_check_period_s
            self._health_check(t_s)
        self._land_detector(t_s)
        self._auto_disarm(t_s)
        self._failsafes(t_s)
        self._command = self._flight_command(t_s, dt)
        self._battery(dt)
        self._vehicle.advance_to(t_s, self._command)

    def _health_check(self, t_s: float) -> None:
        """Commander's 10 Hz health and arming checks: the offboard signal as offboardCheck.cpp
        decides it, and the readiness message once."""
        self._offboard_ok = self.offboard_signal_ok(t_s)
        if not self._said_ready:
            self._said_ready = True
            self._event(t_s, "Ready for takeoff", Severity.INFO)

    def _failsafes(self, t_s: float) -> None:
        if not self._armed:
            return
        if self._failsafe is not None:
            if self._failsafe_action_t is not None and t_s >= self._failsafe_action_t:
                self._failsafe_action_t = None
                self._failsafe_action(t_s)
            return
        if self._mode == modes.OFFBOARD and not self.offboard_signal_ok(t_s):
            self._start_failsafe(t_s, "offboard_loss", "Failsafe: no offboard")
        elif (
            self._mode not in _NO_POSITION_MODES
            and not self._landed
            and not self.position_valid(t_s)
        ):
            # Position lost in a position mode: PX4 lands (descends) straight away.
            self._failsafe = "position_loss"
            self._event(t_s, "Failsafe: position lost, landing", Severity.CRITICAL)
            self._enter_mode(t_s, modes.AUTO_LAND, user=False)

    def _start_failsafe(self, t_s: float, reason: str, text: str) -> None:
        self._failsafe = reason
        self._event(t_s, text, Severity.CRITICAL)
        delay = float(self.param("COM_FAIL_ACT_T"))
        if delay > 0.0 and self.position_valid(t_s):
            # PX4 holds during COM_FAIL_ACT_T so the pilot can take over, then acts.
            self._enter_mode(t_s, modes.AUTO_LOITER, user=False)
            self._failsafe_action_t = t_s + delay
        else:
            self._failsafe_action(t_s)

    def _failsafe_action(self, t_s: float) -> None:
        action = int(self.param("COM_OBL_RC_ACT"))
        if action in (6, 7):
            self._enter_mode(t_s, TERMINATION, user=False)
            self._disarm(t_s, "failsafe")
        elif action == 3:
            self._enter_mode(t_s, AUTO_RTL, user=False)
        elif action in (0, 1, 2, 5) and self.position_valid(t_s):
            self._enter_mode(t_s, modes.AUTO_LOITER, user=False)
        else:
            self._enter_mode(t_s, modes.AUTO_LAND, user=False)
