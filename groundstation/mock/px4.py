"""PX4 as the mock vehicle plays it: commander, EKF2's vision gate, offboard, land, parameters.

A state machine with time as an argument (``handle(t, rx)``, ``step(t)``, ``telemetry(t)``), so
it runs the same on the wall clock (``mock/service.py``) and on a fake clock in tests. It speaks
only the plain dataclasses of :mod:`groundstation.edges.mavlink.px4_vehicle_side` (our frames);
the UDP link and pymavlink stay there. Its airframe is a :class:`SimulatedVehicle` (the fast
sim's model and attitude loop): OFFBOARD attitude setpoints go straight to the vehicle's attitude
loop; everything else (OFFBOARD position setpoints, hold, take-off, land) goes through
:class:`Px4PositionControl`, a PX4-like cascade on the true state (the ``px4`` baseline).

What is modelled after PX4 (v1.14/v1.15 commander and mavlink receiver):

* COMMAND_ACK results: arming and mode switches refused -> TEMPORARILY_REJECTED, a wrongly
  addressed command -> FAILED, unknown commands -> UNSUPPORTED, termination while disarmed ->
  DENIED; forced disarm with param2 = 21196; forced *arming* over MAVLink still runs the checks.
* Arming needs a global origin (SET_GPS_GLOBAL_ORIGIN or MAV_CMD_DO_SET_GLOBAL_ORIGIN) and
  external vision fused without a gap for ``ev_alignment_s``; vision is ODOMETRY with
  estimator_type VISION/VIO/UNKNOWN (MOCAP-typed odometry goes to a topic EKF2 ignores) or
  VISION_POSITION_ESTIMATE; fusion stops ``ev_timeout_s`` after the last sample; a sample far
  from the truth (``ev_gate_m``) is rejected, as EKF2's innovation gate would.
* Mode switches: always accepted while disarmed (even OFFBOARD without setpoints); while armed,
  OFFBOARD needs setpoints streaming for more than ``offboard_engage_s``; AUTO.LAND is always
  accepted. SET_ATTITUDE_TARGET without thrust, or addressed to another system, is ignored.
* Offboard loss: ``COM_OF_LOSS_T`` without setpoints -> hold for ``COM_FAIL_ACT_T`` -> the
  ``COM_OBL_RC_ACT`` action (lab default 4 = land).
* Land detector: ground contact for ``land_detector_delay_s`` -> landed; disarm
  ``COM_DISARM_LAND`` s later (or after ``COM_DISARM_PRFLT`` s without taking off).
* Parameters with PX4's byte-wise integer encoding; TIMESYNC answered and sent.

Simplifications (stated): no RC, so manual modes (MANUAL, STABILIZED, ACRO, ALTCTL, POSCTL) fly
as POSCTL with centred sticks (hold); RTL flies home at its current height, then lands; the
local position estimate is the true state while vision is fused; body-rate-only attitude
setpoints hold the last attitude setpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from groundstation.core.params import GRAVITY_MPS2
from groundstation.core.rotations import Quat, Vec3, matrix_to_quat, wrap_pi, yaw_of_quat
from groundstation.core.vehicle import (
    IDLE_COMMAND,
    RigidBodyState,
    SimulatedVehicle,
    VehicleCommand,
)
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.px4_modes import Px4AutoSubMode, Px4MainMode, Px4Mode
from groundstation.edges.mavlink.vehicle_messages import (
    AltitudeOut,
    AttitudeOut,
    AttitudeQuaternionOut,
    AttitudeTargetIn,
    AutopilotVersionOut,
    BatteryStatusOut,
    CommandAckOut,
    CommandIn,
    EstimatorStatusOut,
    ExtendedSysStateOut,
    GlobalPositionOut,
    GpsGlobalOriginOut,
    HeartbeatIn,
    HeartbeatOut,
    HomePositionOut,
    LocalPositionOut,
    Outbound,
    ParamRequestListIn,
    ParamRequestReadIn,
    ParamSetIn,
    ParamValueOut,
    PingIn,
    PingOut,
    PositionTargetIn,
    Received,
    SetGlobalOriginIn,
    SetModeIn,
    StatusTextOut,
    SysStatusOut,
    TimesyncIn,
    TimesyncOut,
    UnhandledIn,
    VisionPoseIn,
)
from groundstation.edges.mavlink.wire import (
    ARM_DISARM_FORCE_MAGIC,
    EstimatorType,
    GlobalOrigin,
    LandedState,
    MavCmd,
    MavResult,
    ParamType,
    Severity,
    SystemStatus,
    message_name,
    unpack_param_value,
)

EARTH_RADIUS_M = 6_371_000.0
"""Mean Earth radius for the flat-earth local <-> global conversion, m."""

FORCE_MAGIC = ARM_DISARM_FORCE_MAGIC
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming."""

AUTO_TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
AUTO_RTL = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL)
TERMINATION = Px4Mode(Px4MainMode.TERMINATION)

_NO_POSITION_MODES = frozenset({modes.AUTO_LAND, TERMINATION, modes.OFFBOARD})
"""Modes that can run without a local position (OFFBOARD depends on the setpoint type)."""
_NOT_USER_INTENTIONS = frozenset({modes.AUTO_LAND, AUTO_RTL, TERMINATION})
"""Modes PX4 does not return to after a disarm (they prevent arming)."""

SetpointKind = Literal["attitude", "position"]


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BatteryConfig:
    """A slowly draining LiPo."""

    cells: int = 3
    """Cells in series."""
    capacity_mah: float = 1500.0
    """Capacity, mAh."""
    idle_current_a: float = 0.4
    """Current drawn disarmed (avionics), A."""
    hover_current_a: float = 5.0
    """Extra current at hover thrust, A (scales with (thrust / hover)^1.5)."""
    internal_resistance_ohm: float = 0.05
    """Pack resistance (voltage sag under load), ohm."""
    initial_remaining: float = 1.0
    """State of charge at boot, 0..1."""


@dataclass(frozen=True)
class ParamDef:
    """One PX4 parameter the mock holds."""

    name: str
    """PX4 name (<= 16 characters)."""
    default: float | int
    """Default value (int for INT32)."""
    param_type: ParamType
    """INT32 or REAL32."""


DEFAULT_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", 1.0, ParamType.REAL32),
    ParamDef("COM_OBL_RC_ACT", 4, ParamType.INT32),
    ParamDef("COM_FAIL_ACT_T", 0.0, ParamType.REAL32),
    ParamDef("COM_DISARM_LAND", 2.0, ParamType.REAL32),
    ParamDef("COM_DISARM_PRFLT", 10.0, ParamType.REAL32),
    ParamDef("COM_RC_IN_MODE", 4, ParamType.INT32),
    ParamDef("NAV_DLL_ACT", 0, ParamType.INT32),
    ParamDef("EKF2_EV_CTRL", 15, ParamType.INT32),
    ParamDef("EKF2_HGT_REF", 3, ParamType.INT32),
    ParamDef("EKF2_EV_DELAY", 0.0, ParamType.REAL32),
    ParamDef("EKF2_GPS_CTRL", 0, ParamType.INT32),
    ParamDef("MPC_THR_HOVER", 0.5, ParamType.REAL32),
    ParamDef("MPC_THR_MIN", 0.08, ParamType.REAL32),
    ParamDef("MPC_THR_MAX", 1.0, ParamType.REAL32),
    ParamDef("MPC_XY_P", 0.95, ParamType.REAL32),
    ParamDef("MPC_Z_P", 1.0, ParamType.REAL32),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, ParamType.REAL32),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_P_ACC", 4.0, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_I_ACC", 2.0, ParamType.REAL32),
    ParamDef("MPC_XY_VEL_MAX", 3.0, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_MAX_UP", 1.5, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.0, ParamType.REAL32),
    ParamDef("MPC_TILTMAX_AIR", 35.0, ParamType.REAL32),
    ParamDef("MPC_LAND_SPEED", 0.7, ParamType.REAL32),
    ParamDef("MPC_TKO_SPEED", 1.0, ParamType.REAL32),
    ParamDef("MIS_TAKEOFF_ALT", 1.0, ParamType.REAL32),
    ParamDef("RTL_RETURN_ALT", 1.5, ParamType.REAL32),
    ParamDef("MAV_SYS_ID", 1, ParamType.INT32),
    ParamDef("MAV_TYPE", 2, ParamType.INT32),
    ParamDef("SYS_AUTOSTART", 4001, ParamType.INT32),
)
"""The parameters the mock serves: the offboard/EKF2 ones a ground station checks, the
position-controller gains its ``px4`` baseline reads, and a few a GCS asks for at connect.
Values are a mocap lab's configuration (vision height, land on offboard loss, no RC)."""

DEFAULT_STREAM_RATES_HZ: tuple[tuple[str, float], ...] = (
    ("HEARTBEAT", 1.0),
    ("ATTITUDE_QUATERNION", 50.0),
    ("ATTITUDE", 25.0),
    ("LOCAL_POSITION_NED", 30.0),
    ("GLOBAL_POSITION_INT", 10.0),
    ("ALTITUDE", 10.0),
    ("EXTENDED_SYS_STATE", 5.0),
    ("SYS_STATUS", 2.0),
    ("BATTERY_STATUS", 1.0),
    ("ESTIMATOR_STATUS", 2.0),
    ("HOME_POSITION", 0.5),
    ("GPS_GLOBAL_ORIGIN", 1.0),
    ("TIMESYNC", 1.0),
)
"""Telemetry rates, close to PX4's onboard-mode link (SET_MESSAGE_INTERVAL changes them)."""


@dataclass(frozen=True)
class MockPx4Config:
    """Behaviour constants of the mock PX4 (PX4 parameters live in the parameter table)."""

    system_id: int = 1
    """MAVLink system id."""
    component_id: int = 1
    """MAVLink component id (autopilot)."""
    ev_alignment_s: float = 2.0
    """Vision must have been fused without a gap this long before arming is allowed, s."""
    ev_timeout_s: float = 0.4
    """Vision fusion stops this long after the last accepted sample, s (EKF2)."""
    ev_gate_m: float = 0.5
    """A vision sample this far from the true position is rejected, m (<= 0: no gate)."""
    offboard_engage_s: float = 1.0
    """Setpoints must have streamed this long before OFFBOARD can be entered armed, s."""
    offboard_gap_s: float = 0.5
    """A gap longer than this between setpoints restarts the stream count, s (PX4: >= 2 Hz)."""
    land_detector_delay_s: float = 1.0
    """Ground contact this long -> landed, s."""
    origin_z_jump_m: float = 0.0
    """PX4's local z (up) shifts by this when the global origin is set, m (real PX4 may jump)."""
    require_global_origin: bool = True
    """Refuse arming without a global origin (PX4 with vision as the only position source)."""
    require_vision: bool = True
    """Refuse arming until vision has been fused for ``ev_alignment_s``."""
    flight_sw_version: tuple[int, int, int] = (1, 15, 0)
    """PX4 version reported in AUTOPILOT_VERSION."""
    uid: int = 0x4D4F434B50583401
    """Hardware uid reported in AUTOPILOT_VERSION."""
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    """Battery model."""
    param_overrides: tuple[tuple[str, float | int], ...] = ()
    """(name, value) pairs replacing :data:`DEFAULT_PARAMS` values at boot."""
    stream_rates_hz: tuple[tuple[str, float], ...] = DEFAULT_STREAM_RATES_HZ
    """(message name, Hz) of the telemetry streams (0 = off)."""

    def __post_init__(self) -> None:
        for name in (
            "ev_alignment_s",
            "ev_timeout_s",
            "offboard_engage_s",
            "offboard_gap_s",
            "land_detector_delay_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"mock px4: {name} = {v}: must be finite and >= 0")
        known = {p.name for p in DEFAULT_PARAMS}
        for name, _ in self.param_overrides:
            if name not in known:
                raise ValueError(f"mock px4: param_overrides {name!r}: unknown parameter")


# --------------------------------------------------------------------------------------------
# The PX4-like position controller (the `px4` baseline)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PositionGains:
    """PX4 multicopter position-control gains and limits (from the MPC_* parameters)."""

    xy_p: float
    """MPC_XY_P, 1/s."""
    z_p: float
    """MPC_Z_P, 1/s."""
    xy_vel_p: float
    """MPC_XY_VEL_P_ACC, 1/s."""
    xy_vel_i: float
    """MPC_XY_VEL_I_ACC, 1/s^2."""
    z_vel_p: float
    """MPC_Z_VEL_P_ACC, 1/s."""
    z_vel_i: float
    """MPC_Z_VEL_I_ACC, 1/s^2."""
    xy_vel_max_mps: float
    """MPC_XY_VEL_MAX, m/s."""
    z_vel_max_up_mps: float
    """MPC_Z_VEL_MAX_UP, m/s."""
    z_vel_max_dn_mps: float
    """MPC_Z_VEL_MAX_DN, m/s."""
    tilt_max_rad: float
    """MPC_TILTMAX_AIR, rad."""
    thr_hover: float
    """MPC_THR_HOVER, normalized."""
    thr_min: float
    """MPC_THR_MIN, normalized."""
    thr_max: float
    """MPC_THR_MAX, normalized."""


def body_z_to_attitude(z_b: Vec3, yaw_rad: float) -> Quat:
    """Attitude whose body z is ``z_b`` (unit, world ENU) and whose heading is ``yaw_rad``.

    PX4's bodyzToAttitude in ENU/FLU: x_b = y_c x z_b with y_c the heading's left axis.
    """
    z = np.asarray(z_b, dtype=float)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = np.cross(y_c, z)
    n = float(np.linalg.norm(x))
    x = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0]) if n < 1e-06 else x / n
    y = np.cross(z, x)
    q = matrix_to_quat(np.column_stack([x, y, z]))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


class Px4PositionControl:
    """PX4's cascade: P on position -> velocity setpoint -> PI on velocity -> acceleration ->
    tilt-limited thrust vector -> (attitude, normalized thrust), per axis as PX4 does.

    Setpoint components may be NaN: a NaN position axis is velocity-controlled (or, if the
    velocity is NaN too, acceleration-only), as in PX4's PositionControl.
    """

    def __init__(self) -> None:
        self._integral = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        """Zero the velocity integrators."""
        self._integral = [0.0, 0.0, 0.0]

    def update(
        self,
        dt_s: float,
        state: RigidBodyState,
        p_sp_world_m: Vec3,
        v_ff_world_mps: Vec3,
        a_ff_world_mps2: Vec3,
        yaw_sp_rad: float,
        gains: PositionGains,
    ) -> VehicleCommand:
        """One step: the attitude setpoint and normalized thrust for the vehicle."""
        g = gains
        pos_p = (g.xy_p, g.xy_p, g.z_p)
        vel_p = (g.xy_vel_p, g.xy_vel_p, g.z_vel_p)
        vel_i = (g.xy_vel_i, g.xy_vel_i, g.z_vel_i)
        vel_sp = [math.nan, math.nan, math.nan]
        for i in range(3):
            if math.isfinite(p_sp_world_m[i]):
                ff = v_ff_world_mps[i] if math.isfinite(v_ff_world_mps[i]) else 0.0
                vel_sp[i] = pos_p[i] * (p_sp_world_m[i] - state.p_world_m[i]) + ff
            elif math.isfinite(v_ff_world_mps[i]):
                vel_sp[i] = v_ff_world_mps[i]
        if math.isfinite(vel_sp[0]) and math.isfinite(vel_sp[1]):
            h = math.hypot(vel_sp[0], vel_sp[1])
            if h > g.xy_vel_max_mps:
                vel_sp[0] *= g.xy_vel_max_mps / h
                vel_sp[1] *= g.xy_vel_max_mps / h
        if math.isfinite(vel_sp[2]):
            vel_sp[2] = min(g.z_vel_max_up_mps, max(-g.z_vel_max_dn_mps, vel_sp[2]))
        acc = [0.0, 0.0, 0.0]
        err = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = a_ff_world_mps2[i] if math.isfinite(a_ff_world_mps2[i]) else 0.0
            if math.isfinite(vel_sp[i]):
                err[i] = vel_sp[i] - state.v_world_mps[i]
                acc[i] = vel_p[i] * err[i] + vel_i[i] * self._integral[i] + ff
            else:
                acc[i] = ff
        ax, ay, az = acc[0], acc[1], acc[2] + GRAVITY_MPS2
        az = max(az, 0.1 * GRAVITY_MPS2)
        h = math.hypot(ax, ay)
        h_max = az * math.tan(g.tilt_max_rad)
        tilt_limited = h > h_max
        if tilt_limited:
            ax *= h_max / h
            ay *= h_max / h
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        thrust_raw = g.thr_hover * norm / GRAVITY_MPS2
        thrust = min(g.thr_max, max(g.thr_min, thrust_raw))
        # Conditional integration (PX4's anti-windup): no integrating into a saturation.
        for i in range(3):
            if not math.isfinite(vel_sp[i]):
                continue
            if i < 2 and tilt_limited and err[i] * acc[i] > 0.0:
                continue
            if i == 2 and (
                (thrust_raw > g.thr_max and err[i] > 0.0)
                or (thrust_raw < g.thr_min and err[i] < 0.0)
            ):
                continue
            self._integral[i] += err[i] * dt_s
            lim = GRAVITY_MPS2 / max(vel_i[i], 1e-6)
            self._integral[i] = min(lim, max(-lim, self._integral[i]))
        q = body_z_to_attitude((ax / norm, ay / norm, az / norm), yaw_sp_rad)
        return VehicleCommand(q_world_body_sp=q, thrust_normalized=thrust)


# --------------------------------------------------------------------------------------------
# The mock PX4
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Home:
    """Home position (set on arming)."""

    p_local_m: Vec3
    """Home in PX4's local frame, ENU axes, m."""
    yaw_rad: float
    """Heading at home, rad (ENU)."""


@dataclass
class _Param:
    name: str
    value: float | int
    param_type: ParamType


@dataclass
class _Stream:
    name: str
    default_hz: float
    hz: float
    next_t: float = 0.0


def _int_param(value: float) -> int:
    """A command parameter as an integer; NaN (MAVSDK's "unused") counts as 0."""
    return round(value) if math.isfinite(value) else 0


class MockPx4:
    """The PX4 look-alike: feed it with :meth:`handle`, run it with :meth:`step`, read
    :meth:`telemetry`. All times are seconds on one clock (the vehicle's)."""

    def __init__(self, config: MockPx4Config, vehicle: SimulatedVehicle) -> None:
        self._c = config
        self._vehicle = vehicle
        self._t_boot = vehicle.t_s
        self._t_last_step = vehicle.t_s
        self._params: dict[str, _Param] = {}
        for p in DEFAULT_PARAMS:
            self._params[p.name] = _Param(p.name, p.default, p.param_type)
        self._params["MPC_THR_HOVER"].value = vehicle.params.hover_throttle
        self._params["MAV_SYS_ID"].value = config.system_id
        for name, value in config.param_overrides:
            entry = self._params[name]
            entry.value = int(value) if entry.param_type is ParamType.INT32 else float(value)
        self._param_names = [p.name for p in DEFAULT_PARAMS]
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
        # Land detector
        self._landed = vehicle.on_ground
        self._ground_since: float | None = vehicle.t_s if vehicle.on_ground else None
        self._landed_since = vehicle.t_s
        # Estimator
        self._origin: GlobalOrigin | None = None
        self._home: Home | None = None
        self._ev_last_t: float | None = None
        self._ev_run_start_t = 0.0
        self._ev_error_m = 0.0
        # Offboard
        self._sp_last_t: float | None = None
        self._sp_run_start_t = 0.0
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
        return self._params[name].value

    def set_param(self, name: str, value: float | int) -> None:
        """Set a parameter locally (as if from the PX4 shell); KeyError if unknown."""
        entry = self._params[name]
        entry.value = int(value) if entry.param_type is ParamType.INT32 else float(value)

    def set_battery_remaining(self, fraction: float | None) -> None:
        """Force the reported state of charge (fault injection); None returns to the model."""
        self._remaining_override = fraction

    def ev_fused(self, t_s: float) -> bool:
        """External vision is being fused at ``t_s``."""
        return self._ev_last_t is not None and t_s - self._ev_last_t <= self._c.ev_timeout_s

    def ev_aligned(self, t_s: float) -> bool:
        """Vision fused without a gap for at least ``ev_alignment_s``."""
        return self.ev_fused(t_s) and t_s - self._ev_run_start_t >= self._c.ev_alignment_s

    def position_valid(self, t_s: float) -> bool:
        """The local position estimate is valid: vision fused, or vision not required (a test
        configuration in which the estimator is taken to know the true state)."""
        return self.ev_fused(t_s) or not self._c.require_vision

    def offboard_signal_ok(self, t_s: float) -> bool:
        """Setpoints recent enough (COM_OF_LOSS_T), and of a kind PX4 can fly now."""
        if self._sp_last_t is None or t_s - self._sp_last_t > float(self.param("COM_OF_LOSS_T")):
            return False
        return self._sp_kind != "position" or self.position_valid(t_s)

    def offboard_available(self, t_s: float) -> bool:
        """Signal OK and streaming for longer than ``offboard_engage_s``."""
        return (
            self.offboard_signal_ok(t_s) and t_s - self._sp_run_start_t >= self._c.offboard_engage_s
        )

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
            return self._set_origin(t_s, msg.origin)
        elif isinstance(msg, ParamRequestListIn):
            if self._addressed(msg.target_system, msg.target_component):
                return [self._param_value(name) for name in self._param_names]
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

    def _addressed(self, target_system: int, target_component: int) -> bool:
        return target_system == self._c.system_id and target_component in (
            0,
            self._c.component_id,
        )

    def _on_attitude_target(self, t_s: float, msg: AttitudeTargetIn) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("setpoint_wrong_target")
            return
        if msg.thrust is None:
            # Recent PX4 ignores attitude setpoints that carry no thrust.
            self._count("attitude_without_thrust")
            return
        if msg.q_world_body is None and msg.w_body_radps is None:
            self._count("attitude_setpoint_invalid")
            return
        if msg.q_world_body is not None:
            self._att_sp_q = msg.q_world_body
        elif self._att_sp_q is None:
            self._att_sp_q = self._vehicle.state.q_world_body
        self._att_sp_thrust = min(1.0, max(0.0, msg.thrust))
        self._setpoint_seen(t_s, "attitude")

    def _on_position_target(self, t_s: float, msg: PositionTargetIn) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("setpoint_wrong_target")
            return
        if not msg.frame_supported:
            self._count("position_setpoint_frame_unsupported")
            return
        values = (*msg.p_local_m, *msg.v_world_mps, *msg.a_world_mps2)
        if all(math.isnan(v) for v in values) and math.isnan(msg.yaw_rate_radps):
            self._count("position_setpoint_empty")
            return
        if self._sp_kind != "position":
            self._pos_ctl.reset()
        self._pos_sp = msg
        self._setpoint_seen(t_s, "position")

    def _setpoint_seen(self, t_s: float, kind: SetpointKind) -> None:
        if self._sp_last_t is None or t_s - self._sp_last_t > self._c.offboard_gap_s:
            self._sp_run_start_t = t_s
        self._sp_last_t = t_s
        self._sp_kind = kind

    def _on_vision(self, t_s: float, msg: VisionPoseIn) -> None:
        if msg.estimator_type not in (
            EstimatorType.VISION,
            EstimatorType.VIO,
            EstimatorType.UNKNOWN,
        ):
            # PX4 routes MOCAP-typed odometry to vehicle_mocap_odometry, which EKF2 ignores.
            self._count(f"vision_ignored_estimator_type:{msg.estimator_type}")
            return
        if not msg.frame_supported:
            self._count("vision_ignored_frame")
            return
        if not all(math.isfinite(c) for c in msg.p_vision_m):
            self._count("vision_not_finite")
            return
        if int(self.param("EKF2_EV_CTRL")) & 0b11 == 0:
            self._count("vision_position_fusion_disabled")
            return
        # The vision frame is the lab's world frame (in NED on the wire), not PX4's local frame,
        # which may have jumped in z when the origin was set; EKF2 absorbs that offset.
        err = math.dist(self._vehicle.state.p_world_m, msg.p_vision_m)
        if self._c.ev_gate_m > 0.0 and err > self._c.ev_gate_m:
            self._count("vision_rejected_gate")
            return
        if self._ev_last_t is None or t_s - self._ev_last_t > self._c.ev_timeout_s:
            self._ev_run_start_t = t_s
            self._event(t_s, "EV fusion started")
        self._ev_last_t = t_s
        self._ev_error_m = err

    def _set_origin(self, t_s: float, origin: GlobalOrigin) -> list[Outbound]:
        self._origin = origin
        o = origin
        self._event(t_s, f"global origin set: {o.lat_deg:.7f} {o.lon_deg:.7f} {o.alt_m:.2f}")
        return [self._origin_message(t_s)]

    def _origin_message(self, t_s: float) -> GpsGlobalOriginOut:
        assert self._origin is not None
        return GpsGlobalOriginOut(t_s - self._t_boot, self._origin)

    def _local_offset_up(self) -> float:
        return self._c.origin_z_jump_m if self._origin is not None else 0.0

    # -- parameters ---------------------------------------------------------------------------

    def _param_value(self, name: str) -> ParamValueOut:
        p = self._params[name]
        return ParamValueOut(
            p.name, p.value, p.param_type, len(self._param_names), self._param_names.index(name)
        )

    def _on_param_read(self, msg: ParamRequestReadIn) -> list[Outbound]:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("param_wrong_target")
            return []
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                return [self._param_value(self._param_names[msg.param_index])]
        elif msg.param_id in self._params:
            return [self._param_value(msg.param_id)]
        self._count("param_unknown")
        return []

    def _on_param_set(self, t_s: float, msg: ParamSetIn) -> list[Outbound]:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("param_wrong_target")
            return []
        entry = self._params.get(msg.param_id)
        if entry is None:
            self._count("param_unknown")
            return []
        if msg.param_type != entry.param_type:
            self._count("param_set_type_mismatch")
        # PX4 copies PARAM_SET's 4 bytes into the parameter, whatever type the sender declared.
        entry.value = unpack_param_value(msg.raw, entry.param_type)
        self._event(t_s, f"param {entry.name} = {entry.value}")
        return [self._param_value(entry.name)]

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
            lat, lon, alt = p[4], p[5], p[6]
            if math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180:
                extra = self._set_origin(
                    t_s, GlobalOrigin(lat, lon, alt if math.isfinite(alt) else 0.0)
                )
                result = MavResult.ACCEPTED
            else:
                result = MavResult.DENIED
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

    def _set_interval(self, t_s: float, msg_id: int, interval_us: float) -> MavResult:
        name = message_name(msg_id)
        stream = None if name is None else self._streams.get(name)
        if stream is None:
            return MavResult.FAILED
        if interval_us < 0:
            stream.hz = 0.0
        elif interval_us == 0:
            stream.hz = stream.default_hz
        else:
            stream.hz = 1e6 / interval_us
        stream.next_t = t_s
        return MavResult.ACCEPTED

    def _set_home_command(self, t_s: float, p: tuple[float, ...]) -> MavResult:
        if p[0] > 0.5:
            if not self.position_valid(t_s):
                return MavResult.TEMPORARILY_REJECTED
            self._set_home(t_s)
            return MavResult.ACCEPTED
        if self._origin is None or not (math.isfinite(p[4]) and math.isfinite(p[5])):
            return MavResult.DENIED
        north = math.radians(p[4] - self._origin.lat_deg) * EARTH_RADIUS_M
        east = (
            math.radians(p[5] - self._origin.lon_deg)
            * EARTH_RADIUS_M
            * math.cos(math.radians(self._origin.lat_deg))
        )
        up = p[6] - self._origin.alt_m if math.isfinite(p[6]) else 0.0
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
            if not forced and not (self._landed or self._vehicle.on_ground):
                self._event(t_s, "Disarming denied: not landed", Severity.CRITICAL)
                return MavResult.TEMPORARILY_REJECTED
            self._disarm(t_s, "command (forced)" if forced else "command")
            return MavResult.ACCEPTED
        self._count("arm_disarm_bad_param")
        return MavResult.UNSUPPORTED

    def _arming_refusal(self, t_s: float) -> str | None:
        """Why arming is refused now (PX4's preflight and mode checks), or None."""
        if self._c.require_global_origin and self._origin is None:
            return "Preflight Fail: no global origin"
        if self._c.require_vision and not self.ev_aligned(t_s):
            return "Preflight Fail: vision not fused yet"
        if not self._mode_can_run(t_s, self._mode):
            return f"Arming denied: {self._mode.name} not available"
        return None

    def _arm(self, t_s: float) -> MavResult:
        if self._armed:
            return MavResult.ACCEPTED
        refusal = self._arming_refusal(t_s)
        if refusal is not None:
            self._event(t_s, refusal, Severity.CRITICAL)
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
        s = self._vehicle.state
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
        """Run PX4's logic at ``t_s`` (failsafes, land detector, battery), then fly the vehicle
        to ``t_s`` with the resulting command."""
        dt = max(0.0, t_s - self._t_last_step)
        self._t_last_step = t_s
        self._land_detector(t_s)
        self._auto_disarm(t_s)
        self._failsafes(t_s)
        self._command = self._flight_command(t_s, dt)
        self._battery(dt)
        self._vehicle.advance_to(t_s, self._command)

    def _land_detector(self, t_s: float) -> None:
        if self._vehicle.on_ground:
            if self._ground_since is None:
                self._ground_since = t_s
            if not self._landed and t_s - self._ground_since >= self._c.land_detector_delay_s:
                self._landed = True
                self._landed_since = t_s
                self._event(t_s, "landed")
        else:
            self._ground_since = None
            if self._landed:
                self._landed = False
                self._event(t_s, "takeoff detected")
            if self._armed:
                self._have_taken_off = True

    def _auto_disarm(self, t_s: float) -> None:
        if not self._armed or not self._landed:
            return
        if self._have_taken_off:
            delay = float(self.param("COM_DISARM_LAND"))
            if delay > 0.0 and t_s - self._landed_since >= delay:
                self._disarm(t_s, "landing")
        else:
            delay = float(self.param("COM_DISARM_PRFLT"))
            if delay > 0.0 and t_s - self._armed_t >= delay:
                self._disarm(t_s, "auto preflight disarming")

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

    def _gains(self) -> PositionGains:
        def f(name: str) -> float:
            return float(self.param(name))

        return PositionGains(
            xy_p=f("MPC_XY_P"),
            z_p=f("MPC_Z_P"),
            xy_vel_p=f("MPC_XY_VEL_P_ACC"),
            xy_vel_i=f("MPC_XY_VEL_I_ACC"),
            z_vel_p=f("MPC_Z_VEL_P_ACC"),
            z_vel_i=f("MPC_Z_VEL_I_ACC"),
            xy_vel_max_mps=f("MPC_XY_VEL_MAX"),
            z_vel_max_up_mps=f("MPC_Z_VEL_MAX_UP"),
            z_vel_max_dn_mps=f("MPC_Z_VEL_MAX_DN"),
            tilt_max_rad=math.radians(f("MPC_TILTMAX_AIR")),
            thr_hover=f("MPC_THR_HOVER"),
            thr_min=f("MPC_THR_MIN"),
            thr_max=f("MPC_THR_MAX"),
        )

    def _flight_command(self, t_s: float, dt: float) -> VehicleCommand:
        if not self._armed:
            return IDLE_COMMAND
        s = self._vehicle.state
        mode = self._mode
        nan3: Vec3 = (math.nan, math.nan, math.nan)
        if mode == modes.OFFBOARD:
            if self._sp_kind == "attitude" and self._att_sp_q is not None:
                return VehicleCommand(self._att_sp_q, self._att_sp_thrust)
            if self._sp_kind == "position" and self._pos_sp is not None:
                return self._fly_position_setpoint(dt, s, self._pos_sp)
            return IDLE_COMMAND
        if mode == modes.AUTO_LAND or (mode == AUTO_RTL and self._rtl_landing):
            return self._fly_land(dt, s)
        if mode == AUTO_RTL:
            assert self._home is not None
            home = self.p_world_of_local(self._home.p_local_m)
            target: Vec3 = (home[0], home[1], self._hold_p_world[2])
            if math.hypot(s.p_world_m[0] - home[0], s.p_world_m[1] - home[1]) < 0.3:
                self._rtl_landing = True
                self._hold_p_world = s.p_world_m
            return self._pos_ctl.update(dt, s, target, nan3, nan3, self._hold_yaw, self._gains())
        if mode == AUTO_TAKEOFF:
            home_up = self.p_world_of_local(self._home.p_local_m)[2] if self._home else 0.0
            z_target = home_up + float(self.param("MIS_TAKEOFF_ALT"))
            gains = replace(self._gains(), z_vel_max_up_mps=float(self.param("MPC_TKO_SPEED")))
            target = (self._hold_p_world[0], self._hold_p_world[1], z_target)
            if abs(s.p_world_m[2] - z_target) < 0.1:
                self._enter_mode(t_s, modes.AUTO_LOITER, user=True)
            return self._pos_ctl.update(dt, s, target, nan3, nan3, self._hold_yaw, gains)
        # Hold: LOITER and, with no RC, every manual mode.
        if self._landed:
            return IDLE_COMMAND
        return self._pos_ctl.update(
            dt, s, self._hold_p_world, nan3, nan3, self._hold_yaw, self._gains()
        )

    def _fly_land(self, dt: float, s: RigidBodyState) -> VehicleCommand:
        if self._landed:
            return IDLE_COMMAND
        nan = math.nan
        return self._pos_ctl.update(
            dt,
            s,
            (self._hold_p_world[0], self._hold_p_world[1], nan),
            (nan, nan, -float(self.param("MPC_LAND_SPEED"))),
            (nan, nan, nan),
            self._hold_yaw,
            self._gains(),
        )

    def _fly_position_setpoint(
        self, dt: float, s: RigidBodyState, sp: PositionTargetIn
    ) -> VehicleCommand:
        p_world = self.p_world_of_local(sp.p_local_m)
        if math.isfinite(sp.yaw_rad):
            self._yaw_sp = sp.yaw_rad
        elif math.isfinite(sp.yaw_rate_radps):
            self._yaw_sp = wrap_pi(self._yaw_sp + sp.yaw_rate_radps * dt)
        return self._pos_ctl.update(
            dt, s, p_world, sp.v_world_mps, sp.a_world_mps2, self._yaw_sp, self._gains()
        )

    def _battery(self, dt: float) -> None:
        b = self._c.battery
        current = b.idle_current_a
        if self._armed:
            hover = self._vehicle.params.hover_throttle
            ratio = max(0.0, self._command.thrust_normalized) / hover
            current += b.hover_current_a * ratio**1.5
        self._current_a = current
        self._consumed_mah += current * dt / 3.6

    def _battery_remaining(self) -> float:
        if self._remaining_override is not None:
            return self._remaining_override
        b = self._c.battery
        return max(0.0, b.initial_remaining - self._consumed_mah / b.capacity_mah)

    def _battery_voltage(self) -> float:
        b = self._c.battery
        cell = 3.5 + 0.7 * self._battery_remaining()
        return b.cells * cell - self._current_a * b.internal_resistance_ohm

    # -- telemetry ----------------------------------------------------------------------------

    def _now_ns(self, t_s: float) -> int:
        return round((t_s - self._t_boot) * 1e9)

    def telemetry(self, t_s: float) -> list[Outbound]:
        """Messages due at ``t_s``: queued status texts, then every stream whose time has come."""
        out: list[Outbound] = self._outbox
        self._outbox = []
        for stream in self._streams.values():
            if stream.hz <= 0.0 or t_s < stream.next_t:
                continue
            period = 1.0 / stream.hz
            stream.next_t += period
            if stream.next_t <= t_s:
                # Late (a stalled loop): resynchronise instead of sending a burst.
                stream.next_t = t_s + period
            msg = self._build(stream.name, t_s, requested=False)
            if msg is not None:
                out.append(msg)
        return out

    def heartbeat(self) -> HeartbeatOut:
        """The HEARTBEAT PX4 would send now."""
        base = modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self._armed:
            base |= modes.MAV_MODE_FLAG_SAFETY_ARMED
        if self._failsafe is not None:
            status = SystemStatus.CRITICAL
        elif self._armed:
            status = SystemStatus.ACTIVE
        else:
            status = SystemStatus.STANDBY
        return HeartbeatOut(base, self._mode.custom_mode, status)

    def landed_state(self) -> LandedState:
        """EXTENDED_SYS_STATE's landed state."""
        if self._landed:
            return LandedState.ON_GROUND
        if self._mode == modes.AUTO_LAND or (self._mode == AUTO_RTL and self._rtl_landing):
            return LandedState.LANDING
        if self._mode == AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def _global(self, p_local: Vec3) -> tuple[float, float, float]:
        assert self._origin is not None
        o = self._origin
        lat = o.lat_deg + math.degrees(p_local[1] / EARTH_RADIUS_M)
        lon = o.lon_deg + math.degrees(
            p_local[0] / (EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg)))
        )
        return lat, lon, o.alt_m + p_local[2]

    def _build(self, name: str, t_s: float, *, requested: bool) -> Outbound | None:
        """One message of stream ``name`` now, or None if PX4 would not have it to send."""
        tb = t_s - self._t_boot
        s = self._vehicle.state
        pos_ok = self.position_valid(t_s)
        p_local = self.p_local_of_world(s.p_world_m)
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "ATTITUDE_QUATERNION":
            return AttitudeQuaternionOut(tb, s.q_world_body, s.w_body_radps)
        if name == "ATTITUDE":
            return AttitudeOut(tb, s.q_world_body, s.w_body_radps)
        if name == "LOCAL_POSITION_NED":
            return LocalPositionOut(tb, p_local, s.v_world_mps) if pos_ok else None
        if name == "GLOBAL_POSITION_INT":
            if not pos_ok or self._origin is None:
                return None
            lat, lon, alt = self._global(p_local)
            home_up = self._home.p_local_m[2] if self._home is not None else 0.0
            return GlobalPositionOut(
                tb, lat, lon, alt, p_local[2] - home_up, s.v_world_mps, yaw_of_quat(s.q_world_body)
            )
        if name == "ALTITUDE":
            if not pos_ok:
                return None
            home_up = self._home.p_local_m[2] if self._home is not None else 0.0
            amsl = self._origin.alt_m + p_local[2] if self._origin is not None else math.nan
            return AltitudeOut(tb, amsl, p_local[2], p_local[2] - home_up, s.p_world_m[2])
        if name == "EXTENDED_SYS_STATE":
            return ExtendedSysStateOut(self.landed_state())
        if name == "SYS_STATUS":
            return SysStatusOut(
                self._battery_voltage(),
                self._current_a,
                self._battery_remaining(),
                self.ev_fused(t_s),
                self._armed,
            )
        if name == "BATTERY_STATUS":
            return BatteryStatusOut(
                self._battery_voltage(),
                self._current_a,
                self._consumed_mah,
                self._battery_remaining(),
            )
        if name == "ESTIMATOR_STATUS":
            gate = self._c.ev_gate_m if self._c.ev_gate_m > 0.0 else 1.0
            return EstimatorStatusOut(
                tb,
                attitude_ok=True,
                velocity_ok=pos_ok,
                pos_horiz_rel_ok=pos_ok,
                pos_horiz_abs_ok=pos_ok and self._origin is not None,
                pos_vert_ok=pos_ok,
                pos_horiz_accuracy_m=0.01 if pos_ok else 100.0,
                pos_vert_accuracy_m=0.01 if pos_ok else 100.0,
                pos_test_ratio=min(1.0, self._ev_error_m / gate) if pos_ok else 0.0,
            )
        if name == "HOME_POSITION":
            if self._home is None or self._origin is None:
                return None
            lat, lon, alt = self._global(self._home.p_local_m)
            return HomePositionOut(tb, lat, lon, alt, self._home.p_local_m)
        if name == "GPS_GLOBAL_ORIGIN":
            return None if self._origin is None else self._origin_message(t_s)
        if name == "TIMESYNC":
            return TimesyncOut(tc1_ns=0, ts1_ns=self._now_ns(t_s))
        if name == "AUTOPILOT_VERSION" and requested:
            return AutopilotVersionOut(self._c.flight_sw_version, self._c.uid)
        return None
