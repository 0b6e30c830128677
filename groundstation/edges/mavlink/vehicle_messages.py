"""What travels between a ground station and the vehicle side, in OUR frames (world ENU, body
FLU, SI units): :data:`Inbound` (decoded from the ground station) and :data:`Outbound` (what the
vehicle sends). The mock's PX4 logic only ever sees these; ``vehicle_codec.py`` maps them to and
from pymavlink messages.

PX4 local frame: the positions in LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED, ODOMETRY and
VISION_POSITION_ESTIMATE live in PX4's local NED frame. Here they become ``p_local_m``: the same
frame written in ENU axes. The mock decides how its local frame sits in the world (it may jump
in z when the global origin is set, as real PX4 does); velocities and attitudes do not depend on
the local origin and are plain world/body quantities.
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.core.rotations import Quat, Vec3
from groundstation.edges.mavlink.udp import Address
from groundstation.edges.mavlink.wire import (
    GlobalOrigin,
    LandedState,
    MavResult,
    ParamType,
    Severity,
    SystemStatus,
)
from groundstation.edges.mavlink.wire import dialect as mavlink2

FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
"""MAV_FRAME_LOCAL_NED, the frame of PX4's local position and position setpoints."""
FRAME_LOCAL_FRD = mavlink2.MAV_FRAME_LOCAL_FRD
"""MAV_FRAME_LOCAL_FRD, accepted for vision odometry (treated as NED with zero heading offset)."""


PX4_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
"""AUTOPILOT_VERSION.capabilities as PX4 reports them, minus what the mock does not implement
(FTP, missions upload, terrain, fences). PARAM_ENCODE_BYTEWISE tells clients (MAVSDK, QGC) that
integer parameters travel byte-packed in PARAM_VALUE's float field."""


# --------------------------------------------------------------------------------------------
# Inbound: what a ground station sends to the vehicle, decoded into our frames
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeartbeatIn:
    """HEARTBEAT from another system (a GCS, an onboard computer)."""

    mav_type: int
    """MAV_TYPE of the sender (6 = GCS)."""
    autopilot: int
    """MAV_AUTOPILOT of the sender (8 = INVALID for a GCS)."""
    base_mode: int
    """MAV_MODE_FLAG bits."""
    custom_mode: int
    """Autopilot-specific mode."""
    system_status: int
    """MAV_STATE."""


@dataclass(frozen=True)
class CommandIn:
    """COMMAND_LONG or COMMAND_INT, as PX4's receiver turns both into one vehicle_command."""

    command: int
    """MAV_CMD number."""
    params: tuple[float, float, float, float, float, float, float]
    """param1..param7. For COMMAND_INT in a global frame, x and y (1e-7 deg) are given in deg,
    like PX4's receiver does; otherwise x, y are given as they came (cast to float)."""
    target_system: int
    """Addressed system id (0 = broadcast)."""
    target_component: int
    """Addressed component id (0 = all)."""
    confirmation: int
    """Retransmission counter (COMMAND_LONG; 0 for COMMAND_INT)."""
    frame: int | None
    """MAV_FRAME of a COMMAND_INT, None for COMMAND_LONG."""


@dataclass(frozen=True)
class SetGlobalOriginIn:
    """SET_GPS_GLOBAL_ORIGIN."""

    target_system: int
    """Addressed system id (PX4 requires its own id)."""
    origin: GlobalOrigin
    """The origin asked for."""


@dataclass(frozen=True)
class VisionPoseIn:
    """An external-vision sample: ODOMETRY or VISION_POSITION_ESTIMATE."""

    source: str
    """"odometry" or "vision_position_estimate"."""
    t_source_s: float
    """The sender's timestamp (time_usec / usec), s."""
    p_vision_m: Vec3
    """Position in the vision system's frame (the lab's world frame; NED on the wire), written
    in ENU axes, m."""
    q_world_body: Quat | None
    """Attitude, body FLU -> world ENU, or None if not given / not finite."""
    estimator_type: int
    """MAV_ESTIMATOR_TYPE (ODOMETRY) or VISION for VISION_POSITION_ESTIMATE."""
    frame_supported: bool
    """False if ODOMETRY used a frame_id PX4 does not accept for vision (not LOCAL_NED/FRD)."""
    v_world_mps: Vec3 | None = None
    """ODOMETRY's velocity, world ENU, m/s, if finite (None: not given)."""
    position_std_m: float | None = None
    """Largest position standard deviation of ODOMETRY's pose_covariance, m (None: not given)."""
    velocity_std_mps: float | None = None
    """Likewise of its velocity_covariance, m/s (None: not given)."""


@dataclass(frozen=True)
class AttitudeTargetIn:
    """SET_ATTITUDE_TARGET; ignored fields (type_mask) are None."""

    target_system: int
    """Addressed system id."""
    target_component: int
    """Addressed component id."""
    t_boot_s: float
    """Sender's time_boot_ms / 1000, s."""
    type_mask: int
    """ATTITUDE_TARGET_TYPEMASK bits as sent."""
    q_world_body: Quat | None
    """Attitude setpoint, body FLU -> world ENU; None if ignored or not finite."""
    w_body_radps: Vec3 | None
    """Body-rate setpoint, FLU, rad/s; None if all three are ignored."""
    thrust: float | None
    """Collective thrust, normalized 0..1; None if ignored (recent PX4 then drops the message)."""


@dataclass(frozen=True)
class PositionTargetIn:
    """SET_POSITION_TARGET_LOCAL_NED; components ignored by type_mask are NaN."""

    target_system: int
    """Addressed system id."""
    target_component: int
    """Addressed component id."""
    t_boot_s: float
    """Sender's time_boot_ms / 1000, s."""
    frame: int
    """coordinate_frame as sent (only LOCAL_NED is supported)."""
    type_mask: int
    """POSITION_TARGET_TYPEMASK bits as sent."""
    p_local_m: Vec3
    """Position setpoint in PX4's local frame, ENU axes, m (NaN where ignored)."""
    v_world_mps: Vec3
    """Velocity setpoint, world ENU, m/s (NaN where ignored)."""
    a_world_mps2: Vec3
    """Acceleration setpoint, world ENU, m/s^2 (NaN where ignored or if FORCE_SET)."""
    yaw_rad: float
    """Heading setpoint, ENU convention (0 = east, counter-clockwise), rad; NaN if ignored."""
    yaw_rate_radps: float
    """Yaw rate about world up, rad/s; NaN if ignored."""

    @property
    def frame_supported(self) -> bool:
        """Whether the mock understands the frame (LOCAL_NED)."""
        return self.frame == FRAME_LOCAL_NED


@dataclass(frozen=True)
class ParamRequestListIn:
    """PARAM_REQUEST_LIST."""

    target_system: int
    """Addressed system id."""
    target_component: int
    """Addressed component id."""


@dataclass(frozen=True)
class ParamRequestReadIn:
    """PARAM_REQUEST_READ (by name if param_index is -1, else by index)."""

    target_system: int
    """Addressed system id."""
    target_component: int
    """Addressed component id."""
    param_id: str
    """Parameter name (up to 16 characters)."""
    param_index: int
    """Index, or -1 to use the name."""


@dataclass(frozen=True)
class ParamSetIn:
    """PARAM_SET, with PX4's byte-wise integer encoding undone."""

    target_system: int
    """Addressed system id."""
    target_component: int
    """Addressed component id."""
    param_id: str
    """Parameter name."""
    value: float | int
    """The value: an int for integer types (unpacked from the float's bytes), else a float."""
    param_type: int
    """MAV_PARAM_TYPE as sent."""
    raw: float
    """The float field as it came: PX4 copies its 4 bytes into the parameter whatever type the
    sender declared, so a REAL32-typed set of an INT32 parameter stores the float's bit pattern."""


@dataclass(frozen=True)
class TimesyncIn:
    """TIMESYNC: a request (tc1 == 0) or an answer to ours."""

    tc1_ns: int
    """tc1, ns (0 in a request)."""
    ts1_ns: int
    """ts1, ns."""


@dataclass(frozen=True)
class PingIn:
    """PING: a request (targets 0) or an answer to one of ours."""

    time_usec: int
    """Sender's timestamp, us (echoed back)."""
    seq: int
    """Sequence number (echoed back)."""
    target_system: int
    """0 in a request."""
    target_component: int
    """0 in a request."""


@dataclass(frozen=True)
class SetModeIn:
    """SET_MODE (deprecated message; PX4 still honours it, without an ACK)."""

    target_system: int
    """Addressed system id."""
    base_mode: int
    """MAV_MODE_FLAG bits (CUSTOM_MODE_ENABLED for PX4 modes)."""
    custom_mode: int
    """PX4 custom_mode (main << 16 | sub << 24)."""


@dataclass(frozen=True)
class UnhandledIn:
    """A valid MAVLink message this vehicle does not act upon (counted, never an error)."""

    name: str
    """MAVLink message name."""


Inbound = (
    HeartbeatIn
    | CommandIn
    | SetGlobalOriginIn
    | VisionPoseIn
    | AttitudeTargetIn
    | PositionTargetIn
    | ParamRequestListIn
    | ParamRequestReadIn
    | ParamSetIn
    | TimesyncIn
    | PingIn
    | SetModeIn
    | UnhandledIn
)
"""Everything :func:`decode` can return."""


@dataclass(frozen=True)
class Received:
    """One decoded inbound message with where and when it came from."""

    t_rx_s: float
    """Arrival time on the link's clock (monotonic), s."""
    source: Address
    """UDP address it came from."""
    system_id: int
    """MAVLink sender system id."""
    component_id: int
    """MAVLink sender component id."""
    message: Inbound
    """The decoded message."""


# --------------------------------------------------------------------------------------------
# Outbound: what the vehicle sends, in our frames
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeartbeatOut:
    """HEARTBEAT of a PX4 quadrotor."""

    base_mode: int
    """MAV_MODE_FLAG bits (CUSTOM_MODE_ENABLED always, SAFETY_ARMED when armed, ...)."""
    custom_mode: int
    """PX4 custom_mode (main << 16 | sub << 24)."""
    system_status: SystemStatus
    """MAV_STATE."""


@dataclass(frozen=True)
class CommandAckOut:
    """COMMAND_ACK."""

    command: int
    """MAV_CMD acknowledged."""
    result: MavResult
    """MAV_RESULT."""
    target_system: int
    """Sender of the command."""
    target_component: int
    """Sender component of the command."""


@dataclass(frozen=True)
class AttitudeQuaternionOut:
    """ATTITUDE_QUATERNION."""

    t_boot_s: float
    """Time since boot, s."""
    q_world_body: Quat
    """Attitude, body FLU -> world ENU."""
    w_body_radps: Vec3
    """Body rates, FLU, rad/s."""


@dataclass(frozen=True)
class AttitudeOut:
    """ATTITUDE (Euler angles of the NED/FRD attitude, as PX4 sends them)."""

    t_boot_s: float
    """Time since boot, s."""
    q_world_body: Quat
    """Attitude, body FLU -> world ENU."""
    w_body_radps: Vec3
    """Body rates, FLU, rad/s."""


@dataclass(frozen=True)
class LocalPositionOut:
    """LOCAL_POSITION_NED."""

    t_boot_s: float
    """Time since boot, s."""
    p_local_m: Vec3
    """Position in PX4's local frame, ENU axes, m."""
    v_world_mps: Vec3
    """Velocity, world ENU, m/s."""


@dataclass(frozen=True)
class GlobalPositionOut:
    """GLOBAL_POSITION_INT."""

    t_boot_s: float
    """Time since boot, s."""
    lat_deg: float
    """Latitude, deg."""
    lon_deg: float
    """Longitude, deg."""
    alt_amsl_m: float
    """Altitude AMSL, m."""
    relative_alt_m: float
    """Altitude above home, m."""
    v_world_mps: Vec3
    """Velocity, world ENU, m/s."""
    yaw_rad: float
    """Heading, ENU convention (0 = east, counter-clockwise), rad."""


@dataclass(frozen=True)
class AltitudeOut:
    """ALTITUDE."""

    t_boot_s: float
    """Time since boot, s."""
    amsl_m: float
    """Altitude AMSL, m (NaN without a global origin)."""
    local_m: float
    """Altitude in the local frame (up), m."""
    relative_m: float
    """Altitude above home, m."""
    bottom_clearance_m: float
    """Height above the ground, m."""


@dataclass(frozen=True)
class ExtendedSysStateOut:
    """EXTENDED_SYS_STATE (a multicopter: VTOL state undefined)."""

    landed_state: LandedState
    """Land detector's verdict."""


@dataclass(frozen=True)
class SysStatusOut:
    """SYS_STATUS."""

    voltage_v: float
    """Battery voltage, V."""
    current_a: float
    """Battery current, A."""
    remaining_fraction: float
    """Battery remaining, 0..1."""
    ev_fused: bool
    """External vision is being fused (sets the VISION_POSITION sensor bits)."""
    armed: bool
    """Motors armed (sets the MOTOR_OUTPUTS enabled bit)."""


@dataclass(frozen=True)
class BatteryStatusOut:
    """BATTERY_STATUS."""

    voltage_v: float
    """Pack voltage, V."""
    current_a: float
    """Current, A."""
    consumed_mah: float
    """Charge drawn since boot, mAh."""
    remaining_fraction: float
    """Remaining, 0..1."""


@dataclass(frozen=True)
class EstimatorStatusOut:
    """ESTIMATOR_STATUS."""

    t_boot_s: float
    """Time since boot, s."""
    attitude_ok: bool
    """Attitude estimate valid."""
    velocity_ok: bool
    """Horizontal and vertical velocity valid."""
    pos_horiz_rel_ok: bool
    """Relative horizontal position valid (EV fused)."""
    pos_horiz_abs_ok: bool
    """Absolute horizontal position valid (EV fused and a global origin)."""
    pos_vert_ok: bool
    """Vertical position valid."""
    pos_horiz_accuracy_m: float
    """1-sigma horizontal accuracy, m."""
    pos_vert_accuracy_m: float
    """1-sigma vertical accuracy, m."""
    pos_test_ratio: float
    """Position innovation test ratio (0 = perfect, 1 = at the gate)."""


@dataclass(frozen=True)
class HomePositionOut:
    """HOME_POSITION."""

    t_boot_s: float
    """Time since boot, s."""
    lat_deg: float
    """Latitude, deg."""
    lon_deg: float
    """Longitude, deg."""
    alt_amsl_m: float
    """Altitude AMSL, m."""
    p_local_m: Vec3
    """Home in PX4's local frame, ENU axes, m."""


@dataclass(frozen=True)
class GpsGlobalOriginOut:
    """GPS_GLOBAL_ORIGIN."""

    t_boot_s: float
    """Time since boot, s."""
    origin: GlobalOrigin
    """The origin in use."""


@dataclass(frozen=True)
class ParamValueOut:
    """PARAM_VALUE; integer values are byte-packed into the float field by :func:`encode`."""

    param_id: str
    """Name (up to 16 characters)."""
    value: float | int
    """The value (int for INT32)."""
    param_type: ParamType
    """Its type."""
    param_count: int
    """Number of parameters."""
    param_index: int
    """Index of this one."""


@dataclass(frozen=True)
class AutopilotVersionOut:
    """AUTOPILOT_VERSION."""

    flight_sw_version: tuple[int, int, int]
    """(major, minor, patch) of the PX4 it pretends to be."""
    uid: int
    """Unique hardware id (64 bit)."""
    capabilities: int = PX4_CAPABILITIES
    """MAV_PROTOCOL_CAPABILITY bits."""


@dataclass(frozen=True)
class TimesyncOut:
    """TIMESYNC."""

    tc1_ns: int
    """tc1, ns (0 = a request)."""
    ts1_ns: int
    """ts1, ns."""


@dataclass(frozen=True)
class PingOut:
    """PING answer (PX4 echoes a request's time and seq, addressed to the sender)."""

    time_usec: int
    """The request's timestamp, us."""
    seq: int
    """The request's sequence number."""
    target_system: int
    """The requester."""
    target_component: int
    """The requester's component."""


@dataclass(frozen=True)
class StatusTextOut:
    """STATUSTEXT (truncated to 50 characters)."""

    severity: Severity
    """MAV_SEVERITY."""
    text: str
    """The text."""


Outbound = (
    HeartbeatOut
    | CommandAckOut
    | AttitudeQuaternionOut
    | AttitudeOut
    | LocalPositionOut
    | GlobalPositionOut
    | AltitudeOut
    | ExtendedSysStateOut
    | SysStatusOut
    | BatteryStatusOut
    | EstimatorStatusOut
    | HomePositionOut
    | GpsGlobalOriginOut
    | ParamValueOut
    | AutopilotVersionOut
    | TimesyncOut
    | PingOut
    | StatusTextOut
)
"""Everything :func:`encode` accepts."""
