"""Rotations: the paper's R_b^e, its W, quaternion conversions and products (property tests)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.core.rotations import (
    euler_rates_matrix,
    euler_to_matrix,
    euler_to_quat,
    matrix_to_quat,
    quat_conj,
    quat_mul,
    quat_rotate,
    quat_to_euler,
    quat_to_matrix,
    rows_to_quat,
    wrap_pi,
    yaw_of_quat,
)

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch_safe = st.floats(-1.45, 1.45, allow_nan=False)  # |theta| < 83 deg: W and Euler are regular
component = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def unit_quats(draw: st.DrawFn) -> tuple[float, float, float, float]:
    """Random unit quaternions (w, x, y, z), kept away from the zero vector."""
    q = np.array([draw(component) for _ in range(4)])
    n = float(np.linalg.norm(q))
    if n < 0.1:
        q = np.array([1.0, 0.0, 0.0, 0.0])
        n = 1.0
    q = q / n
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@given(angle, angle, angle)
def test_paper_matrix_is_a_rotation(phi: float, theta: float, psi: float) -> None:
    r = euler_to_matrix(phi, theta, psi)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(r) - 1.0) < 1e-12


@given(angle, angle, angle)
def test_paper_matrix_is_zyx_yaw_pitch_roll(phi: float, theta: float, psi: float) -> None:
    # R_b^e = Rz(psi) Ry(theta) Rx(phi): body -> world, intrinsic Z-Y-X.
    np.testing.assert_allclose(
        euler_to_matrix(phi, theta, psi), rz(psi) @ ry(theta) @ rx(phi), atol=1e-12
    )


@given(angle, angle, angle)
def test_paper_matrix_equals_matrix_of_quaternion(phi: float, theta: float, psi: float) -> None:
    q = euler_to_quat(phi, theta, psi)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(euler_to_matrix(phi, theta, psi), quat_to_matrix(q), atol=1e-12)


@given(unit_quats())
def test_quaternion_matrix_round_trip(q: tuple[float, float, float, float]) -> None:
    r = quat_to_matrix(q)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    q2 = matrix_to_quat(r)
    assert q2[0] >= 0.0
    # q and -q are the same rotation.
    sign = 1.0 if np.dot(q2, q) >= 0.0 else -1.0
    np.testing.assert_allclose(sign * q2, q, atol=1e-9)


@given(angle, pitch_safe, angle)
def test_euler_round_trip(phi: float, theta: float, psi: float) -> None:
    got = quat_to_euler(euler_to_quat(phi, theta, psi))
    assert abs(wrap_pi(got[0] - phi)) < 1e-9
    assert abs(got[1] - theta) < 1e-9
    assert abs(wrap_pi(got[2] - psi)) < 1e-9
    assert abs(wrap_pi(yaw_of_quat(euler_to_quat(phi, theta, psi)) - psi)) < 1e-9


@given(angle, st.sampled_from([-1.0, 1.0]), st.sampled_from([0.0, 1e-9, 1e-7, 1e-5]), angle)
def test_euler_at_and_near_gimbal_lock_is_still_the_same_rotation(
    phi: float, sign: float, margin: float, psi: float
) -> None:
    theta = sign * (math.pi / 2 - margin)
    q = euler_to_quat(phi, theta, psi)
    got = quat_to_euler(q)
    assert abs(got[1] - theta) < 1e-5
    np.testing.assert_allclose(euler_to_matrix(*got), quat_to_matrix(q), atol=1e-5)


@given(unit_quats(), unit_quats())
def test_quaternion_product_composes_rotations(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> None:
    np.testing.assert_allclose(
        quat_to_matrix(quat_mul(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12
    )
    ident = quat_mul(a, quat_conj(a))
    np.testing.assert_allclose(ident, (1.0, 0.0, 0.0, 0.0), atol=1e-12)


@given(unit_quats(), component, component, component)
def test_quat_rotate_equals_matrix(
    q: tuple[float, float, float, float], x: float, y: float, z: float
) -> None:
    np.testing.assert_allclose(quat_rotate(q, (x, y, z)), quat_to_matrix(q) @ [x, y, z], atol=1e-12)


@given(st.floats(-50.0, 50.0, allow_nan=False))
def test_wrap_pi(a: float) -> None:
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi + 1e-12
    assert abs(math.sin(w) - math.sin(a)) < 1e-9
    assert abs(math.cos(w) - math.cos(a)) < 1e-9


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@settings(max_examples=50, deadline=None)
@given(angle, st.floats(-1.2, 1.2), angle, component, component, component)
def test_w_maps_body_rates_to_euler_rates(
    phi: float, theta: float, psi: float, p: float, q: float, r: float
) -> None:
    # With R' = R [w]x (body rates), the Euler angles of R(t) = R0 expm([w]x t) move at W w.
    from scipy.linalg import expm

    w = np.array([p, q, r])
    r0 = euler_to_matrix(phi, theta, psi)
    h = 1e-6
    e_plus = quat_to_euler(matrix_to_quat(r0 @ expm(_skew(w) * h)))
    e_minus = quat_to_euler(matrix_to_quat(r0 @ expm(_skew(w) * -h)))
    rates = np.array([wrap_pi(a - b) for a, b in zip(e_plus, e_minus, strict=True)]) / (2 * h)
    np.testing.assert_allclose(rates, euler_rates_matrix(phi, theta) @ w, atol=1e-5)


def shepperd_numpy(m: np.ndarray) -> np.ndarray:
    """Shepperd's method on a numpy matrix, element by element, normalized by np.linalg.norm: an
    independent reference for the scalar form (numpy may pick other SIMD kernels per CPU, so
    the two agree to a few ulps, not bit for bit)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = np.array(
            [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = np.array(
            [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        )
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = np.array(
            [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        )
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = np.array(
            [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        )
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


@given(unit_quats(), component, component, component)
def test_rows_to_quat_is_shepperd_to_a_few_ulps(
    q: tuple[float, float, float, float], a: float, b: float, c: float
) -> None:
    """The scalar form (run on every control tick) agrees with the numpy form on every branch
    (the draws cover all four largest-component cases), also for a matrix that is slightly off
    a rotation (as one built from floats is). Tolerance: 4 ulps of 1.0 absolute (components are
    <= 1 and the two normalize with differently ordered sums)."""
    r = quat_to_matrix(q) + 1e-9 * np.array([[a, b, c], [b, c, a], [c, a, b]])
    row0, row1, row2 = r.tolist()
    got = rows_to_quat(row0, row1, row2)
    np.testing.assert_allclose(got, shepperd_numpy(r), rtol=0.0, atol=4 * np.finfo(float).eps)
    assert got == tuple(matrix_to_quat(r).tolist())  # one implementation behind both names
    assert got[0] >= 0.0
