"""CFO-MCC attitude controller: tracking, disturbance rejection, observer convergence, configs.

The plant is a rigid body written here, independent of the package's vehicle model:
J w' = -w x J w + tau + d, q' = q (x) (0, w) / 2, integrated with RK4 at several substeps per
attitude tick while the controller's torque is held (zero-order hold, as a vehicle applies it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.config.attitude_config import load_cfo_mcc_config
from groundstation.config.calibration_dir import PAPER_CFO_MCC_TORQUE_LIMIT_NM
from groundstation.config.fields import load_table, parse_table
from groundstation.core.attitude.base import AttitudeController
from groundstation.core.attitude.cfo_mcc import (
    DEFAULT_CFO_MCC,
    CfoMccAttitude,
    CfoMccAxis,
    CfoMccConfig,
    _euler_zyx,
)
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.rotations import euler_to_quat, quat_mul, quat_to_euler, wrap_pi
from groundstation.errors import ControllerConfigError

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
J = PAPER_VEHICLE.inertia_kgm2
PAPER_CFO = replace(DEFAULT_CFO_MCC, torque_limit_nm=PAPER_CFO_MCC_TORQUE_LIMIT_NM)
"""The paper airframe's CFO-MCC (its clamp from calibration/vehicle.toml's [cfo_mcc])."""
CONFIGS = {
    "250Hz": PAPER_CFO,
    "500Hz": replace(PAPER_CFO, rate_hz=500.0),
}
REPO_CONTROLLERS = Path(__file__).resolve().parents[1] / "calibration" / "controllers.toml"


# ----------------------------------------------------------------------------- rigid-body plant


def _deriv(q: Quat, w: Vec3, tau: Vec3) -> tuple[Quat, Vec3]:
    wx, wy, wz = w
    jx, jy, jz = J
    hx, hy, hz = jx * wx, jy * wy, jz * wz
    # w x (J w)
    cx = wy * hz - wz * hy
    cy = wz * hx - wx * hz
    cz = wx * hy - wy * hx
    w_dot = ((tau[0] - cx) / jx, (tau[1] - cy) / jy, (tau[2] - cz) / jz)
    dq = quat_mul(q, (0.0, wx, wy, wz))
    return (0.5 * dq[0], 0.5 * dq[1], 0.5 * dq[2], 0.5 * dq[3]), w_dot


def _rk4(q: Quat, w: Vec3, tau: Vec3, h: float) -> tuple[Quat, Vec3]:
    def add(a: tuple[float, ...], b: tuple[float, ...], s: float) -> tuple[float, ...]:
        return tuple(x + s * y for x, y in zip(a, b, strict=True))

    k1q, k1w = _deriv(q, w, tau)
    k2q, k2w = _deriv(add(q, k1q, h / 2), add(w, k1w, h / 2), tau)  # type: ignore[arg-type]
    k3q, k3w = _deriv(add(q, k2q, h / 2), add(w, k2w, h / 2), tau)  # type: ignore[arg-type]
    k4q, k4w = _deriv(add(q, k3q, h), add(w, k3w, h), tau)  # type: ignore[arg-type]
    qn = tuple(
        a + h / 6 * (b + 2 * c + 2 * d + e)
        for a, b, c, d, e in zip(q, k1q, k2q, k3q, k4q, strict=True)
    )
    wn = tuple(
        a + h / 6 * (b + 2 * c + 2 * d + e)
        for a, b, c, d, e in zip(w, k1w, k2w, k3w, k4w, strict=True)
    )
    n = math.sqrt(sum(c * c for c in qn))
    return (qn[0] / n, qn[1] / n, qn[2] / n, qn[3] / n), (wn[0], wn[1], wn[2])


@dataclass
class Run:
    t_s: np.ndarray
    euler: np.ndarray
    """(N, 3) measured roll, pitch, yaw at each tick."""
    euler_sp: np.ndarray
    tau: np.ndarray
    f_hat: np.ndarray
    """(N, 3) J f_hat, N m."""

    def error(self) -> np.ndarray:
        e = self.euler_sp - self.euler
        return np.vectorize(wrap_pi)(e)


def simulate(
    ctrl: CfoMccAttitude,
    euler_sp_of_t,
    duration_s: float,
    *,
    d_body_nm: Vec3 = (0.0, 0.0, 0.0),
    q0: Quat = (1.0, 0.0, 0.0, 0.0),
    w0: Vec3 = (0.0, 0.0, 0.0),
    substeps: int = 4,
) -> Run:
    period = 1.0 / ctrl.rate_hz
    h = period / substeps
    q, w = q0, w0
    rows_t, rows_e, rows_sp, rows_tau, rows_f = [], [], [], [], []
    for k in range(round(duration_s * ctrl.rate_hz)):
        t = k * period
        sp = euler_sp_of_t(t)
        q_sp = tuple(float(c) for c in euler_to_quat(*sp))
        tau = ctrl.update(t, q, w, q_sp)  # type: ignore[arg-type]
        rows_t.append(t)
        rows_e.append(quat_to_euler(q))
        rows_sp.append(sp)
        rows_tau.append(tau)
        rows_f.append(ctrl.disturbance_torque_nm())
        total = (tau[0] + d_body_nm[0], tau[1] + d_body_nm[1], tau[2] + d_body_nm[2])
        for _ in range(substeps):
            q, w = _rk4(q, w, total, h)
    return Run(
        np.array(rows_t),
        np.array(rows_e),
        np.array(rows_sp),
        np.array(rows_tau),
        np.array(rows_f),
    )


def _check_limits(run: Run, cfg: CfoMccConfig) -> None:
    assert np.all(np.abs(run.tau) <= np.array(cfg.torque_limit_for(PAPER_VEHICLE)) + 1e-15)


# ---------------------------------------------------------------------------------- protocol


def test_fits_the_attitude_slot() -> None:
    ctrl: AttitudeController = CfoMccAttitude(PAPER_CFO, PAPER_VEHICLE)
    assert ctrl.name == "cfo-mcc"
    assert ctrl.rate_hz == PAPER_CFO.rate_hz
    out = ctrl.update(0.0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert len(out) == 3 and all(isinstance(c, float) for c in out)


unit_quats = st.tuples(*[st.floats(-1.0, 1.0) for _ in range(4)]).filter(
    lambda v: sum(c * c for c in v) > 1e-2
)


def _normalize(v: tuple[float, ...]) -> Quat:
    n = math.sqrt(sum(c * c for c in v))
    return (v[0] / n, v[1] / n, v[2] / n, v[3] / n)


@settings(max_examples=200, deadline=None)
@given(unit_quats)
def test_fast_euler_agrees_with_rotations(v: tuple[float, ...]) -> None:
    q = _normalize(v)
    assert np.allclose(_euler_zyx(q), quat_to_euler(q), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(unit_quats, unit_quats, st.tuples(*[st.floats(-20.0, 20.0) for _ in range(3)]))
def test_torque_never_exceeds_limits(v: tuple[float, ...], s: tuple[float, ...], w: Vec3) -> None:
    ctrl = CfoMccAttitude(PAPER_CFO, PAPER_VEHICLE)
    q, q_sp = _normalize(v), _normalize(s)
    lim = PAPER_CFO.torque_limit_nm
    for k in range(5):
        tau = ctrl.update(k / ctrl.rate_hz, q, w, q_sp)
        assert all(abs(c) <= m for c, m in zip(tau, lim, strict=True))
        assert all(math.isfinite(c) for c in tau)


# ---------------------------------------------------------------------------------- tracking


@pytest.mark.parametrize("cfg", CONFIGS.values(), ids=CONFIGS.keys())
def test_tracks_a_roll_step(cfg: CfoMccConfig) -> None:
    step = 0.3
    run = simulate(CfoMccAttitude(cfg, PAPER_VEHICLE), lambda t: (step, 0.0, 0.0), 2.0)
    _check_limits(run, cfg)
    roll = run.euler[:, 0]
    # Bounded: overshoot small, no motion on the other axes, settled after 1 s.
    assert roll.max() < step * 1.1
    assert np.max(np.abs(run.euler[:, 1:])) < 1e-3
    settled = run.t_s >= 1.0
    assert np.max(np.abs(roll[settled] - step)) < 0.01 * step
    assert abs(roll[-1] - step) < 1e-4


def test_tracks_a_sinusoid_on_every_axis() -> None:
    amp = (0.2, 0.15, 0.5)
    freq_hz = (0.5, 0.4, 0.3)

    def sp(t: float) -> Vec3:
        return (
            amp[0] * math.sin(2 * math.pi * freq_hz[0] * t),
            amp[1] * math.sin(2 * math.pi * freq_hz[1] * t),
            wrap_pi(2.8 + amp[2] * math.sin(2 * math.pi * freq_hz[2] * t)),
        )

    cfg = PAPER_CFO
    start = tuple(float(c) for c in euler_to_quat(*sp(0.0)))
    run = simulate(CfoMccAttitude(cfg, PAPER_VEHICLE), sp, 4.0, q0=start)  # type: ignore[arg-type]
    _check_limits(run, cfg)
    err = np.abs(run.error()[run.t_s >= 1.0]).max(axis=0)
    # The loop follows the HOD's v1 up to the HOD's inconsistency (l_h1 e_h, l_h2 e_h) with
    # e_h ~ amp (w / a_h)^3, so |error| ~ amp (w / a_h)^3 (l_h2 + k_d l_h1) / k_p. A PD without
    # the HOD's feed-forward would lag by amp w k_d / k_p, some 15 times more here.
    omega = 2 * np.pi * np.array(freq_hz)
    l1, l2, _ = cfg.hod_continuous_gains()
    hod_bound = np.array(amp) * (omega / cfg.a_h_radps) ** 3 * (l2 + cfg.k_d_per_s * l1)
    hod_bound /= cfg.k_p_per_s2
    assert np.all(err < 1.5 * hod_bound)
    pd_lag = np.array(amp) * omega * cfg.k_d_per_s / cfg.k_p_per_s2
    assert np.all(err < 0.1 * pd_lag)
    # Yaw crossed +-pi (2.8 + 0.5 > pi) without a jump in torque or error.
    assert np.max(run.euler_sp[:, 2]) > 3.0 and np.min(run.euler_sp[:, 2]) < -3.0


def test_yaw_takes_the_short_way_across_pi() -> None:
    ctrl = CfoMccAttitude(PAPER_CFO, PAPER_VEHICLE)
    q = tuple(float(c) for c in euler_to_quat(0.0, 0.0, -math.pi + 0.05))
    q_sp = tuple(float(c) for c in euler_to_quat(0.0, 0.0, math.pi - 0.05))
    tau = ctrl.update(0.0, q, (0.0, 0.0, 0.0), q_sp)  # type: ignore[arg-type]
    assert tau[2] < 0.0  # -pi + 0.05 -> pi - 0.05 is 0.1 rad clockwise, not 6.18 counter
    run = simulate(
        CfoMccAttitude(PAPER_CFO, PAPER_VEHICLE),
        lambda t: (0.0, 0.0, math.pi - 0.05),
        3.0,
        q0=q,  # type: ignore[arg-type]
    )
    err = run.error()[:, 2]
    assert np.max(np.abs(err)) <= 0.1 + 1e-9
    assert abs(err[-1]) < 1e-3


@pytest.mark.parametrize("cfg", CONFIGS.values(), ids=CONFIGS.keys())
def test_rejects_a_constant_disturbance_torque(cfg: CfoMccConfig) -> None:
    d = (0.02, -0.015, 0.006)
    sp = (0.1, -0.05, 0.4)
    start = tuple(float(c) for c in euler_to_quat(*sp))
    run = simulate(
        CfoMccAttitude(cfg, PAPER_VEHICLE),
        lambda t: sp,
        2.5,
        d_body_nm=d,
        q0=start,  # type: ignore[arg-type]
    )
    _check_limits(run, cfg)
    late = run.t_s >= 2.0
    err = np.abs(run.error()[late])
    assert np.max(err) < 1e-4
    # At rest J f_hat is the disturbance seen by each Euler axis: W^-1 d mapped through
    # phi'' = W J^-1 (tau + d); the controller cancels it, so tau -> -that torque.
    assert np.allclose(run.tau[late], -np.array(d), atol=2e-3 * max(abs(c) for c in d))
    phi, theta = sp[0], sp[1]
    w_mat = np.array(
        [
            [1.0, math.sin(phi) * math.tan(theta), math.cos(phi) * math.tan(theta)],
            [0.0, math.cos(phi), -math.sin(phi)],
            [0.0, math.sin(phi) / math.cos(theta), math.cos(phi) / math.cos(theta)],
        ]
    )
    jm = np.diag(J)
    f_true = jm @ (w_mat @ np.linalg.solve(jm, np.array(d) + run.tau[-1])) - run.tau[-1]
    assert np.allclose(run.f_hat[-1], f_true, atol=2e-3 * max(abs(c) for c in d))
    # And with W ~ I here, f_hat is close to d itself.
    assert np.allclose(run.f_hat[-1], d, rtol=0.1)


def test_reset_forgets_the_observers() -> None:
    ctrl = CfoMccAttitude(PAPER_CFO, PAPER_VEHICLE)
    fresh = CfoMccAttitude(PAPER_CFO, PAPER_VEHICLE)
    q0 = (1.0, 0.0, 0.0, 0.0)
    q_sp = tuple(float(c) for c in euler_to_quat(0.2, -0.1, 0.3))
    simulate(ctrl, lambda t: (0.2, -0.1, 0.3), 0.5, d_body_nm=(0.01, 0.0, 0.0))
    ctrl.reset()
    a = ctrl.update(9.0, q0, (0.1, 0.0, 0.0), q_sp)  # type: ignore[arg-type]
    b = fresh.update(9.0, q0, (0.1, 0.0, 0.0), q_sp)  # type: ignore[arg-type]
    assert a == b


# --------------------------------------------------------------------------------------- HOD


def _hod_run(
    cfg: CfoMccConfig, signal, duration_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feed phi_d(t) to one axis's HOD; return t, estimates (v1, v2, v3) and truth (r, r', r'')."""
    axis = CfoMccAxis(cfg, J[0], 1.0, wrap=False)
    period = cfg.period_s
    ts, est, true = [], [], []
    axis.start(0.0, 0.0, signal(0.0)[0] + 0.05)  # a deliberate initial error
    for k in range(1, round(duration_s * cfg.rate_hz)):
        t = k * period
        r = signal(t)
        axis.step(0.0, r[0])
        ts.append(t)
        est.append((axis.v1, axis.v2, axis.v3))
        true.append(r)
    return np.array(ts), np.array(est), np.array(true)


@pytest.mark.parametrize("cfg", CONFIGS.values(), ids=CONFIGS.keys())
def test_hod_is_exact_on_a_quadratic(cfg: CfoMccConfig) -> None:
    def quad(t: float) -> Vec3:
        return (0.1 + 0.5 * t - 0.8 * t * t, 0.5 - 1.6 * t, -1.6)

    t, est, true = _hod_run(cfg, quad, 2.0)
    err = np.abs(est - true)
    assert np.max(err[: max(1, round(0.01 * cfg.rate_hz))]) > 1e-3  # it did start off
    assert np.all(err[t >= 1.5] < 1e-8 * np.array([1.0, 10.0, 100.0]))


@pytest.mark.parametrize("cfg", CONFIGS.values(), ids=CONFIGS.keys())
def test_hod_derivatives_converge_on_a_sinusoid(cfg: CfoMccConfig) -> None:
    amp, omega = 0.3, 2 * math.pi * 1.0

    def sine(t: float) -> Vec3:
        return (
            amp * math.sin(omega * t),
            amp * omega * math.cos(omega * t),
            -amp * omega**2 * math.sin(omega * t),
        )

    t, est, true = _hod_run(cfg, sine, 2.0)
    err = np.abs(est - true)[t >= 1.0].max(axis=0)
    # Continuous theory: the error is driven by the third derivative of phi_d through
    # (sI - A + L C)^-1 e3, so the k-th estimate's error is |N_k(j w)| w^3 amp / |j w + a_h|^3
    # with N = (1, s + l1, s^2 + l1 s + l2): about 3 (w / a_h)^(3 - k) of the k-th derivative's
    # amplitude. Derivative estimates are only as good as the HOD bandwidth allows.
    l1, l2, _ = cfg.hod_continuous_gains()
    s = 1j * omega
    den = abs(s + cfg.a_h_radps) ** 3
    theory = np.array([1.0, abs(s + l1), abs(s * s + l1 * s + l2)]) * omega**3 * amp / den
    assert np.all(err < 1.25 * theory)
    assert np.all(err > 0.8 * theory)  # the sampled HOD is the paper's, to a few percent


def test_paper_hod_gains_only_ring() -> None:
    """l_h = (a, a^2, a^3) puts two poles on the imaginary axis: a setpoint jump never dies out."""
    cfg = replace(PAPER_CFO, hod_form="paper")
    t, est, true = _hod_run(cfg, lambda t: (0.0, 0.0, 0.0), 3.0)
    err = np.abs(est[:, 0] - true[:, 0])
    early = err[t < 0.5].max()
    late = err[t >= 2.5].max()
    assert late > 0.5 * early
    _, est_b, true_b = _hod_run(PAPER_CFO, lambda t: (0.0, 0.0, 0.0), 3.0)
    assert np.abs(est_b[-1, 0] - true_b[-1, 0]) < 1e-6 * early


# -------------------------------------------------------------------- discrete error dynamics


def _identify(f, n: int, eps: float = 1e-3) -> np.ndarray:
    """Matrix of the affine map f (R^n -> R^n) from differences around 0 (exact for affine f)."""
    base = f(np.zeros(n))
    cols = []
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        cols.append((f(e) - base) / eps)
    return np.array(cols).T


def _cfo_error_map(cfg: CfoMccConfig) -> np.ndarray:
    """Implemented CFO's one-tick error map, for the exact plant phi'' = f + b u, f constant."""
    t = cfg.period_s
    b = 1.0 / J[0]
    x = np.array([0.3, -0.7, 2.0])  # phi, phi_dot, f
    u_prev = 0.01

    def f(delta: np.ndarray) -> np.ndarray:
        axis = CfoMccAxis(cfg, J[0], 10.0, wrap=False)
        axis.z1, axis.z2, axis.z3 = (x + delta).tolist()
        axis.u = u_prev
        acc = x[2] + b * u_prev
        x_next = np.array([x[0] + t * x[1] + 0.5 * t * t * acc, x[1] + t * acc, x[2]])
        axis.step(float(x_next[0]), 0.0)
        return np.array([axis.z1, axis.z2, axis.z3]) - x_next

    return _identify(f, 3)


def _hod_error_map(cfg: CfoMccConfig) -> np.ndarray:
    t = cfg.period_s
    r = np.array([0.2, 0.4, -1.0])  # phi_d, phi_d', phi_d'' (constant)

    def f(delta: np.ndarray) -> np.ndarray:
        axis = CfoMccAxis(cfg, J[0], 10.0, wrap=False)
        axis.v1, axis.v2, axis.v3 = (r + delta).tolist()
        r_next = np.array([r[0] + t * r[1] + 0.5 * t * t * r[2], r[1] + t * r[2], r[2]])
        axis.step(0.0, float(r_next[0]))
        return np.array([axis.v1, axis.v2, axis.v3]) - r_next

    return _identify(f, 3)


def _closed_loop_map(cfg: CfoMccConfig) -> np.ndarray:
    """(phi, phi_dot, z1, z2, z3, u) -> next tick, plant exact under a held torque, f = 0."""
    t = cfg.period_s
    b = 1.0 / J[0]

    def f(s: np.ndarray) -> np.ndarray:
        axis = CfoMccAxis(cfg, J[0], 10.0, wrap=False)
        axis.v1 = axis.v2 = axis.v3 = 0.0
        axis.z1, axis.z2, axis.z3 = s[2:5].tolist()
        axis.u = float(s[5])
        acc = b * s[5]
        phi = s[0] + t * s[1] + 0.5 * t * t * acc
        phi_dot = s[1] + t * acc
        u = axis.step(float(phi), 0.0)
        return np.array([phi, phi_dot, axis.z1, axis.z2, axis.z3, u])

    return _identify(f, 6)


@pytest.mark.parametrize("cfg", CONFIGS.values(), ids=CONFIGS.keys())
def test_observer_error_dynamics_are_stable_at_the_rate(cfg: CfoMccConfig) -> None:
    for m, a in ((_cfo_error_map(cfg), cfg.a_c_radps), (_hod_error_map(cfg), cfg.a_h_radps)):
        assert np.max(np.abs(np.linalg.eigvals(m))) < 1.0
        # The paper's continuous poles (a triple pole at -a) mapped by z = exp(s T); compared
        # as polynomials, since a triple eigenvalue is ill-conditioned.
        beta = math.exp(-a * cfg.period_s)
        assert np.allclose(np.poly(m), np.poly([beta, beta, beta]), atol=1e-9)


@pytest.mark.parametrize("cfg", CONFIGS.values(), ids=CONFIGS.keys())
def test_sampled_closed_loop_is_stable_and_separates(cfg: CfoMccConfig) -> None:
    eig = np.linalg.eigvals(_closed_loop_map(cfg))
    assert np.max(np.abs(eig)) < 1.0
    t = cfg.period_s
    kp, kd = cfg.k_p_per_s2, cfg.k_d_per_s
    law = np.roots([1.0, kd * t + kp * t * t / 2 - 2.0, 1.0 - kd * t + kp * t * t / 2])
    beta = math.exp(-cfg.a_c_radps * t)
    expected = np.concatenate([law, [beta, beta, beta, 0.0]])
    # Separation principle: the loop's poles are the law's and the observer's (plus u's 0).
    assert np.allclose(np.real(np.poly(eig)), np.real(np.poly(expected)), atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 3000.0), st.floats(50.0, 2000.0))
def test_cfo_discretization_is_stable_for_any_bandwidth(a_c: float, rate_hz: float) -> None:
    # Small gains so the law itself is stable at every rate tried; only the observer varies.
    cfg = CfoMccConfig(
        a_h_radps=a_c,
        a_c_radps=a_c,
        k_p_per_s2=1.0,
        k_d_per_s=2.0,
        rate_hz=rate_hz,
        torque_limit_nm=(1.0, 1.0, 1.0),
    )
    m = _cfo_error_map(cfg)
    assert np.max(np.abs(np.linalg.eigvals(m))) < 1.0
    # Independent of the implementation's Ackermann step: the closed-form current-estimator gain
    # for a triple pole at beta (Miklosovic, Radke, Gao 2006), and the error map it gives.
    t = 1.0 / rate_hz
    beta = math.exp(-a_c * t)
    omb = -math.expm1(-a_c * t)  # 1 - beta without cancellation at small a_c t
    gain = np.array([-math.expm1(-3 * a_c * t), 1.5 / t * omb**2 * (1 + beta), omb**3 / t**2])
    phi = np.array([[1.0, t, t * t / 2], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
    expected = (np.eye(3) - np.outer(gain, [1.0, 0.0, 0.0])) @ phi
    # Relative to the matrix's scale: entries span ~1e-6..1e6 at high bandwidths and rates.
    scale = max(1.0, float(np.max(np.abs(expected))))
    assert float(np.max(np.abs(m - expected))) <= 1e-9 * scale


# ------------------------------------------------------------------------------------ configs


BAD_FIELDS = [
    ("a_h_radps", 0.0, "must be > 0"),
    ("a_c_radps", -5.0, "must be > 0"),
    ("k_p_per_s2", float("nan"), "finite"),
    ("k_d_per_s", 0.0, "must be > 0"),
    ("rate_hz", -250.0, "must be > 0"),
    ("torque_limit_nm", (0.1, 0.0, 0.03), "> 0"),
    ("torque_limit_nm", (0.1, 0.1), "3 finite"),
    ("hod_form", "euler", "binomial, paper"),
    ("k_d_per_s", 600.0, "unstable"),  # k_d T = 2.4 > 2 at 250 Hz
]


@pytest.mark.parametrize(("key", "value", "says"), BAD_FIELDS)
def test_bad_config_fails_with_one_line(key: str, value: Any, says: str) -> None:
    with pytest.raises(ControllerConfigError) as info:
        replace(DEFAULT_CFO_MCC, **{key: value})
    msg = str(info.value)
    assert "\n" not in msg
    assert f"cfo_mcc.{key} = " in msg and says in msg


def test_sampled_stability_check_depends_on_the_rate() -> None:
    fast = replace(DEFAULT_CFO_MCC, k_p_per_s2=250_000.0, k_d_per_s=1000.0, rate_hz=1000.0)
    assert fast.rate_hz == 1000.0  # w_c = 500 rad/s is fine at 1 kHz ...
    with pytest.raises(ControllerConfigError, match="rate_hz = 250"):
        replace(fast, rate_hz=250.0)  # ... but not at 250 Hz


def test_the_repository_calibration_loads_to_the_defaults() -> None:
    """calibration/controllers.toml's [cfo_mcc] is the code's default (one fact, two places)."""
    table = load_table(REPO_CONTROLLERS, ControllerConfigError).table("cfo_mcc")
    cfg = load_cfo_mcc_config(table)
    assert cfg == DEFAULT_CFO_MCC


GOOD = """
a_h_radps = 30.0
a_c_radps = 60.0
k_p_per_s2 = 225.0
k_d_per_s = 30.0
rate_hz = 600
torque_limit_nm = [0.1, 0.1, 0.03]
"""


def _load(text: str) -> CfoMccConfig:
    root = parse_table("[cfo_mcc]\n" + text, "controllers.toml", ControllerConfigError)
    return load_cfo_mcc_config(root.table("cfo_mcc"))


def test_loader_reads_a_good_table() -> None:
    cfg = _load(GOOD)
    assert cfg.rate_hz == 600.0 and cfg.hod_form == "binomial"
    assert cfg.torque_limit_nm == (0.1, 0.1, 0.03)
    assert _load(GOOD + 'hod_form = "paper"\n').hod_form == "paper"


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda s: s.replace("a_c_radps = 60.0\n", ""), "cfo_mcc.a_c_radps is missing"),
        (lambda s: s + "k_i = 1.0\n", "cfo_mcc.k_i = 1.0: unknown key"),
        (lambda s: s.replace("k_p_per_s2 = 225.0", 'k_p_per_s2 = "fast"'), "must be a number"),
        (lambda s: s.replace("rate_hz = 600", "rate_hz = 0"), "cfo_mcc.rate_hz = 0: must be > 0"),
        (
            lambda s: s.replace("[0.1, 0.1, 0.03]", "[0.1, -0.1, 0.03]"),
            "cfo_mcc.torque_limit_nm = [0.1, -0.1, 0.03]",
        ),
        (lambda s: s + 'hod_form = "fast"\n', "must be one of binomial, paper"),
        (lambda s: s.replace("k_d_per_s = 30.0", "k_d_per_s = 1500.0"), "unstable"),
    ],
)
def test_loader_errors_name_file_field_value(edit, says: str) -> None:
    with pytest.raises(ControllerConfigError) as info:
        _load(edit(GOOD))
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("controllers.toml: ")
    assert says in msg


def test_without_a_clamp_of_its_own_the_loop_clamps_at_the_airframes_torque() -> None:
    assert DEFAULT_CFO_MCC.torque_limit_nm is None
    vehicle = replace(PAPER_VEHICLE, max_torque_nm=(0.5, 0.4, 0.05))
    ctrl = CfoMccAttitude(DEFAULT_CFO_MCC, vehicle)
    tipped = tuple(float(c) for c in euler_to_quat(1.0, -1.0, 1.0))
    tau = ctrl.update(0.0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tipped)  # type: ignore[arg-type]
    assert tau == pytest.approx((0.5, -0.4, 0.05), abs=1e-12)  # saturated on every axis
    own = CfoMccAttitude(PAPER_CFO, vehicle)
    tau = own.update(0.0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tipped)  # type: ignore[arg-type]
    assert tau == pytest.approx((0.1, -0.1, 0.03), abs=1e-12)


def _lagged_roll_step(lag_s: float, model_lag: bool) -> np.ndarray:
    """Roll error after a 0.3 rad step on one axis whose torque lags by ``lag_s`` (exact)."""
    jx = 0.025
    axis = CfoMccAxis(
        DEFAULT_CFO_MCC, jx, 2.0, wrap=True, torque_time_constant_s=lag_s if model_lag else 0.0
    )
    t = DEFAULT_CFO_MCC.period_s
    a = math.exp(-t / lag_s)
    phi = rate = applied = 0.0
    axis.start(0.0, 0.0, 0.0)
    errors = []
    for _ in range(round(3.0 / t)):
        u = axis.step(phi, 0.3)
        for _ in range(20):  # the plant: phi'' = applied / J, applied' = (u - applied) / lag
            h = t / 20
            applied = u + (applied - u) * a ** (1 / 20)
            rate += h * applied / jx
            phi += h * rate
        errors.append(0.3 - phi)
    return np.array(errors)


def test_a_torque_lag_the_cfo_models_does_not_make_the_loop_ring() -> None:
    # PX4 SIH's motors lag 50 ms (SIH_T_TAU): beyond the ~25 ms the plain CFO tolerates, its
    # f_hat takes the lag and the law feeds it back (measured: |error| up to 0.16 rad after
    # 2 s); predicting with the lagged torque settles it (measured: 1.0e-5 rad after 2 s).
    tail = slice(round(2.0 / DEFAULT_CFO_MCC.period_s), None)
    modelled = _lagged_roll_step(0.05, model_lag=True)
    plain = _lagged_roll_step(0.05, model_lag=False)
    assert np.max(np.abs(modelled[tail])) < 0.01
    assert np.max(np.abs(plain[tail])) > 10 * np.max(np.abs(modelled[tail]))
