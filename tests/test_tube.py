"""The offline tube: K, S (invariance over >= 1e4 steps, tightness), tightened sets vs LPs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog
from tube_certificate import certify_invariance, disturbance_sequences, unit_input

from groundstation.core.axis_model import discretize_axis
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.controllers.mpc_config import MpcConfig, TubeMpcConfig
from groundstation.core.lqr_design import dlqr
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.sets import Zonotope
from groundstation.core.tube import PAPER_DISTURBANCE, DisturbanceSet, design_tube
from groundstation.errors import CalibrationError, ControllerConfigError

TS = 1.0 / 30.0
DRAG = drag_per_s_of(PAPER_VEHICLE)
FENCE = (np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5]))


@pytest.fixture(scope="module")
def design():
    return design_tube(TubeMpcConfig(), DRAG, TS, PAPER_DISTURBANCE, FENCE)


def lp_max(z: Zonotope, eta: np.ndarray) -> float:
    g = z.generators
    res = linprog(
        -(g.T @ eta),
        bounds=[(-1.0, 1.0)] * g.shape[1],
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    assert res.status == 0
    return float(eta @ z.center - res.fun)


def test_gain_is_the_lqr_of_the_discretized_axis(design) -> None:
    for ax, drag in zip(design.axes, DRAG, strict=True):
        model = discretize_axis(drag, TS)
        k, _ = dlqr(model.A, model.B, np.diag([3.0, 1.0]), np.array([[0.1]]))
        np.testing.assert_allclose(ax.K, k)
        assert np.max(np.abs(np.linalg.eigvals(ax.A_K))) < 1.0
        # W is the segment B_d [-0.5, 0.6]
        np.testing.assert_allclose(ax.W.support(np.array([0.0, 1.0])), 0.6 * model.B[1, 0])
        np.testing.assert_allclose(ax.W.support(np.array([0.0, -1.0])), 0.5 * model.B[1, 0])


def test_error_stays_in_s_for_ten_thousand_steps(design) -> None:
    """e+ = A_K e + w with w in W: e never leaves S (exact H-representation), 10^4 steps."""
    rng = np.random.default_rng(2024)
    n_traj, n_steps = 12, 10_000
    for ax in design.axes:
        s = ax.S
        h = s.halfspaces()
        b = ax.model.B.reshape(2)
        lo, hi = ax.sigma_bounds_mps2
        v = s.vertices_2d()
        # start at vertices of S and at random convex combinations of them
        idx = rng.integers(0, v.shape[0], size=(n_traj, 3))
        wts = rng.dirichlet(np.ones(3), size=n_traj)
        e = np.einsum("tk,tkd->td", wts, v[idx])
        e[: n_traj // 3] = v[rng.integers(0, v.shape[0], size=n_traj // 3)]
        worst = -np.inf
        f_t = np.ascontiguousarray(h.F.T)
        # disturbance sequences: uniform, extremes (bang-bang), and slowly switching extremes
        switch = rng.integers(20, 200, size=n_traj)
        steps = np.arange(n_steps)[:, None]
        uniform = rng.uniform(lo, hi, size=(n_steps, n_traj))
        bang = np.where(rng.random((n_steps, n_traj)) < 0.5, lo, hi)
        slow = np.where((steps // switch) % 2 == 0, lo, hi)
        kind = np.arange(n_traj) % 3
        sigma = np.where(kind == 0, uniform, np.where(kind == 1, bang, slow))
        a_t = ax.A_K.T
        for k in range(n_steps):
            e = e @ a_t + np.outer(sigma[k], b)
            worst = max(worst, float((e @ f_t - h.g).max()))
        assert worst <= 1e-9, ax.axis


def test_s_is_within_epsilon_of_the_inner_estimate_and_reached(design) -> None:
    rng = np.random.default_rng(5)
    d = rng.normal(size=(500, 2))
    for ax in design.axes:
        m = ax.mrpi
        assert m.epsilon <= TubeMpcConfig().mrpi_epsilon
        gap = m.outer.support_many(d) - m.inner.support_many(d)
        assert np.all(gap >= -1e-12)
        assert np.all(gap <= m.epsilon * np.sum(np.abs(d), axis=1) + 1e-12)
        # not loose: the worst-case disturbance for "largest position error" drives e to
        # within epsilon of S's bound (so S is no bigger than what the disturbance can do)
        eta = np.array([1.0, 0.0])
        e = np.zeros(2)
        lo, hi = ax.sigma_bounds_mps2
        n = 3000
        powers = [np.eye(2)]
        for _ in range(n):
            powers.append(ax.A_K @ powers[-1])
        b = ax.model.B.reshape(2)
        for k in range(n):
            gain = float(eta @ powers[n - 1 - k] @ b)
            e = ax.A_K @ e + b * (hi if gain > 0 else lo)
        assert e[0] >= ax.S_box.upper[0] - m.epsilon - 1e-9
        assert e[0] <= ax.S_box.upper[0] + 1e-12


def test_tightened_constraints_match_direct_lps(design) -> None:
    cfg = TubeMpcConfig()
    for i, ax in enumerate(design.axes):
        s = ax.S
        ex, ev = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        k = ax.K.reshape(2)
        verts = s.vertices_2d()
        # Two independent computations of max over S: an LP over the generator weights (HiGHS,
        # to its ~1e-8 tolerance on these 1e3-generator sets) and vertex enumeration (exact up
        # to rounding).
        for name, lp_tol in (("lp", 1e-7), ("vertices", 1e-10)):

            def h(
                eta: np.ndarray, name: str = name, s: Zonotope = s, verts: np.ndarray = verts
            ) -> float:
                return lp_max(s, eta) if name == "lp" else float(np.max(verts @ eta))

            v_max, u_max = cfg.mpc.v_max_mps, cfg.mpc.u_max_mps2
            assert ax.X_bar.upper[1] == pytest.approx(v_max - h(ev), abs=lp_tol)
            assert ax.X_bar.lower[1] == pytest.approx(-v_max + h(-ev), abs=lp_tol)
            assert ax.X_bar.upper[0] == pytest.approx(FENCE[1][i] - h(ex), abs=lp_tol)
            assert ax.X_bar.lower[0] == pytest.approx(FENCE[0][i] + h(-ex), abs=lp_tol)
            # u = u_bar - K e must stay in [-u_max, u_max] for every e in S
            assert ax.U_bar.upper[0] == pytest.approx(u_max - h(-k), abs=lp_tol)
            assert ax.U_bar.lower[0] == pytest.approx(-u_max + h(k), abs=lp_tol)


def test_tube_halfwidth_bounds_the_position_error(design) -> None:
    hw = design.tube_halfwidth_m
    assert hw.shape == (3,)
    for a, ax in enumerate(design.axes):
        v = ax.S.vertices_2d()
        assert np.max(np.abs(v[:, 0])) == pytest.approx(hw[a], abs=1e-12)


def test_without_geofence_position_is_unbounded() -> None:
    d = design_tube(TubeMpcConfig(), DRAG, TS, PAPER_DISTURBANCE)
    assert np.isinf(d.axes[0].X_bar.upper[0]) and np.isinf(d.axes[0].X_bar.lower[0])


def one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_tube_too_large_for_the_velocity_bound_fails_at_design() -> None:
    big = DisturbanceSet((-20.0,) * 3, (20.0,) * 3, origin="dist.toml")
    with pytest.raises(ControllerConfigError) as exc:
        design_tube(TubeMpcConfig(), DRAG, TS, big)
    msg = one_line(exc)
    assert "v_max_mps" in msg and "empty" in msg and "dist.toml" in msg


def test_tube_too_large_for_the_inputs_fails_at_design() -> None:
    cfg = TubeMpcConfig(mpc=MpcConfig(v_max_mps=1e3))
    big = DisturbanceSet((-3.0,) * 3, (3.0,) * 3, origin="dist.toml")
    with pytest.raises(ControllerConfigError) as exc:
        design_tube(cfg, DRAG, TS, big)
    assert "u_max_mps2" in one_line(exc)


def test_geofence_narrower_than_the_tube_fails_at_design() -> None:
    fence = (np.array([-0.05, -2.0, 0.0]), np.array([0.05, 2.0, 2.0]))
    with pytest.raises(ControllerConfigError) as exc:
        design_tube(TubeMpcConfig(), DRAG, TS, PAPER_DISTURBANCE, fence)
    assert "position bounds on x" in one_line(exc)


def test_non_stabilizing_ancillary_gain_fails_at_design() -> None:
    cfg = TubeMpcConfig(ancillary_q=((0.0, 0.0), (0.0, 0.0)))
    with pytest.raises(ControllerConfigError) as exc:
        design_tube(cfg, DRAG, TS, PAPER_DISTURBANCE)
    assert "axis" in one_line(exc)


def test_empty_disturbance_set_is_rejected() -> None:
    with pytest.raises(CalibrationError) as exc:
        DisturbanceSet((-0.5, 0.7, -0.5), (0.6, 0.6, 0.6), origin="dist.toml")
    assert "empty" in one_line(exc) and "on y" in str(exc.value)


def test_asymmetric_disturbance_shifts_the_tube_centre(design) -> None:
    ax = design.axes[0]
    mid = 0.5 * sum(ax.sigma_bounds_mps2)
    expected = np.linalg.solve(np.eye(2) - ax.A_K, ax.model.B.reshape(2) * mid)
    np.testing.assert_allclose(ax.S.center, expected, atol=1e-15)
    assert ax.S.center[0] > 0.0


def test_offset_free_option_builds_the_tube_for_sigma_minus_its_estimate() -> None:
    cfg = TubeMpcConfig(mpc=MpcConfig(disturbance_model="input"))
    d = design_tube(cfg, DRAG, TS, PAPER_DISTURBANCE)
    plain = design_tube(TubeMpcConfig(), DRAG, TS, PAPER_DISTURBANCE)
    for ax, ax0 in zip(d.axes, plain.axes, strict=True):
        b = ax.model.B.reshape(2)
        # sigma - d_hat with both in [-0.5, 0.6]: [-1.1, 1.1]
        assert ax.W.support(np.array([0.0, 1.0])) == pytest.approx(1.1 * b[1])
        assert ax.W.support(np.array([0.0, -1.0])) == pytest.approx(1.1 * b[1])
        assert ax.S_box.upper[0] > 1.5 * ax0.S_box.upper[0]
        # u = u_bar - K e - d_hat in U for all e in S, d_hat in [-0.5, 0.6]
        verts = ax.S.vertices_2d()
        k = ax.K.reshape(2)
        assert ax.U_bar.upper[0] == pytest.approx(3.5 - float(np.max(-verts @ k)) - 0.5)
        assert ax.U_bar.lower[0] == pytest.approx(-3.5 + float(np.max(verts @ k)) + 0.6)


# ---- the integral form: the tube of the error system augmented with z = sum Ts (p - p_bar) ----

INTEGRAL = TubeMpcConfig(ancillary="integral")


@pytest.fixture(scope="module")
def integral_design():
    return design_tube(INTEGRAL, DRAG, TS, PAPER_DISTURBANCE, FENCE)


def test_integral_gain_is_the_lqr_of_the_augmented_error_system(integral_design) -> None:
    for ax, drag in zip(integral_design.axes, DRAG, strict=True):
        model = discretize_axis(drag, TS)
        a_aug = np.block([[model.A, np.zeros((2, 1))], [np.array([[TS, 0.0, 1.0]])]])
        b_aug = np.vstack([model.B, [[0.0]]])
        # the default integrator weight is the position weight (the rule stated in the config)
        q_aug = np.diag([3.0, 1.0, 3.0])
        k, _ = dlqr(a_aug, b_aug, q_aug, np.array([[0.1]]))
        np.testing.assert_allclose(ax.K, k)
        np.testing.assert_allclose(ax.A_K, a_aug - b_aug @ k)
        assert ax.error_dim == 3 and ax.integral_weight == 3.0
        assert np.max(np.abs(np.linalg.eigvals(ax.A_K))) < 1.0
        # W only on (p, v): the segment (B_d, 0) [-0.5, 0.6]
        assert ax.W.dim == 3 and np.all(ax.W.generators[2] == 0.0) and ax.W.center[2] == 0.0
        np.testing.assert_allclose(ax.W.support(np.array([0.0, 1.0, 0.0])), 0.6 * model.B[1, 0])
        # the proportional gain is kept for the nominal fallback
        k2, _ = dlqr(model.A, model.B, np.diag([3.0, 1.0]), np.array([[0.1]]))
        np.testing.assert_allclose(ax.K_proportional, k2)


def test_integral_weight_is_configurable() -> None:
    d = design_tube(
        TubeMpcConfig(ancillary="integral", ancillary_integral_weight=12.0),
        DRAG,
        TS,
        PAPER_DISTURBANCE,
    )
    base = design_tube(INTEGRAL, DRAG, TS, PAPER_DISTURBANCE)
    # a heavier integrator weight gives a larger K_z
    assert d.axes[0].K[0, 2] > base.axes[0].K[0, 2] and d.axes[0].integral_weight == 12.0


def test_certificate_also_proves_the_proportional_tube(design) -> None:
    """The same membership proof on the 2-D tube (checked there by its H-representation)."""
    rng = np.random.default_rng(11)
    ax = design.axes[0]
    n_gen = ax.S.n_generators
    xi0 = np.where(rng.random((6, n_gen)) < 0.5, -1.0, 1.0)
    sigma = disturbance_sequences(rng, *ax.sigma_bounds_mps2, 2000, 6)
    assert certify_invariance(ax, xi0, sigma) <= 1.0 + 1e-9


def test_augmented_error_stays_in_s_for_ten_thousand_steps(integral_design) -> None:
    """e_aug+ = A_K e_aug + w, w in W, from vertices and interior points of S: a membership
    proof (coefficients in [-1, 1]) at every one of 10^4 steps, per axis."""
    rng = np.random.default_rng(2025)
    n_traj, n_steps = 9, 10_000
    for ax in integral_design.axes:
        n_gen = ax.S.n_generators
        xi0 = rng.uniform(-1.0, 1.0, size=(n_traj, n_gen))
        xi0[: n_traj // 3] = np.sign(xi0[: n_traj // 3])  # vertices of S
        sigma = disturbance_sequences(rng, *ax.sigma_bounds_mps2, n_steps, n_traj)
        assert certify_invariance(ax, xi0, sigma) <= 1.0 + 1e-9, ax.axis


def test_augmented_tube_is_invariant_along_many_directions(integral_design) -> None:
    """A_K S (+) W inside S iff h(A_K S (+) W) <= h(S) in every direction; 5000 of them, plus
    an LP (HiGHS, independent of the support function) on S's extreme points moved one step
    by the extreme disturbances (points on or near the boundary: the hardest case)."""
    rng = np.random.default_rng(8)
    d = rng.normal(size=(5000, 3))
    for ax in integral_design.axes:
        s = ax.S
        image = s.linear_map(ax.A_K).minkowski_sum(ax.W)
        h_s = s.support_many(d)
        assert np.all(image.support_many(d) <= h_s + 1e-12 * (1.0 + np.abs(h_s)))
        for eta in rng.normal(size=(4, 3)):
            vertex = s.center + s.generators @ np.sign(s.generators.T @ eta)
            for sig in ax.sigma_bounds_mps2:
                assert lp_gauge_at_most(s, ax.A_K @ vertex + unit_input(ax) * sig, 1.0 + 1e-5)


def lp_gauge_at_most(z: Zonotope, x: np.ndarray, bound: float) -> bool:
    """Whether c + (x - c) / bound is in Z, i.e. min ||xi||_inf over c + G xi = x is <= bound
    (HiGHS feasibility). On points of the boundary of these 2000-generator sets (generators
    from 1e-8 to 1e-2) HiGHS is good to ~1e-6, so callers allow 1e-5; the exact proof is
    :func:`certify_invariance`."""
    g = z.generators
    res = linprog(
        np.zeros(g.shape[1]),
        A_eq=g,
        b_eq=(x - z.center) / bound,
        bounds=[(-1.0, 1.0)] * g.shape[1],
        method="highs",
    )
    return bool(res.status == 0)


def test_augmented_tube_is_within_epsilon_and_reached(integral_design) -> None:
    rng = np.random.default_rng(6)
    d = rng.normal(size=(500, 3))
    for ax in integral_design.axes:
        m = ax.mrpi
        assert m.epsilon <= INTEGRAL.mrpi_epsilon
        gap = m.outer.support_many(d) - m.inner.support_many(d)
        assert np.all(gap >= -1e-12)
        assert np.all(gap <= m.epsilon * np.sum(np.abs(d), axis=1) + 1e-12)
        # the worst-case sequence for the largest position error / integrator state reaches
        # S's bound to within epsilon
        lo, hi = ax.sigma_bounds_mps2
        b = unit_input(ax)
        n = 3000
        powers = [np.eye(3)]
        for _ in range(n):
            powers.append(ax.A_K @ powers[-1])
        for j in (0, 2):
            eta = np.eye(3)[j]
            e = np.zeros(3)
            for k in range(n):
                gain = float(eta @ powers[n - 1 - k] @ b)
                e = ax.A_K @ e + b * (hi if gain > 0 else lo)
            assert e[j] >= ax.S_box.upper[j] - m.epsilon - 1e-9
            assert e[j] <= ax.S_box.upper[j] + 1e-12


def test_integral_tightened_constraints_match_direct_lps(integral_design) -> None:
    cfg = INTEGRAL
    for i, ax in enumerate(integral_design.axes):
        s = ax.S
        ex, ev = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        k = ax.K.reshape(3)
        v_max, u_max = cfg.mpc.v_max_mps, cfg.mpc.u_max_mps2
        tol = 1e-7
        assert ax.X_bar.upper[1] == pytest.approx(v_max - lp_max(s, ev), abs=tol)
        assert ax.X_bar.lower[1] == pytest.approx(-v_max + lp_max(s, -ev), abs=tol)
        assert ax.X_bar.upper[0] == pytest.approx(FENCE[1][i] - lp_max(s, ex), abs=tol)
        assert ax.X_bar.lower[0] == pytest.approx(FENCE[0][i] + lp_max(s, -ex), abs=tol)
        # u = u_bar - K_aug e_aug in [-u_max, u_max] for every e_aug in S
        assert ax.U_bar.upper[0] == pytest.approx(u_max - lp_max(s, -k), abs=tol)
        assert ax.U_bar.lower[0] == pytest.approx(-u_max + lp_max(s, k), abs=tol)


def test_integral_form_centres_the_position_error(integral_design, design) -> None:
    """W's mid-point (+0.05 m/s^2) leaves a steady position error under the proportional law;
    the integrator removes it: S's centre is 0 in (p, v) and K_z z_c = the mid-point."""
    for ax, ax0 in zip(integral_design.axes, design.axes, strict=True):
        mid = 0.5 * sum(ax.sigma_bounds_mps2)
        assert abs(ax.S.center[0]) < 1e-12 and abs(ax.S.center[1]) < 1e-12
        assert ax.K[0, 2] * ax.S.center[2] == pytest.approx(mid, rel=1e-9)
        assert ax0.S.center[0] > 0.0
        assert ax.S_box.upper[0] == pytest.approx(-ax.S_box.lower[0], rel=1e-9)
        # the position tube stays within 15 % of the proportional one; X_bar uses proj_(p,v) S
        assert ax.S_box.upper[0] < 1.15 * ax0.S_box.upper[0]
        pv = ax.S_pv.interval_hull()
        np.testing.assert_allclose(ax.X_bar.upper, ax.X.upper - pv.upper)


def test_integral_form_needs_a_stabilizing_proportional_gain_too() -> None:
    """The integral form keeps the proportional LQR for the nominal fallback, so a Q_anc
    without a stabilizing solution fails at design there too."""
    cfg = TubeMpcConfig(
        ancillary="integral", ancillary_q=((0.0, 0.0), (0.0, 0.0)), ancillary_integral_weight=1.0
    )
    with pytest.raises(ControllerConfigError) as exc:
        design_tube(cfg, DRAG, TS, PAPER_DISTURBANCE)
    assert "ancillary_q" in one_line(exc) and "axis x" in str(exc.value)


TS_120 = 1.0 / 120.0
"""The mocap rate: Tube-MPC's fastest control period."""


@pytest.fixture(scope="module", params=["proportional", "integral"])
def design_120(request):
    cfg = TubeMpcConfig(ancillary=request.param)
    return design_tube(cfg, DRAG, TS_120, PAPER_DISTURBANCE, FENCE)


def test_tube_at_120_hz_is_computed_at_that_period_and_invariant(design_120) -> None:
    """At Ts = 1/120 s: the model, W = B_d(Ts) [lo, hi] and the integrator step are those of
    that period; A_K S (+) W inside S along 3000 directions, and the membership certificate
    over 10^4 steps (83 s at 120 Hz) from vertices and interior points of S."""
    rng = np.random.default_rng(120)
    for ax, drag in zip(design_120.axes, DRAG, strict=True):
        model = discretize_axis(drag, TS_120)
        assert ax.model.period_s == TS_120
        np.testing.assert_allclose(ax.model.A, model.A, rtol=1e-14)
        np.testing.assert_allclose(ax.model.B, model.B, rtol=1e-14)
        n = ax.error_dim
        e_v = np.zeros(n)
        e_v[1] = 1.0
        np.testing.assert_allclose(ax.W.support(e_v), 0.6 * model.B[1, 0], rtol=1e-12)
        np.testing.assert_allclose(ax.W.support(-e_v), 0.5 * model.B[1, 0], rtol=1e-12)
        if n == 3:  # z+ = z + Ts (p - p_bar): A_aug = A_K + B_aug K
            a_aug = ax.A_K + unit_input(ax)[:, None] @ ax.K
            np.testing.assert_allclose(a_aug[2], [TS_120, 0.0, 1.0], atol=1e-12)
        assert np.max(np.abs(np.linalg.eigvals(ax.A_K))) < 1.0
        s = ax.S
        d = rng.normal(size=(3000, n))
        h_s = s.support_many(d)
        image = s.linear_map(ax.A_K).minkowski_sum(ax.W)
        assert np.all(image.support_many(d) <= h_s + 1e-12 * (1.0 + np.abs(h_s))), ax.axis
        xi0 = rng.uniform(-1.0, 1.0, size=(6, s.n_generators))
        xi0[:2] = np.sign(xi0[:2])  # vertices of S
        sigma = disturbance_sequences(rng, *ax.sigma_bounds_mps2, 10_000, 6)
        assert certify_invariance(ax, xi0, sigma) <= 1.0 + 1e-9, ax.axis
