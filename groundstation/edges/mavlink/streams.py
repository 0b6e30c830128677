"""The ground station's streamed messages, built in PX4's frames: external vision (ODOMETRY) and
offboard setpoints (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED).

Inputs are ENU/FLU and SI; NED/FRD and the type masks exist only here. Builders take the
encoder (``mav``, a dialect MAVLink) and return a message; they never send.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.core.rotations import quat_conj, quat_rotate, wrap_pi
from groundstation.core.signals import PoseSample
from groundstation.edges.mavlink import frames
from groundstation.edges.mavlink.link_config import VisionConfig
from groundstation.edges.mavlink.wire import COVARIANCE_DIAGONAL, EstimatorType
from groundstation.edges.mavlink.wire import dialect as mavlink2

ArrayLike = npt.ArrayLike

_ATTITUDE_TYPE_MASK = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
"""SET_ATTITUDE_TARGET: attitude and thrust used, body rates ignored (= 7)."""
_VEL_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_ACC_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_YAW_RATE_IGNORE = mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_EV_MIN_INTERVAL_FRACTION = 0.95
"""Two forwarded poses are at least 0.95 / rate_hz apart in source time (5 % for stamp jitter)."""


class VisionSkip(Enum):
    """Why a pose was not forwarded."""

    STALE = "stale"
    """Already sent, older than the last sent, or older than max_age_s."""
    RATE_LIMITED = "rate_limited"
    """The last one sent was too recent."""
    INVALID = "invalid"
    """Not finite, or the quaternion not unit."""


def time_usec(t_s: float) -> int:
    """A link-clock time as a MAVLink ``time_usec`` (0 would read as "no timestamp")."""
    return max(1, round(t_s * 1e6))


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading about ENU z (0 = east, counter-clockwise) -> about NED z (0 = north, clockwise)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


def thrust_to_normalized(
    thrust_n: float, thrust_n_to_normalized: Callable[[float], float]
) -> float:
    """Collective thrust (N) -> PX4's normalized thrust via the calibration, checked to [0, 1]."""
    u = float(thrust_n_to_normalized(float(thrust_n)))
    if not (math.isfinite(u) and 0.0 <= u <= 1.0):
        raise ValueError(f"thrust {thrust_n!r} N maps to {u!r}: not a normalized thrust in [0, 1]")
    return u


class VisionForwarder:
    """Turns mocap poses into ODOMETRY (estimator_type VISION, NED/FRD), rate-limited."""

    def __init__(self, config: VisionConfig) -> None:
        self._c = config
        self._last_t_s: float | None = None

    def message(
        self,
        mav: Any,
        pose: PoseSample,
        v_world_mps: ArrayLike | None,
        now_s: float,
        velocity_std_mps: float | None = None,
    ) -> Any | VisionSkip:
        """The ODOMETRY for ``pose`` at link time ``now_s`` (recorded as sent), or why not.

        Frames as PX4 reads them (``mavlink_receiver.cpp``, ``handle_message_odometry``):
        position and attitude in ``frame_id`` (MAV_FRAME_LOCAL_FRD or LOCAL_NED), velocity in
        ``child_frame_id`` MAV_FRAME_BODY_FRD. ``v_world_mps`` (ENU), if given, goes out in body
        FRD; otherwise velocity is NaN. Covariances are the 21-float upper triangles (row-major,
        states x, y, z, roll, pitch, yaw and vx, vy, vz, rates) with the per-axis variances on the
        diagonal: position and attitude from the config, velocity ``velocity_std_mps`` (or the
        config's); an unknown block is NaN (first element NaN = the whole matrix unknown).
        The velocity variance is per axis and equal on all three, so it holds in body FRD too.
        """
        vc = self._c
        last = self._last_t_s
        if (last is not None and pose.t_s <= last) or now_s - pose.t_s > vc.max_age_s:
            return VisionSkip.STALE
        if last is not None and pose.t_s - last < _EV_MIN_INTERVAL_FRACTION / vc.rate_hz:
            return VisionSkip.RATE_LIMITED
        p = np.asarray(pose.p_world_m, dtype=float).reshape(3)
        q = np.asarray(pose.q_world_body, dtype=float).reshape(4)
        v = None if v_world_mps is None else np.asarray(v_world_mps, dtype=float).reshape(3)
        if (
            not (np.all(np.isfinite(p)) and np.all(np.isfinite(q)))
            or abs(float(np.linalg.norm(q)) - 1.0) > 1e-3
            or (v is not None and not np.all(np.isfinite(v)))
        ):
            return VisionSkip.INVALID
        q_ned_frd = frames.q_enu_flu_to_ned_frd(_quat(q / np.linalg.norm(q)))
        if v is None:
            v_frd: frames.Vec3 = (math.nan, math.nan, math.nan)
        else:
            v_frd = quat_rotate(quat_conj(q_ned_frd), frames.enu_to_ned(_vec3(v)))
        frame_id = (
            mavlink2.MAV_FRAME_LOCAL_NED if vc.pose_frame == "ned" else mavlink2.MAV_FRAME_LOCAL_FRD
        )
        self._last_t_s = pose.t_s
        return mav.odometry_encode(
            time_usec(pose.t_s),
            frame_id,
            mavlink2.MAV_FRAME_BODY_FRD,
            *frames.enu_to_ned(_vec3(p)),
            list(q_ned_frd),
            *v_frd,
            math.nan,
            math.nan,
            math.nan,
            _covariance(vc.position_std_m, vc.angle_std_rad),
            _covariance(None if v is None else (velocity_std_mps or vc.velocity_std_mps), None),
            0,
            EstimatorType.VISION,
            vc.quality,
        )


def checked_attitude(q_world_body: ArrayLike, thrust_normalized: float) -> frames.Quat:
    """The attitude setpoint as a unit quaternion body FRD -> world NED; ValueError for a
    non-finite or non-unit quaternion or a thrust outside [0, 1] (never put on the wire)."""
    q = np.asarray(q_world_body, dtype=float).reshape(4)
    if not np.all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
        raise ValueError(f"attitude setpoint quaternion {q.tolist()}: must be finite and unit")
    if not (math.isfinite(thrust_normalized) and 0.0 <= thrust_normalized <= 1.0):
        raise ValueError(f"normalized thrust {thrust_normalized!r}: must be in [0, 1]")
    return frames.q_enu_flu_to_ned_frd(_quat(q / np.linalg.norm(q)))


def attitude_target(
    mav: Any,
    target: tuple[int, int],
    time_boot_ms: int,
    q_ned_frd: frames.Quat,
    thrust_normalized: float,
) -> Any:
    """SET_ATTITUDE_TARGET to ``target`` (sysid, compid): attitude and thrust, rates ignored."""
    return mav.set_attitude_target_encode(
        time_boot_ms & 0xFFFFFFFF,
        *target,
        _ATTITUDE_TYPE_MASK,
        list(q_ned_frd),
        0.0,
        0.0,
        0.0,
        float(thrust_normalized),
    )


def position_target(
    mav: Any,
    target: tuple[int, int],
    time_boot_ms: int,
    p_world_m: ArrayLike,
    yaw_rad: float,
    v_world_mps: ArrayLike | None = None,
    a_world_mps2: ArrayLike | None = None,
) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED: position (ENU, m), yaw (ENU, rad), optional velocity and
    acceleration feed-forward (ENU); None is flagged ignored, yaw rate always ignored.
    ValueError for non-finite input."""
    p = np.asarray(p_world_m, dtype=float).reshape(3)
    v = None if v_world_mps is None else np.asarray(v_world_mps, dtype=float).reshape(3)
    a = None if a_world_mps2 is None else np.asarray(a_world_mps2, dtype=float).reshape(3)
    for name, arr in (("position", p), ("velocity", v), ("acceleration", a)):
        if arr is not None and not np.all(np.isfinite(arr)):
            raise ValueError(f"position target {name} {arr.tolist()}: must be finite")
    if not math.isfinite(yaw_rad):
        raise ValueError(f"position target yaw {yaw_rad!r}: must be finite")
    mask = _YAW_RATE_IGNORE
    zero: frames.Vec3 = (0.0, 0.0, 0.0)
    mask |= _VEL_IGNORE if v is None else 0
    mask |= _ACC_IGNORE if a is None else 0
    return mav.set_position_target_local_ned_encode(
        time_boot_ms & 0xFFFFFFFF,
        *target,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mask,
        *frames.enu_to_ned(_vec3(p)),
        *(zero if v is None else frames.enu_to_ned(_vec3(v))),
        *(zero if a is None else frames.enu_to_ned(_vec3(a))),
        yaw_enu_to_ned(yaw_rad),
        0.0,
    )


def _covariance(std_a: float | None, std_b: float | None) -> list[float]:
    """A 6x6 upper-triangle covariance (21 floats) with diagonal std_a^2 on the first three states
    and std_b^2 on the last three (PX4 reads the diagonal only); NaN first element = unknown."""
    if std_a is None and std_b is None:
        return [math.nan] * 21
    cov = [0.0] * 21
    for i, idx in enumerate(COVARIANCE_DIAGONAL):
        std = std_a if i < 3 else std_b
        cov[idx] = math.nan if std is None else std * std
    return cov


def _quat(q: npt.NDArray[np.float64]) -> frames.Quat:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _vec3(v: npt.NDArray[np.float64]) -> frames.Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))
