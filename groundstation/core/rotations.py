"""Rotations: quaternions (w, x, y, z), rotation matrices and the paper's Z-Y-X Euler angles.

``R_world_body(phi, theta, psi)`` is the paper's R_b^e (body -> inertial, Z-Y-X intrinsic
yaw-pitch-roll). Quaternions are Hamilton, scalar first, and name the frame pair they map.
Scalar (float) versions are used in the simulator's inner loop; numpy versions elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from groundstation.core.signals import FloatArray

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def as_vec3(a: Sequence[float] | FloatArray) -> Vec3:
    """The first three entries of ``a`` as a tuple of floats (frame and unit as ``a``'s)."""
    return (float(a[0]), float(a[1]), float(a[2]))


def euler_to_matrix(phi: float, theta: float, psi: float) -> FloatArray:
    """The paper's R_b^e for roll phi, pitch theta, yaw psi (rad)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def euler_rates_matrix(phi: float, theta: float) -> FloatArray:
    """The paper's W with Psi' = W omega (singular at theta = +-90 deg)."""
    sf, cf = math.sin(phi), math.cos(phi)
    tt, ct = math.tan(theta), math.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def quat_to_matrix(q: FloatArray | Quat) -> FloatArray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    row0, row1, row2 = np.asarray(r, dtype=float).tolist()
    return np.array(rows_to_quat(row0, row1, row2))


def rows_to_quat(row0: Sequence[float], row1: Sequence[float], row2: Sequence[float]) -> Quat:
    """Scalar :func:`matrix_to_quat` of the matrix with rows ``row0..row2`` (Shepperd's method).

    Plain floats because the control tick's attitude mapping has its matrix as floats already,
    and numpy's per-element indexing and 4-element arrays cost more than the arithmetic here.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = row0, row1, row2
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)


def euler_to_quat(phi: float, theta: float, psi: float) -> FloatArray:
    """Quaternion (w, x, y, z) of the paper's Z-Y-X Euler angles (same rotation as R_b^e)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q: FloatArray | Quat) -> tuple[float, float, float]:
    """The paper's (phi, theta, psi), rad, of a unit quaternion (w, x, y, z).

    theta is clipped at +-90 deg; at gimbal lock phi = 0 and psi carries the heading.
    """
    w, x, y, z = (float(c) for c in q)
    s = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    theta = math.asin(s)
    if abs(s) > 1.0 - 1e-12:
        # Gimbal lock: both atan2 below would take two ~0 arguments and return noise; only
        # phi - psi (theta = +90 deg) or phi + psi (theta = -90 deg) is defined. Keep phi = 0
        # and solve psi from R[0, 1] and R[0, 2] so the angles still give the same rotation.
        r01, r02 = 2 * (x * y - w * z), 2 * (x * z + w * y)
        psi = -math.atan2(r01, r02) if s > 0.0 else math.atan2(-r01, -r02)
        return 0.0, theta, psi
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate vector v by unit quaternion q: R(q) v."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def yaw_of_quat(q: FloatArray | Quat) -> float:
    """Heading psi, rad, of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(c) for c in q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))
