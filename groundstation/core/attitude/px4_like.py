"""A PX4-like cascaded attitude controller: quaternion angle P -> body-rate PID -> torque.

As PX4's mc_att_control / mc_rate_control: the attitude error is the vector part of
q_err = q^-1 q_sp (shortest way), scaled by per-axis P gains (yaw weighted lower) into a body-rate
setpoint, clipped to the rate limits; the rate loop is PID with the D term on the measured rate
(no derivative kick), integrator clamped, and an output scaled by J so the gains are in 1/s
(PX4's gains are in normalized torque; ours are physical so they do not depend on the motors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.attitude.base import Quat, Vec3
from groundstation.core.params import VehicleParams
from groundstation.core.signals import FloatArray
from groundstation.errors import ControllerConfigError


@dataclass(frozen=True)
class Px4AttitudeConfig:
    """Gains and limits of the PX4-like attitude loop (defaults stable at 250-500 Hz)."""

    rate_hz: float = 300.0
    """Loop rate, Hz (PX4 runs its rate loop at 250 Hz or more)."""
    angle_p: Vec3 = (9.0, 9.0, 4.0)
    """Attitude P gains (roll, pitch, yaw), (rad/s) per rad (PX4 MC_ROLL_P et al.)."""
    rate_p: Vec3 = (45.0, 45.0, 20.0)
    """Rate P gains, 1/s (torque = J * gain * rate error)."""
    rate_i: Vec3 = (20.0, 20.0, 10.0)
    """Rate I gains, 1/s^2."""
    rate_d: Vec3 = (0.2, 0.2, 0.0)
    """Rate D gains, dimensionless (on the measured rate)."""
    integrator_limit: Vec3 = (2.0, 2.0, 2.0)
    """Clamp of the rate integrators, rad/s^2 equivalent."""
    max_rate_radps: Vec3 = (3.8, 3.8, 1.5)
    """Body-rate setpoint limits, rad/s (PX4 MC_*RATE_MAX ~ 220 deg/s)."""
    max_torque_nm: Vec3 | None = None
    """Torque clamp per body axis, N m; None = the airframe's (``VehicleParams.max_torque_nm``),
    which is what the motors can give. The rate gains are scaled by J already, so the clamp is
    the only airframe-specific value of this loop."""

    def torque_limit_nm(self, params: VehicleParams) -> Vec3:
        """The clamp this loop applies on the airframe ``params``, N m per body axis."""
        return self.max_torque_nm if self.max_torque_nm is not None else params.max_torque_nm

    def validate(self) -> None:
        """Raise ControllerConfigError for a non-physical setting."""
        if self.rate_hz <= 0.0:
            raise ControllerConfigError(f"px4 attitude: rate_hz = {self.rate_hz}: must be > 0")
        for name in ("angle_p", "rate_p", "rate_i", "rate_d", "max_rate_radps", "max_torque_nm"):
            v = getattr(self, name)
            if v is not None and any(c < 0.0 for c in v):
                raise ControllerConfigError(f"px4 attitude: {name} = {v}: must be >= 0")


GAINS_SIZE = 25
"""Packed gains: angle_p (0:3), rate_p (3:6), rate_i (6:9), rate_d (9:12), integrator_limit
(12:15), max_rate (15:18), max_torque (18:21), J (21:24), period (24)."""

STATE_SIZE = 7
"""Loop state: rate integrators (0:3), previous body rate (3:6), previous-rate-valid flag (6)."""


def pack_gains(config: Px4AttitudeConfig, params: VehicleParams) -> FloatArray:
    """The flat gain array :func:`attitude_step` reads."""
    return np.array(
        [
            *config.angle_p,
            *config.rate_p,
            *config.rate_i,
            *config.rate_d,
            *config.integrator_limit,
            *config.max_rate_radps,
            *config.torque_limit_nm(params),
            *params.inertia_kgm2,
            1.0 / config.rate_hz,
        ]
    )


def attitude_step(
    x: FloatArray, q_sp: FloatArray, g: FloatArray, s: FloatArray, out: FloatArray
) -> None:
    """One period of the loop: torque (body FLU, N m) into ``out``.

    ``x`` is the vehicle state array (q_world_body at 6:10, w_body at 10:13, see core/model.py),
    ``q_sp`` the setpoint (w, x, y, z), ``g`` from :func:`pack_gains`, ``s`` the loop state
    (updated in place). Array-based and loop-free so numba compiles it into the vehicle kernel.
    """
    w, qx, qy, qz = x[6], x[7], x[8], x[9]
    sw, sx, sy, sz = q_sp[0], q_sp[1], q_sp[2], q_sp[3]
    # q_err = conj(q) * q_sp: the rotation from the current body to the desired body.
    ew = w * sw + qx * sx + qy * sy + qz * sz
    ex = w * sx - qx * sw - qy * sz + qz * sy
    ey = w * sy + qx * sz - qy * sw - qz * sx
    ez = w * sz - qx * sy + qy * sx - qz * sw
    sgn = 2.0 if ew >= 0.0 else -2.0
    dt = g[24]
    for k in range(3):
        e_att = ex if k == 0 else (ey if k == 1 else ez)
        rate_sp = min(max(g[k] * sgn * e_att, -g[15 + k]), g[15 + k])
        wk = x[10 + k]
        prev = s[3 + k] if s[6] > 0.0 else wk
        err = rate_sp - wk
        s[k] = min(max(s[k] + g[6 + k] * err * dt, -g[12 + k]), g[12 + k])
        acc = g[3 + k] * err + s[k] - g[9 + k] * (wk - prev) / dt
        out[k] = min(max(g[21 + k] * acc, -g[18 + k]), g[18 + k])
        s[3 + k] = wk
    s[6] = 1.0


class Px4LikeAttitude:
    """Implements :class:`groundstation.core.attitude.base.AttitudeController`.

    The simulated vehicle runs :func:`attitude_step` compiled inside its physics kernel (see
    ``compiled_arrays``); :meth:`update` runs the same function uncompiled, for other callers.
    """

    name = "px4"

    def __init__(self, config: Px4AttitudeConfig, params: VehicleParams) -> None:
        config.validate()
        self.rate_hz = config.rate_hz
        self._gains = pack_gains(config, params)
        self._state = np.zeros(STATE_SIZE)
        self._x = np.zeros(13)
        self._q_sp = np.zeros(4)
        self._out = np.zeros(3)

    def compiled_arrays(self) -> tuple[FloatArray, FloatArray]:
        """(gains, state) for the vehicle's compiled kernel; the state is shared, not copied."""
        return self._gains, self._state

    def reset(self) -> None:
        """Zero the integrators and forget the previous rate."""
        self._state[:] = 0.0

    def update(
        self, t_s: float, q_world_body: Quat, w_body_radps: Vec3, q_world_body_sp: Quat
    ) -> Vec3:
        """Body torque (FLU, N m) for one period."""
        self._x[6:10] = q_world_body
        self._x[10:13] = w_body_radps
        self._q_sp[:] = q_world_body_sp
        attitude_step(self._x, self._q_sp, self._gains, self._state, self._out)
        return (float(self._out[0]), float(self._out[1]), float(self._out[2]))
