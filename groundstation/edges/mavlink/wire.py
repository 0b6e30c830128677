"""MAVLink facts both ends of the PX4 link share: the ground station (``px4_link``) and the
vehicle side the mock speaks (``px4_vehicle_side``).

Enum values come from pymavlink's ``development`` dialect (``common`` plus
MAV_CMD_DO_SET_GLOBAL_ORIGIN, 611): PX4 builds its MAVLink with the development dialect
(CONFIG_MAVLINK_DIALECT in its board files). pymavlink's ``all`` adds only other autopilots'
messages; neither knows the newer ids PX4 v1.15.2 sends (8, 380, 411, from PX4's newer
message set), which arrive as undecoded frames named by :func:`unknown_message_id`. Nothing
here retypes a number the dialect has. What the
dialect lacks and PX4 defines (the force-arming magic, the byte-wise parameter encoding) is
written once here, with the PX4 source it comes from.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import development as mavlink2

dialect = mavlink2
"""The pymavlink dialect module every MAVLink user in this package encodes and decodes with."""
DIALECT_NAME = "development"
"""Its name, for messages."""


class MavResult(IntEnum):
    """MAV_RESULT (COMMAND_ACK.result)."""

    ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink2.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink2.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS
    COMMAND_LONG_ONLY = mavlink2.MAV_RESULT_COMMAND_LONG_ONLY
    COMMAND_INT_ONLY = mavlink2.MAV_RESULT_COMMAND_INT_ONLY
    UNKNOWN = 255
    """Not a MAV_RESULT of the dialect (the ground station keeps the raw number beside it)."""


def result_from_code(code: int) -> MavResult:
    """MAV_RESULT number -> enum (UNKNOWN outside the dialect's)."""
    try:
        return MavResult(code)
    except ValueError:
        return MavResult.UNKNOWN


class MavCmd(IntEnum):
    """The MAV_CMD numbers the link sends and the mock handles."""

    NAV_RETURN_TO_LAUNCH = mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
    NAV_LAND = mavlink2.MAV_CMD_NAV_LAND
    NAV_TAKEOFF = mavlink2.MAV_CMD_NAV_TAKEOFF
    DO_SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
    DO_SET_HOME = mavlink2.MAV_CMD_DO_SET_HOME
    DO_FLIGHTTERMINATION = mavlink2.MAV_CMD_DO_FLIGHTTERMINATION
    COMPONENT_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    GET_HOME_POSITION = mavlink2.MAV_CMD_GET_HOME_POSITION
    SET_MESSAGE_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    REQUEST_MESSAGE = mavlink2.MAV_CMD_REQUEST_MESSAGE
    REQUEST_PROTOCOL_VERSION = mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION
    REQUEST_AUTOPILOT_CAPABILITIES = mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    DO_SET_GLOBAL_ORIGIN = mavlink2.MAV_CMD_DO_SET_GLOBAL_ORIGIN


class LandedState(IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = mavlink2.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink2.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink2.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink2.MAV_LANDED_STATE_LANDING


class ParamType(IntEnum):
    """MAV_PARAM_TYPE (PX4's own parameters are INT32 or REAL32)."""

    UINT8 = mavlink2.MAV_PARAM_TYPE_UINT8
    INT8 = mavlink2.MAV_PARAM_TYPE_INT8
    UINT16 = mavlink2.MAV_PARAM_TYPE_UINT16
    INT16 = mavlink2.MAV_PARAM_TYPE_INT16
    UINT32 = mavlink2.MAV_PARAM_TYPE_UINT32
    INT32 = mavlink2.MAV_PARAM_TYPE_INT32
    UINT64 = mavlink2.MAV_PARAM_TYPE_UINT64
    INT64 = mavlink2.MAV_PARAM_TYPE_INT64
    REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
    REAL64 = mavlink2.MAV_PARAM_TYPE_REAL64


class EstimatorType(IntEnum):
    """MAV_ESTIMATOR_TYPE (ODOMETRY.estimator_type)."""

    UNKNOWN = mavlink2.MAV_ESTIMATOR_TYPE_UNKNOWN
    NAIVE = mavlink2.MAV_ESTIMATOR_TYPE_NAIVE
    VISION = mavlink2.MAV_ESTIMATOR_TYPE_VISION
    VIO = mavlink2.MAV_ESTIMATOR_TYPE_VIO
    GPS = mavlink2.MAV_ESTIMATOR_TYPE_GPS
    GPS_INS = mavlink2.MAV_ESTIMATOR_TYPE_GPS_INS
    MOCAP = mavlink2.MAV_ESTIMATOR_TYPE_MOCAP
    LIDAR = mavlink2.MAV_ESTIMATOR_TYPE_LIDAR
    AUTOPILOT = mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT


class Severity(IntEnum):
    """MAV_SEVERITY (STATUSTEXT)."""

    EMERGENCY = mavlink2.MAV_SEVERITY_EMERGENCY
    ALERT = mavlink2.MAV_SEVERITY_ALERT
    CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL
    ERROR = mavlink2.MAV_SEVERITY_ERROR
    WARNING = mavlink2.MAV_SEVERITY_WARNING
    NOTICE = mavlink2.MAV_SEVERITY_NOTICE
    INFO = mavlink2.MAV_SEVERITY_INFO
    DEBUG = mavlink2.MAV_SEVERITY_DEBUG


class SystemStatus(IntEnum):
    """MAV_STATE (HEARTBEAT.system_status)."""

    BOOT = mavlink2.MAV_STATE_BOOT
    STANDBY = mavlink2.MAV_STATE_STANDBY
    ACTIVE = mavlink2.MAV_STATE_ACTIVE
    CRITICAL = mavlink2.MAV_STATE_CRITICAL
    EMERGENCY = mavlink2.MAV_STATE_EMERGENCY


MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: int = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
"""HEARTBEAT.base_mode bit: custom_mode is valid (PX4 always sets it); DO_SET_MODE param1."""
MAV_MODE_FLAG_SAFETY_ARMED: int = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
"""HEARTBEAT.base_mode bit: the vehicle is armed."""

COVARIANCE_DIAGONAL = (0, 6, 11, 15, 18, 20)
"""Indices of the diagonal in MAVLink's 21-float covariance (the row-major upper triangle of a
6x6 matrix, as ODOMETRY's pose_covariance and velocity_covariance): states 0..5."""

ARM_DISARM_FORCE_MAGIC = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming past the checks (PX4
``src/modules/commander/Commander.cpp``, ``handle_command``: ``param2 == 21196``)."""


def message_id(name: str) -> int | None:
    """MAVLink message id of ``name`` ("ATTITUDE_QUATERNION"), or None if the dialect lacks it."""
    value = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
    return int(value) if isinstance(value, int) else None


def unknown_message_id(msg: object) -> int:
    """The real message id of a frame the dialect does not know (pymavlink's
    ``MAVLink_unknown``, whose ``get_msgId()`` is the placeholder -2; its type is
    ``UNKNOWN_<id>``)."""
    name = str(msg.get_type())  # type: ignore[attr-defined]
    return int(name.removeprefix("UNKNOWN_"))


def frame_sender(frame: bytes) -> tuple[int, int]:
    """(system id, component id) in a raw MAVLink 1 or 2 frame's header."""
    if frame[:1] == b"\xfd":
        return frame[5], frame[6]
    return frame[3], frame[4]


def message_name(msg_id: int) -> str | None:
    """MAVLink message name of ``msg_id``, or None if the dialect does not know it."""
    cls = mavlink2.mavlink_map.get(msg_id)
    return None if cls is None else str(cls.msgname)


# ------------------------------------------------------------------------------ global origin


@dataclass(frozen=True)
class GlobalOrigin:
    """The geodetic position of PX4's local-frame origin (EKF2's global origin)."""

    lat_deg: float
    """WGS84 latitude, deg."""
    lon_deg: float
    """WGS84 longitude, deg."""
    alt_m: float
    """Altitude above mean sea level, m."""

    def in_range(self) -> bool:
        """What EKF2 accepts as an origin (PX4 v1.15 ``Ekf::setEkfGlobalOrigin``, ekf_helper.cpp):
        finite, |lat| <= 90 deg, |lon| <= 180 deg, altitude in (-12 km, 100 km) "anywhere
        between the Mariana Trench and edge of Space" (so its mm also fit MAVLink's int32)."""
        return (
            math.isfinite(self.lat_deg)
            and abs(self.lat_deg) <= 90.0
            and math.isfinite(self.lon_deg)
            and abs(self.lon_deg) <= 180.0
            and math.isfinite(self.alt_m)
            and -12_000.0 < self.alt_m < 100_000.0
        )

    def to_wire(self) -> tuple[int, int, int]:
        """(latitude degE7, longitude degE7, altitude mm) as SET_GPS_GLOBAL_ORIGIN and
        GPS_GLOBAL_ORIGIN carry them."""
        return (round(self.lat_deg * 1e7), round(self.lon_deg * 1e7), round(self.alt_m * 1e3))

    @classmethod
    def from_wire(cls, lat_e7: int, lon_e7: int, alt_mm: int) -> GlobalOrigin:
        """Inverse of :meth:`to_wire`."""
        return cls(int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3)


# ------------------------------------------------------------------------------ parameters

_INT_PARAM_FORMATS: dict[int, str] = {
    ParamType.UINT8: "<B3x",
    ParamType.INT8: "<b3x",
    ParamType.UINT16: "<H2x",
    ParamType.INT16: "<h2x",
    ParamType.UINT32: "<I",
    ParamType.INT32: "<i",
}
"""PX4 sends integer parameters byte-wise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the
int's bytes sit in PARAM_VALUE/PARAM_SET's float field, low bytes first, the rest zero (PX4
``src/modules/mavlink/mavlink_parameters.cpp``). 64-bit types cannot fit and travel as float."""


def param_from_bytes(raw4: bytes, param_type: int) -> int | float:
    """The 4 little-endian bytes of the float field -> the value (int for integer types)."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None:
        return float(struct.unpack("<f", raw4)[0])
    return int(struct.unpack(fmt, raw4)[0])


def param_to_bytes(value: int | float, param_type: int) -> bytes:
    """Inverse of :func:`param_from_bytes`."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None:
        return struct.pack("<f", float(value))
    return struct.pack(fmt, int(value))


def pack_param_value(value: int | float, param_type: int) -> float:
    """The float PARAM_VALUE/PARAM_SET carries for ``value``.

    For integer types the float may be a NaN pattern: put it on the wire without arithmetic
    (pymavlink packs it with struct).
    """
    if param_type not in _INT_PARAM_FORMATS:
        return float(value)
    packed: float = struct.unpack("<f", param_to_bytes(value, param_type))[0]
    return packed


def unpack_param_value(raw: float, param_type: int) -> int | float:
    """Inverse of :func:`pack_param_value`."""
    if param_type not in _INT_PARAM_FORMATS:
        return float(raw)
    return param_from_bytes(struct.pack("<f", raw), param_type)
