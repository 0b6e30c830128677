"""The vehicle side's codec: pymavlink message <-> the dataclasses of ``vehicle_messages.py``.

NED/FRD conversions, MAVLink scalings (mm, cm/s, 1e-7 deg, cdeg) and the type masks happen only
here; COMMAND_INT in a global frame carries x, y in deg like PX4's receiver makes of it
(``src/modules/mavlink/mavlink_receiver.cpp``, ``handle_message_command_int``).
"""

from __future__ import annotations

import math
from typing import Any

from groundstation.core.rotations import Quat, Vec3, euler_to_quat, quat_rotate, quat_to_euler
from groundstation.edges.mavlink.frames import (
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    q_enu_flu_to_ned_frd,
    q_ned_frd_to_enu_flu,
)
from groundstation.edges.mavlink.vehicle_messages import (
    FRAME_LOCAL_FRD,
    FRAME_LOCAL_NED,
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
    Inbound,
    LocalPositionOut,
    Outbound,
    ParamRequestListIn,
    ParamRequestReadIn,
    ParamSetIn,
    ParamValueOut,
    PingIn,
    PingOut,
    PositionTargetIn,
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
    COVARIANCE_DIAGONAL,
    EstimatorType,
    GlobalOrigin,
    pack_param_value,
    unpack_param_value,
)
from groundstation.edges.mavlink.wire import dialect as mavlink2

NAN = float("nan")


def _odometry_velocity(msg: Any, q_ned_frd: Quat | None) -> Vec3 | None:
    """ODOMETRY's velocity in world ENU, as PX4's handle_message_odometry reads its frames:
    child_frame_id BODY_FRD (rotated by the message's attitude) or LOCAL_NED/FRD; None if NaN
    or in another frame."""
    v = (float(msg.vx), float(msg.vy), float(msg.vz))
    if not _finite(*v):
        return None
    if msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
        if q_ned_frd is None:
            return None
        return ned_to_enu(quat_rotate(q_ned_frd, v))
    if msg.child_frame_id in (FRAME_LOCAL_NED, FRAME_LOCAL_FRD):
        return ned_to_enu(v)
    return None


def _largest_std(covariance: Any, first_state: int) -> float | None:
    """sqrt of the largest of three diagonal variances (states first_state..+2) of a 21-float
    MAVLink covariance; None when unknown (NaN first element, or a non-finite or negative one)."""
    cov = list(covariance)
    if len(cov) != 21 or not math.isfinite(cov[0]):
        return None
    var = [float(cov[i]) for i in COVARIANCE_DIAGONAL[first_state : first_state + 3]]
    if not all(math.isfinite(x) and x >= 0.0 for x in var):
        return None
    return math.sqrt(max(var))


_GLOBAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _unit_quat(q: Any) -> Quat | None:
    """A (w, x, y, z) from the wire, normalized; None if not finite or far from unit norm."""
    w, x, y, z = (float(c) for c in q)
    if not _finite(w, x, y, z):
        return None
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(n - 1.0) > 1e-2:
        return None
    return (w / n, x / n, y / n, z / n)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def _masked(values: tuple[float, float, float], mask: int, bits: tuple[int, int, int]) -> Vec3:
    return (
        NAN if mask & bits[0] else values[0],
        NAN if mask & bits[1] else values[1],
        NAN if mask & bits[2] else values[2],
    )


def decode(msg: Any) -> Inbound | None:
    """A pymavlink message -> our dataclass; None for BAD_DATA (the caller counts it)."""
    name = msg.get_type()
    if name == "BAD_DATA":
        return None
    if name == "HEARTBEAT":
        return HeartbeatIn(
            msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status
        )
    if name == "COMMAND_LONG":
        return CommandIn(
            command=msg.command,
            params=(
                float(msg.param1),
                float(msg.param2),
                float(msg.param3),
                float(msg.param4),
                float(msg.param5),
                float(msg.param6),
                float(msg.param7),
            ),
            target_system=msg.target_system,
            target_component=msg.target_component,
            confirmation=msg.confirmation,
            frame=None,
        )
    if name == "COMMAND_INT":
        scale = 1e-7 if msg.frame in _GLOBAL_FRAMES else 1.0
        return CommandIn(
            command=msg.command,
            params=(
                float(msg.param1),
                float(msg.param2),
                float(msg.param3),
                float(msg.param4),
                msg.x * scale,
                msg.y * scale,
                float(msg.z),
            ),
            target_system=msg.target_system,
            target_component=msg.target_component,
            confirmation=0,
            frame=msg.frame,
        )
    if name == "SET_GPS_GLOBAL_ORIGIN":
        return SetGlobalOriginIn(
            msg.target_system, GlobalOrigin.from_wire(msg.latitude, msg.longitude, msg.altitude)
        )
    if name == "ODOMETRY":
        q_ned_frd = _unit_quat(msg.q)
        return VisionPoseIn(
            source="odometry",
            t_source_s=msg.time_usec * 1e-6,
            p_vision_m=ned_to_enu((float(msg.x), float(msg.y), float(msg.z))),
            q_world_body=None if q_ned_frd is None else q_ned_frd_to_enu_flu(q_ned_frd),
            estimator_type=msg.estimator_type,
            frame_supported=msg.frame_id in (FRAME_LOCAL_NED, FRAME_LOCAL_FRD),
            v_world_mps=_odometry_velocity(msg, q_ned_frd),
            position_std_m=_largest_std(msg.pose_covariance, 0),
            velocity_std_mps=_largest_std(msg.velocity_covariance, 0),
        )
    if name == "VISION_POSITION_ESTIMATE":
        q: Quat | None = None
        if _finite(msg.roll, msg.pitch, msg.yaw):
            e = euler_to_quat(float(msg.roll), float(msg.pitch), float(msg.yaw))
            q = q_ned_frd_to_enu_flu((float(e[0]), float(e[1]), float(e[2]), float(e[3])))
        return VisionPoseIn(
            source="vision_position_estimate",
            t_source_s=msg.usec * 1e-6,
            p_vision_m=ned_to_enu((float(msg.x), float(msg.y), float(msg.z))),
            q_world_body=q,
            estimator_type=EstimatorType.VISION,
            frame_supported=True,
        )
    if name == "SET_ATTITUDE_TARGET":
        mask = msg.type_mask
        q_sp = None
        if not mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            q_frd = _unit_quat(msg.q)
            q_sp = None if q_frd is None else q_ned_frd_to_enu_flu(q_frd)
        rate_bits = (
            mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
        )
        w: Vec3 | None = None
        if (mask & rate_bits) != rate_bits:
            rates = _masked(
                (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)),
                mask,
                (
                    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                ),
            )
            w = frd_to_flu(rates)
        thrust: float | None = None
        if not mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and _finite(msg.thrust):
            thrust = float(msg.thrust)
        return AttitudeTargetIn(
            msg.target_system, msg.target_component, msg.time_boot_ms * 1e-3, mask, q_sp, w, thrust
        )
    if name == "SET_POSITION_TARGET_LOCAL_NED":
        mask = msg.type_mask
        p = _masked(
            (float(msg.x), float(msg.y), float(msg.z)),
            mask,
            (
                mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE,
                mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE,
            ),
        )
        v = _masked(
            (float(msg.vx), float(msg.vy), float(msg.vz)),
            mask,
            (
                mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE,
                mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
            ),
        )
        a: Vec3 = (NAN, NAN, NAN)
        if not mask & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET:
            a = _masked(
                (float(msg.afx), float(msg.afy), float(msg.afz)),
                mask,
                (
                    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE,
                    mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE,
                    mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
                ),
            )
        yaw = NAN
        if not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE and _finite(msg.yaw):
            # NED heading (from north, clockwise) -> ENU yaw (from east, counter-clockwise).
            yaw = math.atan2(math.cos(msg.yaw), math.sin(msg.yaw))
        yaw_rate = NAN
        if not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE and _finite(msg.yaw_rate):
            yaw_rate = -float(msg.yaw_rate)
        return PositionTargetIn(
            target_system=msg.target_system,
            target_component=msg.target_component,
            t_boot_s=msg.time_boot_ms * 1e-3,
            frame=msg.coordinate_frame,
            type_mask=mask,
            p_local_m=ned_to_enu(p),
            v_world_mps=ned_to_enu(v),
            a_world_mps2=ned_to_enu(a),
            yaw_rad=yaw,
            yaw_rate_radps=yaw_rate,
        )
    if name == "PARAM_REQUEST_LIST":
        return ParamRequestListIn(msg.target_system, msg.target_component)
    if name == "PARAM_REQUEST_READ":
        return ParamRequestReadIn(
            msg.target_system, msg.target_component, _param_name(msg.param_id), msg.param_index
        )
    if name == "PARAM_SET":
        return ParamSetIn(
            msg.target_system,
            msg.target_component,
            _param_name(msg.param_id),
            unpack_param_value(float(msg.param_value), msg.param_type),
            msg.param_type,
            float(msg.param_value),
        )
    if name == "TIMESYNC":
        return TimesyncIn(int(msg.tc1), int(msg.ts1))
    if name == "PING":
        return PingIn(int(msg.time_usec), int(msg.seq), msg.target_system, msg.target_component)
    if name == "SET_MODE":
        return SetModeIn(msg.target_system, msg.base_mode, msg.custom_mode)
    return UnhandledIn(str(name))


def _ms(t_s: float) -> int:
    return round(t_s * 1e3) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return max(0, round(t_s * 1e6))


def _e7(deg: float) -> int:
    return round(deg * 1e7)


def _mm(m: float) -> int:
    return round(m * 1e3)


def _cm_s(mps: float) -> int:
    return max(-32768, min(32767, round(mps * 100.0)))


def _heading_cdeg(yaw_enu_rad: float) -> int:
    hdg = math.degrees(math.pi / 2.0 - yaw_enu_rad) % 360.0
    return round(hdg * 100.0) % 36000


_SENSORS_ALWAYS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
)
_SENSOR_EV = mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
_SENSOR_MOTORS = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


def encode(out: Outbound, mav: Any) -> Any:
    """Our outbound dataclass -> a pymavlink message built on ``mav`` (a dialect MAVLink)."""
    if isinstance(out, HeartbeatOut):
        return mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_PX4,
            out.base_mode,
            out.custom_mode,
            int(out.system_status),
        )
    if isinstance(out, CommandAckOut):
        return mav.command_ack_encode(
            out.command,
            int(out.result),
            target_system=out.target_system,
            target_component=out.target_component,
        )
    if isinstance(out, AttitudeQuaternionOut):
        q = q_enu_flu_to_ned_frd(out.q_world_body)
        w = flu_to_frd(out.w_body_radps)
        return mav.attitude_quaternion_encode(_ms(out.t_boot_s), *q, *w)
    if isinstance(out, AttitudeOut):
        roll, pitch, yaw = quat_to_euler(q_enu_flu_to_ned_frd(out.q_world_body))
        w = flu_to_frd(out.w_body_radps)
        return mav.attitude_encode(_ms(out.t_boot_s), roll, pitch, yaw, *w)
    if isinstance(out, LocalPositionOut):
        return mav.local_position_ned_encode(
            _ms(out.t_boot_s), *enu_to_ned(out.p_local_m), *enu_to_ned(out.v_world_mps)
        )
    if isinstance(out, GlobalPositionOut):
        vn, ve, vd = enu_to_ned(out.v_world_mps)
        return mav.global_position_int_encode(
            _ms(out.t_boot_s),
            _e7(out.lat_deg),
            _e7(out.lon_deg),
            _mm(out.alt_amsl_m),
            _mm(out.relative_alt_m),
            _cm_s(vn),
            _cm_s(ve),
            _cm_s(vd),
            _heading_cdeg(out.yaw_rad),
        )
    if isinstance(out, AltitudeOut):
        return mav.altitude_encode(
            _us(out.t_boot_s),
            out.local_m,
            out.amsl_m,
            out.local_m,
            out.relative_m,
            NAN,
            out.bottom_clearance_m,
        )
    if isinstance(out, ExtendedSysStateOut):
        return mav.extended_sys_state_encode(
            mavlink2.MAV_VTOL_STATE_UNDEFINED, int(out.landed_state)
        )
    if isinstance(out, SysStatusOut):
        present = _SENSORS_ALWAYS | _SENSOR_EV | _SENSOR_MOTORS
        enabled = _SENSORS_ALWAYS | _SENSOR_EV | (_SENSOR_MOTORS if out.armed else 0)
        health = _SENSORS_ALWAYS | _SENSOR_MOTORS | (_SENSOR_EV if out.ev_fused else 0)
        return mav.sys_status_encode(
            present,
            enabled,
            health,
            100,
            round(out.voltage_v * 1e3),
            round(out.current_a * 100.0),
            round(100.0 * min(1.0, max(0.0, out.remaining_fraction))),
            0,
            0,
            0,
            0,
            0,
            0,
        )
    if isinstance(out, BatteryStatusOut):
        # Cell voltages unknown: MAVLink puts the pack voltage into the first cell, rest unused.
        cells = [min(65534, round(out.voltage_v * 1e3))] + [65535] * 9
        return mav.battery_status_encode(
            0,
            mavlink2.MAV_BATTERY_FUNCTION_ALL,
            mavlink2.MAV_BATTERY_TYPE_LIPO,
            32767,
            cells,
            round(out.current_a * 100.0),
            round(out.consumed_mah),
            -1,
            round(100.0 * min(1.0, max(0.0, out.remaining_fraction))),
        )
    if isinstance(out, EstimatorStatusOut):
        flags = 0
        if out.attitude_ok:
            flags |= mavlink2.ESTIMATOR_ATTITUDE
        if out.velocity_ok:
            flags |= mavlink2.ESTIMATOR_VELOCITY_HORIZ | mavlink2.ESTIMATOR_VELOCITY_VERT
        if out.pos_horiz_rel_ok:
            flags |= mavlink2.ESTIMATOR_POS_HORIZ_REL | mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL
        if out.pos_horiz_abs_ok:
            flags |= mavlink2.ESTIMATOR_POS_HORIZ_ABS | mavlink2.ESTIMATOR_PRED_POS_HORIZ_ABS
        if out.pos_vert_ok:
            flags |= mavlink2.ESTIMATOR_POS_VERT_ABS
        return mav.estimator_status_encode(
            _us(out.t_boot_s),
            flags,
            0.0,
            out.pos_test_ratio,
            out.pos_test_ratio,
            0.0,
            0.0,
            0.0,
            out.pos_horiz_accuracy_m,
            out.pos_vert_accuracy_m,
        )
    if isinstance(out, HomePositionOut):
        x, y, z = enu_to_ned(out.p_local_m)
        return mav.home_position_encode(
            _e7(out.lat_deg),
            _e7(out.lon_deg),
            _mm(out.alt_amsl_m),
            x,
            y,
            z,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            time_usec=_us(out.t_boot_s),
        )
    if isinstance(out, GpsGlobalOriginOut):
        return mav.gps_global_origin_encode(*out.origin.to_wire(), time_usec=_us(out.t_boot_s))
    if isinstance(out, ParamValueOut):
        return mav.param_value_encode(
            out.param_id.encode("ascii"),
            pack_param_value(out.value, int(out.param_type)),
            int(out.param_type),
            out.param_count,
            out.param_index,
        )
    if isinstance(out, AutopilotVersionOut):
        major, minor, patch = out.flight_sw_version
        # PX4 packs major.minor.patch.type; type 255 = FIRMWARE_VERSION_TYPE_OFFICIAL.
        version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF
        return mav.autopilot_version_encode(
            out.capabilities,
            version,
            version,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            out.uid,
        )
    if isinstance(out, TimesyncOut):
        return mav.timesync_encode(out.tc1_ns, out.ts1_ns)
    if isinstance(out, PingOut):
        return mav.ping_encode(out.time_usec, out.seq, out.target_system, out.target_component)
    if isinstance(out, StatusTextOut):
        return mav.statustext_encode(int(out.severity), out.text[:50].encode("ascii", "replace"))
    raise TypeError(f"not an outbound MAVLink dataclass: {type(out).__name__}")
