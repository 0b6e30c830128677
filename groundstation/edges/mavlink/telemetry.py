"""Vehicle telemetry as frozen dataclasses in OUR frames (world ENU, body FLU) and SI units.

Each ``*_from_mavlink`` function turns one decoded pymavlink message into its dataclass; NED/FRD,
centi-amps, millivolts and percent stop here. ``t_s`` is always the arrival time on the link's
clock; PX4's own stamps are kept alongside (``time_boot_s``) where the message has one.

Nothing non-finite or outside the bounds below gets in: a message whose fields cannot describe a
vehicle (NaN or infinite values, a zero or non-unit quaternion, a position beyond the room, an
origin EKF2 would refuse) raises :class:`InvalidTelemetry`, which the link counts as bad input.
NaN appears only where a field says "not reported" on the wire (battery sentinels).
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.core.limits import GATE_SPEED_MPS, POSITION_M, RATE_LIMIT_RADPS, Bound
from groundstation.core.signals import FloatArray
from groundstation.edges.mavlink import frames
from groundstation.edges.mavlink.px4_modes import Px4Mode, decode_custom_mode
from groundstation.edges.mavlink.wire import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    param_from_bytes,
)
from groundstation.edges.mavlink.wire import GlobalOrigin as GlobalOrigin
from groundstation.edges.mavlink.wire import LandedState as LandedState
from groundstation.edges.mavlink.wire import ParamType as ParamType

log = logging.getLogger(__name__)

_UINT16_INVALID = 0xFFFF

QUAT_NORM_TOL = 1e-2
"""Largest |norm - 1| of a quaternion from the wire (PX4 sends float32 unit quaternions, off by
~1e-7); it is normalized on arrival."""
LOCAL_POSITION_M = POSITION_M
"""Bound of each coordinate of PX4's local position, m: the room."""
LOCAL_VELOCITY_MPS = Bound(-GATE_SPEED_MPS.hi, GATE_SPEED_MPS.hi, "m/s", "the mocap gate's speed")
"""Bound of each velocity component, m/s."""
BODY_RATE_RADPS = Bound(-RATE_LIMIT_RADPS.hi, RATE_LIMIT_RADPS.hi, "rad/s", "beyond any gyro")
"""Bound of each body rate, rad/s (PX4's gyros saturate at 2000 deg/s = 35 rad/s)."""


class InvalidTelemetry(ValueError):
    """A vehicle message whose fields cannot be right (non-finite, zero quaternion, out of
    bounds); the message says which field and value."""


def _checked(kind: str, field: str, values: tuple[float, ...], bound: Bound) -> tuple[float, ...]:
    for v in values:
        if not bound.contains(v):
            raise InvalidTelemetry(f"{kind}.{field} = {v!r}: {bound.allowed}")
    return values


def _checked3(
    kind: str, field: str, values: tuple[float, float, float], bound: Bound
) -> tuple[float, float, float]:
    _checked(kind, field, values, bound)
    return values


def _non_negative(kind: str, field: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0.0):
        raise InvalidTelemetry(f"{kind}.{field} = {value!r}: must be finite and >= 0")
    return value


@dataclass(frozen=True)
class VehicleInfo:
    """The vehicle found by discovery (its first autopilot HEARTBEAT)."""

    system_id: int
    """MAVLink system id of the vehicle (PX4: MAV_SYS_ID, 1 by default)."""
    component_id: int
    """Component id of its autopilot (PX4: 1, MAV_COMP_ID_AUTOPILOT1)."""
    autopilot: int
    """MAV_AUTOPILOT of the HEARTBEAT (12 = PX4)."""
    vehicle_type: int
    """MAV_TYPE of the HEARTBEAT (2 = quadrotor)."""
    address: tuple[str, int]
    """UDP (host, port) the vehicle sends from; everything we send goes there."""
    t_s: float
    """When it was discovered (link clock), s."""


@dataclass(frozen=True)
class HeartbeatState:
    """Mode and arming state from the vehicle's latest HEARTBEAT."""

    t_s: float
    """Arrival time, s."""
    armed: bool
    """base_mode has MAV_MODE_FLAG_SAFETY_ARMED."""
    mode: Px4Mode
    """PX4 mode decoded from custom_mode (main bits 16-23, sub bits 24-31)."""
    custom_mode_enabled: bool
    """base_mode has MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (PX4 always sets it)."""
    base_mode: int
    """Raw MAV_MODE_FLAG bits."""
    custom_mode: int
    """Raw custom_mode."""
    system_status: int
    """MAV_STATE (3 standby, 4 active, 5 critical, 6 emergency, ...)."""


@dataclass(frozen=True)
class AttitudeTelemetry:
    """ATTITUDE_QUATERNION, converted from NED/FRD."""

    t_s: float
    """Arrival time, s."""
    time_boot_s: float
    """PX4's time since boot, s."""
    q_world_body: FloatArray
    """Attitude, body FLU -> world ENU, (w, x, y, z), w >= 0."""
    omega_body_radps: FloatArray
    """Body rates about body FLU axes, rad/s, shape (3,)."""


@dataclass(frozen=True)
class LocalPositionTelemetry:
    """LOCAL_POSITION_NED, converted to ENU (PX4's local frame, not necessarily the mocap world)."""

    t_s: float
    """Arrival time, s."""
    time_boot_s: float
    """PX4's time since boot, s."""
    p_world_m: FloatArray
    """Position in PX4's local frame as ENU, m, shape (3,)."""
    v_world_mps: FloatArray
    """Velocity in PX4's local frame as ENU, m/s, shape (3,)."""


@dataclass(frozen=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE."""

    t_s: float
    """Arrival time, s."""
    landed_state: LandedState
    """PX4 land detector's verdict."""
    vtol_state: int
    """MAV_VTOL_STATE (0 = not a VTOL)."""


@dataclass(frozen=True)
class BatteryTelemetry:
    """Battery from SYS_STATUS or BATTERY_STATUS (whichever came last); NaN = not reported."""

    t_s: float
    """Arrival time, s."""
    voltage_v: float
    """Pack voltage, V."""
    current_a: float
    """Current drawn, A."""
    remaining_fraction: float
    """State of charge, 0..1."""
    source: str
    """"SYS_STATUS" or "BATTERY_STATUS"."""


@dataclass(frozen=True)
class EstimatorStatus:
    """ESTIMATOR_STATUS (EKF2's health; only where the vehicle streams it)."""

    t_s: float
    """Arrival time, s."""
    flags: int
    """ESTIMATOR_STATUS_FLAGS bits."""
    vel_ratio: float
    """Velocity innovation test ratio (> 1 = rejected)."""
    pos_horiz_ratio: float
    """Horizontal position innovation test ratio."""
    pos_vert_ratio: float
    """Vertical position innovation test ratio."""
    mag_ratio: float
    """Magnetometer innovation test ratio."""
    pos_horiz_accuracy_m: float
    """Horizontal position 1-sigma accuracy relative to the EKF origin, m."""
    pos_vert_accuracy_m: float
    """Vertical position 1-sigma accuracy relative to the EKF origin, m."""

    @property
    def attitude_ok(self) -> bool:
        """ESTIMATOR_ATTITUDE: the attitude estimate is good."""
        return bool(self.flags & 1)

    @property
    def horizontal_position_ok(self) -> bool:
        """ESTIMATOR_POS_HORIZ_REL set and not in constant-position mode (EV is being fused)."""
        return bool(self.flags & 8) and not (self.flags & 128)

    @property
    def vertical_position_ok(self) -> bool:
        """ESTIMATOR_POS_VERT_ABS: the vertical position estimate is good."""
        return bool(self.flags & 32)


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT."""

    t_s: float
    """Arrival time, s."""
    severity: int
    """MAV_SEVERITY (0 emergency .. 7 debug)."""
    text: str
    """The text (one chunk; PX4's texts fit in one)."""


@dataclass(frozen=True)
class GlobalOriginTelemetry:
    """GPS_GLOBAL_ORIGIN as the vehicle reports it."""

    t_s: float
    """Arrival time, s."""
    origin: GlobalOrigin
    """The origin the vehicle uses."""


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE, with integer types decoded from the bytes of the float field."""

    t_s: float
    """Arrival time, s."""
    name: str
    """Parameter name (at most 16 characters)."""
    value: int | float
    """Value: int for integer types, float for REAL32."""
    param_type: int
    """MAV_PARAM_TYPE as received."""
    index: int
    """param_index (0..count-1)."""
    count: int
    """param_count, the vehicle's total number of parameters."""


@dataclass(frozen=True)
class TelemetrySnapshot:
    """The latest of each telemetry kind (None until first received)."""

    heartbeat: HeartbeatState | None
    """Latest HEARTBEAT."""
    attitude: AttitudeTelemetry | None
    """Latest ATTITUDE_QUATERNION."""
    local_position: LocalPositionTelemetry | None
    """Latest LOCAL_POSITION_NED."""
    extended_sys_state: ExtendedSysState | None
    """Latest EXTENDED_SYS_STATE."""
    battery: BatteryTelemetry | None
    """Latest SYS_STATUS / BATTERY_STATUS battery figures."""
    estimator_status: EstimatorStatus | None
    """Latest ESTIMATOR_STATUS."""
    global_origin: GlobalOriginTelemetry | None
    """Latest GPS_GLOBAL_ORIGIN."""
    status_text: StatusText | None
    """Latest STATUSTEXT."""


Telemetry = (
    HeartbeatState
    | AttitudeTelemetry
    | LocalPositionTelemetry
    | ExtendedSysState
    | BatteryTelemetry
    | EstimatorStatus
    | GlobalOriginTelemetry
    | StatusText
    | ParamValue
)
"""Any parsed telemetry sample (what ``on_telemetry`` receives)."""


def heartbeat_from_mavlink(msg: Any, t_s: float) -> HeartbeatState:
    """HEARTBEAT -> mode and arming state."""
    base_mode = int(msg.base_mode)
    return HeartbeatState(
        t_s=t_s,
        armed=bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
        mode=decode_custom_mode(int(msg.custom_mode)),
        custom_mode_enabled=bool(base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
        base_mode=base_mode,
        custom_mode=int(msg.custom_mode),
        system_status=int(msg.system_status),
    )


def attitude_from_mavlink(msg: Any, t_s: float) -> AttitudeTelemetry:
    """ATTITUDE_QUATERNION (q NED <- FRD, rates FRD) -> ENU <- FLU, rates FLU."""
    w, x, y, z = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
    norm = math.sqrt(w * w + x * x + y * y + z * z) if math.isfinite(w + x + y + z) else math.nan
    if not abs(norm - 1.0) <= QUAT_NORM_TOL:
        raise InvalidTelemetry(
            f"ATTITUDE_QUATERNION.q = {(w, x, y, z)!r}: must be a unit quaternion "
            f"(|norm - 1| <= {QUAT_NORM_TOL:g})"
        )
    q_enu_flu = frames.q_ned_frd_to_enu_flu((w / norm, x / norm, y / norm, z / norm))
    rates_frd = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
    rates = frames.frd_to_flu(_checked3("ATTITUDE_QUATERNION", "rates", rates_frd, BODY_RATE_RADPS))
    return AttitudeTelemetry(
        t_s=t_s,
        time_boot_s=int(msg.time_boot_ms) * 1e-3,
        q_world_body=np.array(q_enu_flu, dtype=float),
        omega_body_radps=np.array(rates, dtype=float),
    )


def local_position_from_mavlink(msg: Any, t_s: float) -> LocalPositionTelemetry:
    """LOCAL_POSITION_NED -> ENU position and velocity."""
    p_ned = (float(msg.x), float(msg.y), float(msg.z))
    v_ned = (float(msg.vx), float(msg.vy), float(msg.vz))
    p = frames.ned_to_enu(_checked3("LOCAL_POSITION_NED", "position", p_ned, LOCAL_POSITION_M))
    v = frames.ned_to_enu(_checked3("LOCAL_POSITION_NED", "velocity", v_ned, LOCAL_VELOCITY_MPS))
    return LocalPositionTelemetry(
        t_s=t_s,
        time_boot_s=int(msg.time_boot_ms) * 1e-3,
        p_world_m=np.array(p, dtype=float),
        v_world_mps=np.array(v, dtype=float),
    )


def extended_sys_state_from_mavlink(msg: Any, t_s: float) -> ExtendedSysState:
    """EXTENDED_SYS_STATE -> landed state (unknown numbers become UNDEFINED)."""
    try:
        landed = LandedState(int(msg.landed_state))
    except ValueError:
        landed = LandedState.UNDEFINED
    return ExtendedSysState(t_s=t_s, landed_state=landed, vtol_state=int(msg.vtol_state))


def _percent(value: int) -> float:
    return math.nan if value < 0 else min(1.0, value / 100.0)


def _centiamps(value: int) -> float:
    return math.nan if value == -1 else value * 0.01


def battery_from_sys_status(msg: Any, t_s: float) -> BatteryTelemetry:
    """SYS_STATUS battery fields (mV, cA, %; UINT16_MAX / -1 = unknown) -> V, A, fraction."""
    mv = int(msg.voltage_battery)
    return BatteryTelemetry(
        t_s=t_s,
        voltage_v=math.nan if mv == _UINT16_INVALID else mv * 1e-3,
        current_a=_centiamps(int(msg.current_battery)),
        remaining_fraction=_percent(int(msg.battery_remaining)),
        source="SYS_STATUS",
    )


def battery_from_battery_status(msg: Any, t_s: float) -> BatteryTelemetry:
    """BATTERY_STATUS: pack voltage = sum of the valid cell entries (PX4 puts the total in [0]
    when it does not know the cells), extension cells included (0 = unused there)."""
    cells = [int(v) for v in msg.voltages if int(v) != _UINT16_INVALID]
    ext = [int(v) for v in getattr(msg, "voltages_ext", ()) if int(v) not in (0, _UINT16_INVALID)]
    total_mv = sum(cells) + sum(ext)
    return BatteryTelemetry(
        t_s=t_s,
        voltage_v=total_mv * 1e-3 if cells else math.nan,
        current_a=_centiamps(int(msg.current_battery)),
        remaining_fraction=_percent(int(msg.battery_remaining)),
        source="BATTERY_STATUS",
    )


def _not_reported_or_non_negative(kind: str, field: str, value: float) -> float:
    """NaN stays NaN (the field is not reported, e.g. the magnetometer ratio of a vision-only
    EKF2); anything else must be finite and >= 0."""
    return value if math.isnan(value) else _non_negative(kind, field, value)


def estimator_status_from_mavlink(msg: Any, t_s: float) -> EstimatorStatus:
    """ESTIMATOR_STATUS, fields as sent (ratios and accuracies NaN = not reported, else finite
    and >= 0): one unreported ratio does not cost the flags the preflight reads."""
    k = "ESTIMATOR_STATUS"
    f = _not_reported_or_non_negative
    return EstimatorStatus(
        t_s=t_s,
        flags=int(msg.flags),
        vel_ratio=f(k, "vel_ratio", float(msg.vel_ratio)),
        pos_horiz_ratio=f(k, "pos_horiz_ratio", float(msg.pos_horiz_ratio)),
        pos_vert_ratio=f(k, "pos_vert_ratio", float(msg.pos_vert_ratio)),
        mag_ratio=f(k, "mag_ratio", float(msg.mag_ratio)),
        pos_horiz_accuracy_m=f(k, "pos_horiz_accuracy", float(msg.pos_horiz_accuracy)),
        pos_vert_accuracy_m=f(k, "pos_vert_accuracy", float(msg.pos_vert_accuracy)),
    )


def statustext_from_mavlink(msg: Any, t_s: float) -> StatusText:
    """STATUSTEXT; the text arrives as bytes (NUL-stripped by pymavlink) or str."""
    raw = msg.text
    text = raw.decode("utf-8", errors="replace") if isinstance(raw, bytes | bytearray) else raw
    return StatusText(t_s=t_s, severity=int(msg.severity), text=str(text).rstrip("\x00"))


def global_origin_from_mavlink(msg: Any, t_s: float) -> GlobalOriginTelemetry:
    """GPS_GLOBAL_ORIGIN (degE7, degE7, mm) -> deg, deg, m; an origin EKF2 would refuse is
    invalid."""
    origin = GlobalOrigin.from_wire(msg.latitude, msg.longitude, msg.altitude)
    if not origin.in_range():
        raise InvalidTelemetry(f"GPS_GLOBAL_ORIGIN = {origin}: not an origin EKF2 accepts")
    return GlobalOriginTelemetry(t_s=t_s, origin=origin)


def _raw_payload(msg: Any) -> bytes:
    """The payload bytes of a decoded message, from its wire buffer.

    (pymavlink's ``get_payload()`` assumes a MAVLink 1 header, so it is off by four bytes for
    MAVLink 2 frames; the header length is taken from the magic byte here instead.)
    """
    buf = bytes(msg.get_msgbuf() or b"")
    if not buf:
        return b""
    start = 10 if buf[0] == 0xFD else 6
    return buf[start : start + int(msg.get_header().mlen)]


def param_value_from_mavlink(msg: Any, t_s: float) -> ParamValue:
    """PARAM_VALUE -> ParamValue, integers decoded from the raw payload bytes.

    The raw bytes are used (param_value is the first field on the wire) rather than re-packing the
    decoded Python float, because a float32 -> float64 -> float32 round trip is not guaranteed to
    preserve every bit pattern (signalling NaNs).
    """
    raw = _raw_payload(msg)
    # A message built locally (never on the wire) has no buffer: fall back to its float.
    raw4 = raw[:4].ljust(4, b"\x00") if raw else struct.pack("<f", float(msg.param_value))
    raw_id = msg.param_id
    name = (
        raw_id.decode("ascii", errors="replace")
        if isinstance(raw_id, bytes | bytearray)
        else raw_id
    )
    param_type = int(msg.param_type)
    value = param_from_bytes(raw4, param_type)
    if not math.isfinite(value):
        raise InvalidTelemetry(f"PARAM_VALUE {name!r} = {value!r}: not finite")
    return ParamValue(
        t_s=t_s,
        name=str(name).rstrip("\x00"),
        value=value,
        param_type=param_type,
        index=int(msg.param_index),
        count=int(msg.param_count),
    )


class TelemetryStore:
    """The latest sample of every telemetry kind, fed with the vehicle's messages."""

    def __init__(self) -> None:
        self._latest: dict[str, Telemetry] = {}
        self._status_texts: deque[StatusText] = deque(maxlen=50)
        self._converters: dict[str, Any] = {
            "HEARTBEAT": (heartbeat_from_mavlink, "heartbeat"),
            "ATTITUDE_QUATERNION": (attitude_from_mavlink, "attitude"),
            "LOCAL_POSITION_NED": (local_position_from_mavlink, "local_position"),
            "EXTENDED_SYS_STATE": (extended_sys_state_from_mavlink, "extended_sys_state"),
            "SYS_STATUS": (battery_from_sys_status, "battery"),
            "BATTERY_STATUS": (battery_from_battery_status, "battery"),
            "ESTIMATOR_STATUS": (estimator_status_from_mavlink, "estimator_status"),
            "GPS_GLOBAL_ORIGIN": (global_origin_from_mavlink, "global_origin"),
            "STATUSTEXT": (statustext_from_mavlink, "status_text"),
            "PARAM_VALUE": (param_value_from_mavlink, None),
        }

    def update(self, msg: Any, t_s: float) -> Telemetry | None:
        """Convert and keep one message; the sample, or None for a message of no kind here.

        Raises :class:`InvalidTelemetry` (nothing kept) for a message that cannot be right.
        """
        entry = self._converters.get(msg.get_type())
        if entry is None:
            return None
        convert, slot = entry
        sample: Telemetry = convert(msg, t_s)
        if isinstance(sample, HeartbeatState):
            self._log_mode_change(sample)
        elif isinstance(sample, StatusText):
            self._status_texts.append(sample)
            log.info("PX4: [%d] %s", sample.severity, sample.text)
        if slot is not None:
            self._latest[slot] = sample
        return sample

    def _log_mode_change(self, hb: HeartbeatState) -> None:
        previous = self._latest.get("heartbeat")
        if isinstance(previous, HeartbeatState) and (
            previous.mode != hb.mode or previous.armed != hb.armed
        ):
            state = "armed" if hb.armed else "disarmed"
            log.info("vehicle %s -> %s, %s", previous.mode.name, hb.mode.name, state)

    def snapshot(self) -> TelemetrySnapshot:
        """The latest sample of every kind."""
        return TelemetrySnapshot(**{k: self._latest.get(k) for k in _SNAPSHOT_SLOTS})  # type: ignore[arg-type]

    def status_texts(self) -> tuple[StatusText, ...]:
        """The last (up to 50) STATUSTEXTs, oldest first."""
        return tuple(self._status_texts)


_SNAPSHOT_SLOTS = (
    "heartbeat",
    "attitude",
    "local_position",
    "extended_sys_state",
    "battery",
    "estimator_status",
    "global_origin",
    "status_text",
)
