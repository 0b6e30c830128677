"""PX4-like cascaded attitude loop: the law on single calls, and closed loop on the simulated
vehicle (compiled kernel path and interpreted path must fly the same)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from groundstation.core.attitude.base import Quat, Vec3
from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.rotations import euler_to_quat, quat_conj, quat_mul, quat_to_euler
from groundstation.core.vehicle import RigidBodyState, SimulatedVehicle, VehicleCommand
from groundstation.errors import ControllerConfigError

P = PAPER_VEHICLE
CFG = Px4AttitudeConfig()
LEVEL: Quat = (1.0, 0.0, 0.0, 0.0)
ZERO: Vec3 = (0.0, 0.0, 0.0)


def q_of(phi: float, theta: float, psi: float) -> Quat:
    q = euler_to_quat(phi, theta, psi)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def neg(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], -q[3])


# ------------------------------------------------------------------------------- single calls


def test_no_error_no_torque() -> None:
    att = Px4LikeAttitude(CFG, P)
    q = q_of(0.2, -0.1, 1.0)
    for k in range(5):
        assert att.update(k / CFG.rate_hz, q, ZERO, q) == pytest.approx(ZERO, abs=1e-15)


def test_first_call_is_the_cascade_law() -> None:
    # Small roll error phi about body x: q_err = (cos phi/2, sin phi/2, 0, 0), rate setpoint
    # angle_p * 2 sin(phi/2), torque J (rate_p e + rate_i e dt) (no D on the first call).
    phi = 0.05
    att = Px4LikeAttitude(CFG, P)
    tau = att.update(0.0, LEVEL, ZERO, q_of(phi, 0.0, 0.0))
    e = CFG.angle_p[0] * 2.0 * math.sin(phi / 2)
    expect = P.inertia_kgm2[0] * (CFG.rate_p[0] * e + CFG.rate_i[0] * e / CFG.rate_hz)
    assert tau[0] == pytest.approx(expect, rel=1e-12)
    assert tau[1] == pytest.approx(0.0, abs=1e-15)
    assert tau[2] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_turns_towards_the_setpoint(axis: int) -> None:
    for sign in (1.0, -1.0):
        angles = [0.0, 0.0, 0.0]
        angles[axis] = sign * 0.1
        att = Px4LikeAttitude(CFG, P)
        tau = att.update(0.0, LEVEL, ZERO, q_of(*angles))
        assert math.copysign(1.0, tau[axis]) == sign
        assert all(abs(tau[i]) < 1e-15 for i in range(3) if i != axis)


unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def quats(draw: st.DrawFn) -> Quat:
    v = np.array([draw(unit) for _ in range(4)])
    n = float(np.linalg.norm(v))
    if n < 0.1:
        return LEVEL
    v = v / n
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


@settings(max_examples=60, deadline=None)
@given(quats(), quats(), st.tuples(unit, unit, unit))
def test_sign_of_quaternions_does_not_matter(q: Quat, q_sp: Quat, w: Vec3) -> None:
    # (A 180 deg error has two shortest ways; either is right, so it is left out.)
    assume(abs(sum(a * b for a, b in zip(q, q_sp, strict=True))) > 1e-6)
    torques = []
    for a, b in ((q, q_sp), (neg(q), q_sp), (q, neg(q_sp)), (neg(q), neg(q_sp))):
        att = Px4LikeAttitude(CFG, P)
        torques.append(att.update(0.0, a, w, b))
    for t in torques[1:]:
        assert t == pytest.approx(torques[0], abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(quats(), quats(), st.tuples(*[st.floats(-30.0, 30.0)] * 3))
def test_torque_and_rate_setpoint_limits(q: Quat, q_sp: Quat, w: Vec3) -> None:
    att = Px4LikeAttitude(CFG, P)
    for k in range(20):
        tau = att.update(k / CFG.rate_hz, q, w, q_sp)
        assert all(abs(t) <= m + 1e-15 for t, m in zip(tau, CFG.torque_limit_nm(P), strict=True))


def test_rate_setpoint_is_clipped() -> None:
    # Unlimited torque, no I/D: the torque shows the rate setpoint, which must stop at the limit.
    cfg = replace(CFG, rate_i=(0.0, 0.0, 0.0), rate_d=(0.0, 0.0, 0.0), max_torque_nm=(1e3,) * 3)
    att = Px4LikeAttitude(cfg, P)
    tau = att.update(0.0, LEVEL, ZERO, q_of(0.0, 0.0, 2.0))  # a 2 rad yaw error
    rate_sp = tau[2] / (P.inertia_kgm2[2] * cfg.rate_p[2])
    assert rate_sp == pytest.approx(cfg.max_rate_radps[2])


def test_integrator_builds_up_and_reset_clears_it() -> None:
    att = Px4LikeAttitude(CFG, P)
    q_sp = q_of(0.02, 0.0, 0.0)
    first = att.update(0.0, LEVEL, ZERO, q_sp)[0]
    for k in range(1, 100):
        last = att.update(k / CFG.rate_hz, LEVEL, ZERO, q_sp)[0]
    assert last > first  # the integral keeps growing while the error persists
    att.reset()
    assert att.update(1.0, LEVEL, ZERO, q_sp)[0] == pytest.approx(first)


def test_bad_config_is_refused() -> None:
    with pytest.raises(ControllerConfigError, match="rate_p"):
        Px4LikeAttitude(replace(CFG, rate_p=(-1.0, 1.0, 1.0)), P)
    with pytest.raises(ControllerConfigError, match="rate_hz"):
        Px4LikeAttitude(replace(CFG, rate_hz=0.0), P)


# ------------------------------------------------------------------------------- closed loop


class Uncompiled:
    """The same loop without ``compiled_arrays``: the vehicle must take its interpreted path."""

    name = "px4"

    def __init__(self) -> None:
        self._inner = Px4LikeAttitude(CFG, P)
        self.rate_hz = CFG.rate_hz

    def reset(self) -> None:
        self._inner.reset()

    def update(self, t_s: float, q: Quat, w: Vec3, q_sp: Quat) -> Vec3:
        return self._inner.update(t_s, q, w, q_sp)


def fly(attitude: object, q_sp: Quat, seconds: float, dt: float = 0.005) -> list[RigidBodyState]:
    start = RigidBodyState(
        t_s=0.0,
        p_world_m=(0.0, 0.0, 50.0),
        v_world_mps=ZERO,
        q_world_body=LEVEL,
        w_body_radps=ZERO,
        thrust_n=P.hover_thrust_n,
    )
    vehicle = SimulatedVehicle(P, attitude, physics_hz=1200.0, initial=start)  # type: ignore[arg-type]
    cmd = VehicleCommand(q_world_body_sp=q_sp, thrust_normalized=P.hover_throttle)
    return [vehicle.advance(dt, cmd) for _ in range(round(seconds / dt))]


def angle_between(a: Quat, b: Quat) -> float:
    d = quat_mul(quat_conj(a), b)
    return 2.0 * math.acos(min(1.0, abs(d[0])))


def test_roll_step_settles_fast() -> None:
    target = q_of(math.radians(20.0), 0.0, 0.0)
    states = fly(Px4LikeAttitude(CFG, P), target, 1.5)
    err = np.array([angle_between(s.q_world_body, target) for s in states])
    t = np.array([s.t_s for s in states])
    # Within 2 % of the 20 deg step for good after 0.5 s; overshoot below 10 %.
    outside = t[err > 0.02 * math.radians(20.0)]
    assert outside.size and outside[-1] < 0.5
    roll = np.array([quat_to_euler(s.q_world_body)[0] for s in states])
    assert roll.max() < 1.1 * math.radians(20.0)


def test_yaw_step_respects_the_rate_limit_and_arrives() -> None:
    target = q_of(0.0, 0.0, math.radians(90.0))
    states = fly(Px4LikeAttitude(CFG, P), target, 3.0)
    rates = np.array([s.w_body_radps[2] for s in states])
    # The rate setpoint stops at the limit (tested above); the rate itself overshoots it a little
    # (measured 1.59 rad/s against 1.5: the rate integrator winds up while the yaw torque is
    # saturated, there is no saturation-aware anti-windup as in PX4). Bound: 10 %.
    assert rates.max() <= CFG.max_rate_radps[2] * 1.10
    assert angle_between(states[-1].q_world_body, target) < math.radians(1.0)


def test_compiled_and_interpreted_paths_fly_the_same() -> None:
    target = q_of(0.3, -0.2, 0.8)
    a = fly(Px4LikeAttitude(CFG, P), target, 1.0)
    b = fly(Uncompiled(), target, 1.0)
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_allclose(sa.q_world_body, sb.q_world_body, atol=1e-9)
        np.testing.assert_allclose(sa.w_body_radps, sb.w_body_radps, atol=1e-8)
        np.testing.assert_allclose(sa.p_world_m, sb.p_world_m, atol=1e-9)
