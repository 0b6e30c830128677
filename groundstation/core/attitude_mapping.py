"""Desired acceleration -> (q_world_body, collective thrust in N), with tilt and thrust limits.

The position controllers output u, the acceleration of the per-axis model (gravity excluded).
The thrust vector the vehicle must produce is f = m (u + g e_z) (world ENU). Its direction is
body z; the heading fixes body x as PX4 does: y_c = (-sin psi, cos psi, 0),
x_b = y_c x z_b / |.|, y_b = z_b x x_b, so the Z-Y-X yaw of the setpoint is psi exactly.
If f tilts more than ``max_tilt_rad`` from vertical, its horizontal part is scaled down so the
tilt is exactly the limit (altitude keeps priority, as PX4 does); the thrust is |f| clipped to
[min_thrust_n, max_thrust_n].
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.core.params import GRAVITY_MPS2, VehicleParams
from groundstation.core.rotations import rows_to_quat
from groundstation.core.signals import AttitudeSetpoint, FloatArray


def map_acceleration(
    t_s: float, a_world_mps2: FloatArray, yaw_rad: float, params: VehicleParams
) -> AttitudeSetpoint:
    """The attitude setpoint that produces acceleration ``a_world_mps2`` at heading ``yaw_rad``."""
    m = params.mass_kg
    # Plain floats throughout: this runs on every control tick, and numpy's per-call overhead on
    # a 3-vector and a 3x3 matrix was most of its time (the products are the same doubles).
    ax, ay, az = np.asarray(a_world_mps2, dtype=float).tolist()
    fx, fy, fz = m * ax, m * ay, m * az
    fz += m * GRAVITY_MPS2
    # Never ask for a downward thrust vector: keep at least the minimum thrust upward.
    fz = max(fz, params.min_thrust_n * math.cos(params.max_tilt_rad))
    horiz = math.hypot(fx, fy)
    max_horiz = fz * math.tan(params.max_tilt_rad)
    if horiz > max_horiz:
        scale = max_horiz / horiz
        fx, fy = fx * scale, fy * scale
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    thrust_n = min(max(norm, params.min_thrust_n), params.max_thrust_n)
    zx, zy, zz = fx / norm, fy / norm, fz / norm
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    # x_b = y_c x z_b, y_c = (-sin psi, cos psi, 0) (PX4's construction): x_b is then orthogonal
    # to y_c, so its horizontal part points along psi and the Z-Y-X yaw of the result is psi
    # exactly, whatever the tilt direction. |y_c x z_b| >= z_b.z > 0 since the tilt is < 90 deg.
    xx, xy, xz = cy * zz, sy * zz, -sy * zy - cy * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    # y_b = z_b x x_b.
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    q = rows_to_quat((xx, yx, zx), (xy, yy, zy), (xz, yz, zz))
    return AttitudeSetpoint(t_s=t_s, q_world_body=np.array(q), thrust_n=thrust_n)
