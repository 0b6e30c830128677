"""Tube-MPC: constraints hold for disturbances in W (property tests), fallback, interface."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from tube_certificate import certify_invariance

from groundstation.core.controllers.base import PositionController
from groundstation.core.controllers.mpc_config import MpcConfig, OsqpSettings, TubeMpcConfig
from groundstation.core.controllers.tube_mpc import (
    TubeMpcController,
    build_tube_mpc,
    inscribed_polygon,
)
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.signals import Estimate, Preview
from groundstation.core.tube import PAPER_DISTURBANCE, design_tube
from groundstation.errors import ControllerConfigError

TS = 1.0 / 30.0
NP = 10
FENCE = (np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 2.0]))
QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def hold_preview(t: float, p: np.ndarray) -> Preview:
    ts = np.asarray(t + TS * np.arange(NP + 1), dtype=np.float64)
    z = np.zeros((NP + 1, 3))
    return Preview(ts, np.tile(p, (NP + 1, 1)), z, z.copy(), np.zeros(NP + 1))


def estimate(t: float, x: np.ndarray) -> Estimate:
    return Estimate(t, x[:, 0].copy(), x[:, 1].copy(), QUAT)


@pytest.fixture(scope="module", params=["propagate", "optimize"])
def controller(request) -> TubeMpcController:
    cfg = TubeMpcConfig(initial_nominal=request.param)
    return build_tube_mpc(cfg, PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE)


def test_implements_the_position_controller_protocol(controller: TubeMpcController) -> None:
    c: PositionController = controller
    assert c.name == "tube-mpc" and c.horizon_steps == NP
    assert c.period_s == pytest.approx(TS)
    controller.reset()
    out = c.step(
        0.0,
        estimate(0.0, np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])),
        hold_preview(0.0, np.array([0.5, 0.0, 1.0])),
    )
    d = out.diagnostics
    assert d.status == "ok" and out.a_world_mps2.shape == (3,)
    assert d.nominal_p_world_m is not None and d.nominal_p_world_m.shape == (NP + 1, 3)
    assert d.nominal_v_world_mps is not None and d.nominal_v_world_mps.shape == (NP + 1, 3)
    assert d.tube_halfwidth_m is not None and d.tube_halfwidth_m.shape == (3,)
    assert d.iterations is not None and d.iterations > 0
    assert d.solve_time_s is not None and d.solve_time_s > 0.0
    assert d.cost is not None and d.cost > 0.0
    assert out.a_world_mps2[0] > 0.0  # pushes toward the target


def closed_loop(
    ctl: TubeMpcController, seed: int, target: np.ndarray, steps: int, e0_weights: np.ndarray
) -> dict[str, np.ndarray]:
    """The discrete per-axis model + sigma in W held over each period (the tube's assumption)."""
    rng = np.random.default_rng(seed)
    axes = ctl.design.axes
    a = np.array([ax.model.A for ax in axes])
    b = np.array([ax.model.B.reshape(2) for ax in axes])
    ctl.reset()
    # start at rest inside X_bar, with the initial error e0 = x - x_bar0 a point of S
    x_bar0 = np.array([[0.2 * FENCE[0][0], 0.0], [0.0, 0.0], [1.0, 0.0]])
    n_e = axes[0].error_dim
    e0 = np.empty((3, n_e))
    for i, ax in enumerate(axes):
        if n_e == 2:
            v = ax.S.vertices_2d()
        else:  # extreme points of the 3-D S along random directions (vertices of S)
            d = rng.normal(size=(24, 3))
            v = ax.S.center + np.sign(d @ ax.S.generators) @ ax.S.generators.T
        pick = rng.integers(0, v.shape[0], size=e0_weights.size)
        e0[i] = e0_weights @ v[pick]
    x = x_bar0 + e0[:, :2]
    if ctl.config.initial_nominal == "propagate":
        ctl._nominal = x_bar0.copy()  # the test chooses x_bar0; reset would pick x - c_S
    if n_e == 3:
        ctl._z = e0[:, 2].copy()  # and the integrator state, so e_aug(0) is that point of S
    lo = np.array([ax.sigma_bounds_mps2[0] for ax in axes])
    hi = np.array([ax.sigma_bounds_mps2[1] for ax in axes])
    kind = rng.integers(0, 3)
    us, xs, status, excess, holds = [], [], [], [], []
    for k in range(steps):
        t = k * TS
        out = ctl.step(t, estimate(t, x), hold_preview(t, target))
        us.append(out.a_world_mps2)
        status.append(out.diagnostics.status)
        excess.append(out.diagnostics.extra["tube_box_excess"])
        holds.append(out.diagnostics.extra.get("integrator_holds", 0.0))
        if kind == 0:
            sigma = rng.uniform(lo, hi)
        elif kind == 1:
            sigma = np.where(rng.random(3) < 0.5, lo, hi)
        else:
            sigma = np.where((k // 25) % 2 == 0, hi, lo)
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + sigma)[:, None]
        xs.append(x.copy())
    return {
        "u": np.array(us),
        "x": np.array(xs),
        "status": np.array(status),
        "excess": np.array(excess),
        "holds": np.array(holds),
    }


# Closed-loop runs are slow to shrink (minutes); a failure is reported unshrunk.
NO_SHRINK = (Phase.explicit, Phase.reuse, Phase.generate)


@settings(max_examples=12, deadline=None, phases=NO_SHRINK)
@given(
    seed=st.integers(0, 2**31 - 1),
    target=st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-1.0, 3.0)),
    weights=st.lists(st.floats(0.01, 1.0), min_size=3, max_size=3),
)
def test_constraints_hold_for_disturbances_in_w(controller, seed, target, weights) -> None:
    """|u| <= u_max always; |v| <= v_max and the geofence hold whenever sigma stays in W.

    Targets may lie outside the geofence (the constraint must stop the vehicle) and far enough
    away for the velocity bound to be reached."""
    w = np.array(weights) / np.sum(weights)
    run = closed_loop(controller, seed, np.array(target), 120, w)
    mpc = controller.config.mpc
    assert np.all(np.abs(run["u"]) <= mpc.u_max_mps2 + 1e-12)
    assert np.all(run["status"] == "ok")
    v, p = run["x"][:, :, 1], run["x"][:, :, 0]
    assert np.all(np.abs(v) <= mpc.v_max_mps + 1e-9)
    assert np.all(p >= FENCE[0] - 1e-9) and np.all(p <= FENCE[1] + 1e-9)


def test_velocity_bound_is_reached_not_just_respected(controller) -> None:
    """A target far away drives the nominal velocity to the tightened bound: the state
    constraint is active, so the property test above can fail. On z (no drag) the input can
    reach any speed; on x and y drag caps it at u_bar_max / (K/m) = 1.58 m/s, below v_max."""
    fence_free = build_tube_mpc(controller.config, PAPER_VEHICLE, TS, PAPER_DISTURBANCE, None)
    run = closed_loop(fence_free, 3, np.array([0.0, 0.0, 30.0]), 150, np.array([1.0, 0, 0]))
    v_bar_max = fence_free.design.axes[2].X_bar.upper[1]
    assert np.max(run["x"][:, 2, 1]) > v_bar_max - 0.05
    assert np.max(np.abs(run["x"][:, :, 1])) <= fence_free.config.mpc.v_max_mps + 1e-9


def test_error_stays_in_the_tube_in_propagate_mode() -> None:
    ctl = build_tube_mpc(TubeMpcConfig(), PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE)
    rng = np.random.default_rng(9)
    a = np.array([ax.model.A for ax in ctl.design.axes])
    b = np.array([ax.model.B.reshape(2) for ax in ctl.design.axes])
    hs = [ax.S.halfspaces() for ax in ctl.design.axes]
    x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    for k in range(300):
        t = k * TS
        x_bar = ctl.nominal_state if k else x - ctl._s_center
        assert x_bar is not None
        for i, h in enumerate(hs):
            assert h.contains(x[i] - x_bar[i], tol=1e-9)
        target = np.array([1.0, -1.0, 1.5]) if k < 150 else np.array([-1.0, 1.0, 0.5])
        out = ctl.step(t, estimate(t, x), hold_preview(t, target))
        sigma = rng.uniform(-0.5, 0.6, 3)
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + sigma)[:, None]
        assert out.diagnostics.extra["tube_box_excess"] == 0.0


def test_solver_failure_takes_the_shifted_plan_and_never_raises() -> None:
    good = build_tube_mpc(TubeMpcConfig(), PAPER_VEHICLE, TS, PAPER_DISTURBANCE)
    starved = TubeMpcConfig(mpc=MpcConfig(osqp=OsqpSettings(max_iter=1)))
    bad = TubeMpcController(starved, good.design)
    x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    target = np.array([1.0, 0.5, 1.2])
    first = good.step(0.0, estimate(0.0, x), hold_preview(0.0, target))
    # hand the good plan to the starved controller, then let it fail
    bad._plan_states = good._plan_states
    bad._plan_inputs = good._plan_inputs
    bad._nominal = good._nominal
    bad._plan_age = 0
    x1 = x.copy()
    out = bad.step(TS, estimate(TS, x1), hold_preview(TS, target))
    d = out.diagnostics
    assert d.status.startswith("fallback:") and d.fallback_count == 1
    # the nominal input is the plan's second move; the ancillary law acts about its state
    assert good._plan_inputs is not None and good._plan_states is not None
    e = x1 - good._plan_states[:, 1]
    expected = np.clip(good._plan_inputs[:, 1] - np.sum(good.K * e, axis=1), -3.5, 3.5)
    np.testing.assert_allclose(out.a_world_mps2, expected, atol=1e-12)
    assert first.diagnostics.fallback_count == 0
    # many failures in a row: the plan runs out, the output stays bounded, the count grows
    for k in range(2, 30):
        out = bad.step(k * TS, estimate(k * TS, x1), hold_preview(k * TS, target))
        assert np.all(np.abs(out.a_world_mps2) <= 3.5)
    assert out.diagnostics.fallback_count == 29
    bad.reset()
    assert bad.fallback_count == 0


def test_non_finite_estimate_gives_a_safe_output() -> None:
    ctl = build_tube_mpc(TubeMpcConfig(), PAPER_VEHICLE, TS, PAPER_DISTURBANCE)
    x = np.full((3, 2), np.nan)
    out = ctl.step(0.0, estimate(0.0, x), hold_preview(0.0, np.zeros(3)))
    assert out.diagnostics.status == "fallback:non-finite-estimate"
    np.testing.assert_array_equal(out.a_world_mps2, np.zeros(3))


def test_inscribed_polygon_is_inside_s() -> None:
    d = design_tube(TubeMpcConfig(), (1.9, 1.9, 0.0), TS, PAPER_DISTURBANCE)
    for ax in d.axes:
        poly = inscribed_polygon(ax.S)
        h = ax.S.halfspaces()
        # the polygon's vertices (intersections of consecutive edges) satisfy S's facets
        f, g = poly.F, poly.g
        for i in range(len(g)):
            j = (i + 1) % len(g)
            vtx = np.linalg.solve(np.vstack([f[i], f[j]]), np.array([g[i], g[j]]))
            assert h.contains(vtx, tol=1e-9)
        assert poly.contains(ax.S.center)


def test_model_input_reference_removes_the_tracking_lag_of_a_ramp() -> None:
    """With u_d = a_d + (K/m) v_d in the cost, a constant-velocity reference is tracked with
    a smaller lag than with the paper's ||u||_R (no disturbance)."""
    lags = {}
    for ref in ("zero", "model"):
        cfg = TubeMpcConfig(mpc=MpcConfig(input_reference=ref))
        ctl = build_tube_mpc(cfg, PAPER_VEHICLE, TS, PAPER_DISTURBANCE)
        a = np.array([ax.model.A for ax in ctl.design.axes])
        b = np.array([ax.model.B.reshape(2) for ax in ctl.design.axes])
        x = np.array([[0.0, 0.5], [0.0, 0.0], [1.0, 0.0]])
        for k in range(200):
            t = k * TS
            ts = np.asarray(t + TS * np.arange(NP + 1), dtype=np.float64)
            p = np.column_stack([0.5 * ts, 0 * ts, 1 + 0 * ts])
            v = np.column_stack([0.5 + 0 * ts, 0 * ts, 0 * ts])
            pv = Preview(ts, p, v, np.zeros_like(p), np.zeros(NP + 1))
            out = ctl.step(t, estimate(t, x), pv)
            x = np.einsum("aij,aj->ai", a, x) + b * out.a_world_mps2[:, None]
        lags[ref] = abs(0.5 * 200 * TS - x[0, 0])
    assert lags["model"] < 0.2 * lags["zero"]


@settings(max_examples=6, deadline=None, phases=NO_SHRINK)
@given(
    seed=st.integers(0, 2**31 - 1),
    target=st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-1.0, 3.0)),
)
def test_offset_free_option_keeps_the_constraints(seed, target) -> None:
    cfg = TubeMpcConfig(mpc=MpcConfig(disturbance_model="input", disturbance_filter_gain=0.2))
    ctl = build_tube_mpc(cfg, PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE)
    run = closed_loop(ctl, seed, np.array(target), 120, np.array([1.0, 0.0, 0.0]))
    assert np.all(np.abs(run["u"]) <= 3.5 + 1e-12)
    assert np.all(run["status"] == "ok")
    p, v = run["x"][:, :, 0], run["x"][:, :, 1]
    assert np.all(np.abs(v) <= 2.0 + 1e-9)
    assert np.all(p >= FENCE[0] - 1e-9) and np.all(p <= FENCE[1] + 1e-9)


@pytest.mark.parametrize("mode", ["none", "input", "integral"])
def test_constant_disturbance_offset_with_and_without_the_estimate(mode: str) -> None:
    """Plain form: a constant sigma leaves the ancillary law's offset sigma / K_p (no integral
    action). With the input-disturbance estimate, or the integral ancillary law, the offset
    goes to zero."""
    if mode == "integral":
        cfg = TubeMpcConfig(ancillary="integral")
    else:
        cfg = TubeMpcConfig(mpc=MpcConfig(disturbance_model=mode))
    ctl = build_tube_mpc(cfg, PAPER_VEHICLE, TS, PAPER_DISTURBANCE)
    a = np.array([ax.model.A for ax in ctl.design.axes])
    b = np.array([ax.model.B.reshape(2) for ax in ctl.design.axes])
    x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    target = np.array([0.0, 0.0, 1.0])
    for k in range(900):
        out = ctl.step(k * TS, estimate(k * TS, x), hold_preview(k * TS, target))
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + 0.4)[:, None]
    offset = x[:, 0] - target
    if mode == "none":
        k_p = ctl.K[:, 0]
        np.testing.assert_allclose(offset, 0.4 / k_p, rtol=0.02)
    elif mode == "input":
        assert np.all(np.abs(offset) < 1e-3)
        np.testing.assert_allclose(
            [out.diagnostics.extra[f"d_hat_{c}"] for c in "xyz"], 0.4, atol=1e-3
        )
    else:  # the integrator carries the bias: K_z z = sigma
        assert np.all(np.abs(offset) < 1e-3)
        np.testing.assert_allclose(ctl.K_z * ctl.integrator_state, 0.4, atol=1e-3)


def test_tube_keeps_the_fence_where_plain_mpc_crosses_it() -> None:
    """A constant push at the edge of W toward a wall: the Tube-MPC ends within the fence, and
    close to it (S is tight), while the MPC with untightened constraints crosses it."""
    from groundstation.core.controllers.mpc import build_mpc

    tube = build_tube_mpc(TubeMpcConfig(), PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE)
    plain = build_mpc(MpcConfig(), PAPER_VEHICLE, TS, FENCE)
    a = np.array([ax.model.A for ax in tube.design.axes])
    b = np.array([ax.model.B.reshape(2) for ax in tube.design.axes])
    reached = {}
    for ctl in (tube, plain):
        x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
        top = -np.inf
        for k in range(300):
            out = ctl.step(k * TS, estimate(k * TS, x), hold_preview(k * TS, np.array([3, 0, 1])))
            x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + 0.6)[:, None]
            top = max(top, float(x[0, 0]))
        reached[ctl.name] = top
    assert FENCE[1][0] - 1e-3 < reached["tube-mpc"] <= FENCE[1][0]
    assert reached["mpc"] > FENCE[1][0]


# ---- the integral ancillary law ----

INTEGRAL = TubeMpcConfig(ancillary="integral")


@pytest.fixture(scope="module")
def integral_controller() -> TubeMpcController:
    return build_tube_mpc(INTEGRAL, PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE)


@settings(max_examples=10, deadline=None, phases=NO_SHRINK)
@given(
    seed=st.integers(0, 2**31 - 1),
    target=st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-1.0, 3.0)),
    weights=st.lists(st.floats(0.01, 1.0), min_size=3, max_size=3),
)
def test_integral_form_keeps_the_constraints_and_the_tube(
    integral_controller, seed, target, weights
) -> None:
    """Integral form, sigma in W, e_aug(0) a point of S: |u| <= u_max, |v| <= v_max and the
    geofence hold, the augmented error never leaves S's bounding box and no input saturates
    (so the anti-windup never acts)."""
    w = np.array(weights) / np.sum(weights)
    run = closed_loop(integral_controller, seed, np.array(target), 120, w)
    assert np.all(np.abs(run["u"]) <= 3.5 + 1e-12)
    assert np.all(run["status"] == "ok")
    v, p = run["x"][:, :, 1], run["x"][:, :, 0]
    assert np.all(np.abs(v) <= 2.0 + 1e-9)
    assert np.all(p >= FENCE[0] - 1e-9) and np.all(p <= FENCE[1] + 1e-9)
    assert np.all(run["excess"] <= 1e-12) and np.all(run["holds"] == 0.0)


def test_integral_controller_error_is_the_error_model_and_stays_in_s(integral_controller) -> None:
    """The controller's augmented error (x - x_bar, z) follows e_aug+ = A_K e_aug + (B_d, 0)
    sigma to rounding, tick by tick, so the exact membership proof of test_tube applies to it:
    run here on the controller's own sigma sequence, from reset (e_aug = c_S)."""
    ctl = integral_controller
    ctl.reset()
    axes = ctl.design.axes
    a = np.array([ax.model.A for ax in axes])
    b = np.array([ax.model.B.reshape(2) for ax in axes])
    rng = np.random.default_rng(4)
    x = np.array([[0.0, 0.0], [0.3, 0.0], [1.0, 0.0]])
    sigmas = []
    e_prev = np.array([ax.S.center for ax in axes])  # reset puts e_aug(0) at the centre of S
    for k in range(400):
        t = k * TS
        target = np.array([1.0, -1.0, 1.5]) if k < 200 else np.array([-1.0, 1.0, 0.5])
        out = ctl.step(t, estimate(t, x), hold_preview(t, target))
        sigma = np.where(rng.random(3) < 0.5, -0.5, 0.6)
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + sigma)[:, None]
        x_bar = ctl.nominal_state
        assert x_bar is not None
        e_aug = np.column_stack([x - x_bar, ctl.integrator_state])  # e_aug(k + 1)
        for i, ax in enumerate(axes):
            model_next = ax.A_K @ e_prev[i] + np.r_[ax.model.B.reshape(2), 0.0] * sigma[i]
            np.testing.assert_allclose(e_aug[i], model_next, rtol=0.0, atol=1e-12)
        sigmas.append(sigma)
        e_prev = e_aug
    assert out.diagnostics.extra["integrator_holds"] == 0.0
    seq = np.array(sigmas)
    for i, ax in enumerate(axes):
        # from reset e_aug(0) = c_S (all coefficients 0); e_aug(1) follows sigma(0), ...
        xi0 = np.zeros((1, ax.S.n_generators))
        assert certify_invariance(ax, xi0, seq[:, i : i + 1]) <= 1.0 + 1e-9


def test_anti_windup_holds_the_integrator_while_the_input_saturates() -> None:
    """A push outside W (5 m/s^2 on x, more than u_max) for 2 s: u_x sits on the limit, the x
    integrator does not move while it does, the holds are counted; once the push ends the
    vehicle returns to the target. The swing past the target stays small against the 1.5 m
    excursion (~12 %; the same run integrating through the saturation swings ~84 %, -1.24 m)."""
    ctl = build_tube_mpc(INTEGRAL, PAPER_VEHICLE, TS, PAPER_DISTURBANCE)
    axes = ctl.design.axes
    a = np.array([ax.model.A for ax in axes])
    b = np.array([ax.model.B.reshape(2) for ax in axes])
    x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    target = np.array([0.0, 0.0, 1.0])
    push = np.array([5.0, 0.0, 0.0])
    saturated_ticks, frozen = 0, True
    p_after = []
    for k in range(600):
        z_before = ctl.integrator_state
        out = ctl.step(k * TS, estimate(k * TS, x), hold_preview(k * TS, target))
        sigma = push if 30 <= k < 90 else np.zeros(3)
        if abs(out.a_world_mps2[0]) >= 3.5:
            saturated_ticks += 1
            frozen &= ctl.integrator_state[0] == z_before[0]
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + sigma)[:, None]
        if k >= 90:
            p_after.append(x[0, 0])
    assert saturated_ticks > 30 and frozen
    assert ctl.integrator_holds >= saturated_ticks
    assert out.diagnostics.extra["integrator_holds"] == float(ctl.integrator_holds)
    p_after_arr = np.array(p_after)
    peak = float(np.max(p_after_arr))
    assert peak > 1.0  # pushed far out of the tube
    assert np.min(p_after_arr) > -0.2 * peak
    assert abs(p_after_arr[-1]) < 1e-3


def test_integral_form_survives_solver_failure() -> None:
    good = build_tube_mpc(INTEGRAL, PAPER_VEHICLE, TS, PAPER_DISTURBANCE)
    starved = TubeMpcConfig(ancillary="integral", mpc=MpcConfig(osqp=OsqpSettings(max_iter=1)))
    bad = TubeMpcController(starved, good.design)
    x = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    for k in range(40):
        out = bad.step(k * TS, estimate(k * TS, x), hold_preview(k * TS, np.array([1, 0.5, 1.2])))
        assert np.all(np.abs(out.a_world_mps2) <= 3.5) and np.all(np.isfinite(out.a_world_mps2))
    assert out.diagnostics.fallback_count == 40
    assert np.all(np.isfinite(bad.integrator_state))
    bad.reset()
    np.testing.assert_allclose(bad.integrator_state, [ax.S.center[2] for ax in good.design.axes])


def test_integral_form_rejects_the_optimized_initial_state() -> None:
    with pytest.raises(ControllerConfigError, match="propagate"):
        TubeMpcConfig(ancillary="integral", initial_nominal="optimize")


def test_the_integral_start_cancels_the_centre_of_w() -> None:
    """From reset the integral law cancels sigma = centre of W ((lo + hi) / 2 = 0.05 m/s^2 for
    the paper's W): a perfect hover under exactly that sigma stays exact; under any other
    constant sigma the drift is the integral loop's answer to the difference, linear in it
    (sigma = 0 and sigma = 0.1 drift as mirror images), inside the tube, and it dies out. This
    is the RotorPy campaign's nominal-hover transient (sigma = 0 there)."""
    ctl = build_tube_mpc(INTEGRAL, PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE)
    axes = ctl.design.axes
    a = np.array([ax.model.A for ax in axes])
    b = np.array([ax.model.B.reshape(2) for ax in axes])
    centre = (np.array(PAPER_DISTURBANCE.sigma_lower_mps2) + PAPER_DISTURBANCE.sigma_upper_mps2) / 2
    np.testing.assert_allclose(ctl.K_z * ctl.integrator_state, centre, rtol=1e-9)
    hover = np.array([0.0, 0.0, 1.0])

    def drift(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        ctl.reset()
        x = np.column_stack([hover, np.zeros(3)])
        errors, first_u, excess = [], None, 0.0
        for k in range(300):
            out = ctl.step(k * TS, estimate(k * TS, x), hold_preview(k * TS, hover))
            first_u = out.a_world_mps2 if first_u is None else first_u
            excess = max(excess, out.diagnostics.extra["tube_box_excess"])
            x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + sigma)[:, None]
            errors.append(x[:, 0] - hover)
        assert first_u is not None
        return np.array(errors), first_u, excess

    e_centre, u_centre, _ = drift(centre)
    np.testing.assert_allclose(u_centre, -centre, atol=1e-4)  # u_bar ~ 0: the integrator's term
    assert np.max(np.abs(e_centre)) < 1e-9
    e_zero, _, excess_zero = drift(np.zeros(3))
    e_twice, _, excess_twice = drift(2.0 * centre)
    np.testing.assert_allclose(e_zero, -e_twice, rtol=0.0, atol=1e-9)
    peak = np.max(np.abs(e_zero), axis=0)
    assert np.all(peak > 1e-3) and excess_zero <= 1e-12 and excess_twice <= 1e-12
    assert np.all(np.abs(e_zero[-1]) < 0.1 * peak)
