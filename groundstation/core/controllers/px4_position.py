"""PX4's multicopter position control (the ``px4`` baseline, and the mock's hold, take-off and
land): P on position, PI on velocity, a tilt-limited thrust vector, after PX4 v1.15's
``src/modules/mc_pos_control/PositionControl/PositionControl.cpp`` and ``ControlMath.cpp``.

One implementation for every driver: the mock PX4 flies it on its EKF2-like estimate at its
loop rate, the fast sim at :data:`PX4_POSITION_RATE_HZ` on the same estimate
(``core/ekf2.py``), replay re-runs it open loop on a log's estimates.

Per axis i (world ENU, gravity g along -z)::

    v_sp_i = P_i (p_sp_i - p_i) + v_ff_i           (position axis given; else v_ff_i)
    a_sp_i = P_v,i (v_sp_i - v_i) + I_v,i int(v_sp_i - v_i) dt + a_ff_i
    T = (a_sp_x, a_sp_y, a_sp_z + g) with |T_xy| <= T_z tan(MPC_TILTMAX_AIR)
    thrust = MPC_THR_HOVER |T| / g, clipped to [MPC_THR_MIN, MPC_THR_MAX]; body z = T / |T|
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np

from groundstation.core.controllers.base import ControlDiagnostics, ControlOutput
from groundstation.core.missions import Reference
from groundstation.core.params import GRAVITY_MPS2, VehicleParams
from groundstation.core.pipeline import TickResult
from groundstation.core.rotations import Quat, Vec3, as_vec3, rows_to_quat
from groundstation.core.signals import AttitudeSetpoint, Estimate, Preview
from groundstation.core.vehicle import VehicleCommand

PX4_POSITION_RATE_HZ = 50.0
"""Rate of PX4's position control, Hz: MulticopterPositionControl::init() limits its
vehicle_local_position callback to every other update (SCHEDULE_INTERVAL_US = 20 ms)."""

MPC_DEFAULTS: Mapping[str, float] = MappingProxyType(
    {
        "MPC_XY_P": 0.95,
        "MPC_Z_P": 1.0,
        "MPC_XY_VEL_P_ACC": 1.8,
        "MPC_XY_VEL_I_ACC": 0.4,
        "MPC_Z_VEL_P_ACC": 4.0,
        "MPC_Z_VEL_I_ACC": 2.0,
        "MPC_XY_VEL_MAX": 3.0,
        "MPC_Z_VEL_MAX_UP": 1.5,
        "MPC_Z_VEL_MAX_DN": 1.0,
        "MPC_TILTMAX_AIR": 35.0,
        "MPC_THR_HOVER": 0.5,
        "MPC_THR_MIN": 0.08,
        "MPC_THR_MAX": 1.0,
    }
)
"""PX4 v1.15's defaults of the MPC_* parameters the cascade reads
(``src/modules/mc_pos_control/multicopter_*_control_params.c``); MPC_TILTMAX_AIR in degrees."""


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


def gains_from_params(param: Callable[[str], float | int]) -> PositionGains:
    """The gains from PX4's MPC_* parameters (``param(name)`` reads one)."""

    def f(name: str) -> float:
        return float(param(name))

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


def default_gains(hover_throttle: float) -> PositionGains:
    """PX4's default gains (:data:`MPC_DEFAULTS`) with MPC_THR_HOVER set to the airframe's
    hover throttle (a lab calibrates it, as the mock sets it from its airframe)."""
    return replace(gains_from_params(MPC_DEFAULTS.__getitem__), thr_hover=hover_throttle)


def body_z_to_attitude(z_b: Vec3, yaw_rad: float) -> Quat:
    """Attitude whose body z is ``z_b`` (unit, world ENU) and whose heading is ``yaw_rad``.

    PX4's bodyzToAttitude in ENU/FLU: x_b = y_c x z_b with y_c the heading's left axis.
    """
    # Plain floats: this runs at PX4's rate in the fast sim, where numpy's small-array calls
    # cost more than the arithmetic.
    zx, zy, zz = (float(c) for c in z_b)
    yx, yy = -math.sin(yaw_rad), math.cos(yaw_rad)
    # x = y_c x z with y_c = (yx, yy, 0)
    xx, xy, xz = yy * zz, -yx * zz, yx * zy - yy * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if n < 1e-06:
        xx, xy, xz = math.cos(yaw_rad), math.sin(yaw_rad), 0.0
    else:
        xx, xy, xz = xx / n, xy / n, xz / n
    # y = z x x
    bx, by, bz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return rows_to_quat((xx, bx, zx), (xy, by, zy), (xz, bz, zz))


class Px4PositionControl:
    """PX4's cascade: P on position -> velocity setpoint -> PI on velocity -> acceleration ->
    tilt-limited thrust vector -> (attitude, normalized thrust), per axis as PX4 does.

    Setpoint components may be NaN: a NaN position axis is velocity-controlled (or, if the
    velocity is NaN too, acceleration-only), as in PX4's PositionControl.
    """

    def __init__(self) -> None:
        self._integral = [0.0, 0.0, 0.0]
        self._acc_sp: Vec3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """Zero the velocity integrators."""
        self._integral = [0.0, 0.0, 0.0]

    @property
    def acceleration_sp_world_mps2(self) -> Vec3:
        """The last step's acceleration setpoint after the tilt limit, gravity excluded (world
        ENU, m/s^2): what the thrust vector asks of the vehicle beyond hovering."""
        return self._acc_sp

    def update(
        self,
        dt_s: float,
        state_p_world_m: Vec3,
        state_v_world_mps: Vec3,
        p_sp_world_m: Vec3,
        v_ff_world_mps: Vec3,
        a_ff_world_mps2: Vec3,
        yaw_sp_rad: float,
        gains: PositionGains,
    ) -> VehicleCommand:
        """One step on the estimate (``state_*``, world ENU) over ``dt_s`` since the last: the
        attitude setpoint and normalized thrust for the vehicle's attitude loop."""
        g = gains
        pos_p = (g.xy_p, g.xy_p, g.z_p)
        vel_p = (g.xy_vel_p, g.xy_vel_p, g.z_vel_p)
        vel_i = (g.xy_vel_i, g.xy_vel_i, g.z_vel_i)
        vel_sp = [math.nan, math.nan, math.nan]
        for i in range(3):
            if math.isfinite(p_sp_world_m[i]):
                ff = v_ff_world_mps[i] if math.isfinite(v_ff_world_mps[i]) else 0.0
                vel_sp[i] = pos_p[i] * (p_sp_world_m[i] - state_p_world_m[i]) + ff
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
                err[i] = vel_sp[i] - state_v_world_mps[i]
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
        self._acc_sp = (ax, ay, az - GRAVITY_MPS2)
        q = body_z_to_attitude((ax / norm, ay / norm, az / norm), yaw_sp_rad)
        return VehicleCommand(q_world_body_sp=q, thrust_normalized=thrust)


def px4_tick_result(
    t_s: float,
    estimate: Estimate,
    preview: Preview,
    cascade: Px4PositionControl,
    command: VehicleCommand,
    params: VehicleParams,
    extra: Mapping[str, float] | None = None,
) -> TickResult:
    """A tick of the ``px4`` baseline as every driver logs it (``core/tick_record.py``): the
    ground station's estimate and the reference it sent, PX4's acceleration setpoint (gravity
    excluded) as the desired acceleration, PX4's attitude and thrust as the setpoint; status
    "px4", no nominal plan or tube."""
    a = cascade.acceleration_sp_world_mps2
    output = ControlOutput(
        a_world_mps2=np.array(a, dtype=float),
        diagnostics=ControlDiagnostics(status="px4", extra=dict(extra or {})),
    )
    setpoint = AttitudeSetpoint(
        t_s,
        np.array(command.q_world_body_sp, dtype=float),
        params.normalized_to_thrust_n(command.thrust_normalized),
    )
    return TickResult(estimate=estimate, preview=preview, output=output, setpoint=setpoint)


class Px4OnEstimate:
    """PX4's cascade (the ``px4`` baseline) stepped on the ground station's estimate, not
    EKF2's: the reference at the step as its position target (with the reference's velocity,
    acceleration and yaw), over the time since the last step (one period at the first),
    integrators carried from step to step. The library pipeline and replay both fly it so."""

    def __init__(self, params: VehicleParams, reference: Reference, period_s: float) -> None:
        self.params = params
        self.gains = default_gains(params.hover_throttle)
        self.cascade = Px4PositionControl()
        self._reference = reference
        self._period_s = period_s
        self._last_t_s: float | None = None

    def reset(self) -> None:
        """Zero the integrators; the next step is over one period."""
        self.cascade.reset()
        self._last_t_s = None

    def tick(self, t_s: float, estimate: Estimate, mission_t_s: float) -> TickResult:
        """The tick at ``t_s`` on the reference at ``mission_t_s`` (``px4_tick_result``)."""
        preview = self._reference.preview(mission_t_s, self._period_s, 0)
        r = preview.now
        dt = self._period_s if self._last_t_s is None else max(0.0, t_s - self._last_t_s)
        self._last_t_s = t_s
        command = self.cascade.update(
            dt,
            as_vec3(estimate.p_world_m),
            as_vec3(estimate.v_world_mps),
            as_vec3(r.p_world_m),
            as_vec3(r.v_world_mps),
            as_vec3(r.a_world_mps2),
            r.yaw_rad,
            self.gains,
        )
        return px4_tick_result(t_s, estimate, preview, self.cascade, command, self.params)
