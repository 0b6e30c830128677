"""Control at the mocap rate: the MPC horizon kept in time, the QP kept small by move blocking,
the tube at 1/120 s, and short 120 Hz fast-sim flights with Tube-MPC."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.controllers_loader import parse_controllers
from groundstation.config.mission_loader import load_mission
from groundstation.core.axis_model import discretize_axis
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.controllers.mpc_config import HorizonSteps, MpcConfig, OsqpSettings
from groundstation.core.controllers.qp import AxisQpData, CondensedTrackingQp, axis_prediction
from groundstation.core.controllers.registry import make_controller
from groundstation.core.missions import Reference
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.sets import Box
from groundstation.errors import ControllerConfigError
from groundstation.sim.fast_sim import SimSetup, run_sim

REPO = Path(__file__).resolve().parents[1]
TS_30 = 1.0 / 30.0
TS_120 = 1.0 / 120.0


def test_default_horizon_at_30_hz_is_the_configured_steps() -> None:
    """At the design rate the step counts are used as given: Np = 10, Nc = 5, no blocking."""
    cfg = load_calibration(REPO / "calibration").controllers
    for mpc in (cfg.mpc, cfg.tube_mpc.mpc):
        assert mpc.design_rate_hz == 30.0
        assert mpc.horizon_at(TS_30) == HorizonSteps(10, 5, 1)
        assert mpc.horizon_s == pytest.approx(1.0 / 3.0, rel=1e-15)
        # the offset-free filter gain is the configured one, not a recomputed equal value
        assert mpc.filter_gain_at(TS_30) is mpc.disturbance_filter_gain
    mission = load_mission(REPO / "missions" / "circle.toml")
    for name in ("mpc", "tube-mpc"):
        ctl = make_controller(name, cfg, PAPER_VEHICLE, mission)
        assert ctl.horizon_steps == 10
        assert (ctl.qp.np_, ctl.qp.nc, ctl.qp.block_steps) == (10, 5, 1)


@pytest.mark.parametrize(
    ("rate_hz", "steps"),
    [
        (60.0, HorizonSteps(20, 5, 2)),
        (120.0, HorizonSteps(40, 5, 4)),
        (15.0, HorizonSteps(5, 5, 1)),
    ],
)
def test_horizon_keeps_its_time_at_other_rates(rate_hz: float, steps: HorizonSteps) -> None:
    cfg = MpcConfig()
    got = cfg.horizon_at(1.0 / rate_hz)
    assert got == steps
    assert got.prediction_steps / rate_hz == pytest.approx(cfg.horizon_s, rel=1e-12)
    if rate_hz >= cfg.design_rate_hz:  # below it moves are not merged (b = 1, Nc <= Np)
        assert got.input_steps / rate_hz == pytest.approx(5.0 / 30.0, rel=1e-12)


def test_horizon_shorter_than_two_periods_is_a_one_line_error() -> None:
    cfg = MpcConfig(horizon_np=2, control_horizon_nc=1, source="controllers.toml: mpc.")
    with pytest.raises(ControllerConfigError) as err:
        cfg.horizon_at(1.0 / 10.0)  # 2 steps of 1/30 s = 0.67 of a 0.1 s period
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("controllers.toml: mpc.horizon_np = 2")
    assert ">= 2 control periods" in msg


def test_design_rate_is_read_and_checked_by_the_loader() -> None:
    text = (REPO / "calibration" / "controllers.toml").read_text()
    assert text.count("design_rate_hz = 30.0") == 2
    c = parse_controllers(text.replace("design_rate_hz = 30.0", "design_rate_hz = 120.0"), "c.toml")
    assert c.mpc.design_rate_hz == 120.0 and c.tube_mpc.mpc.design_rate_hz == 120.0
    assert c.mpc.horizon_at(TS_120) == HorizonSteps(10, 5, 1)
    with pytest.raises(ControllerConfigError) as err:
        parse_controllers(
            text.replace("design_rate_hz = 30.0", "design_rate_hz = 0.0", 1), "c.toml"
        )
    assert "mpc.design_rate_hz" in str(err.value) and "\n" not in str(err.value)


def test_filter_gain_keeps_its_decay_per_second() -> None:
    cfg = MpcConfig(disturbance_model="input", disturbance_filter_gain=0.05)
    g = cfg.filter_gain_at(TS_120)
    assert 0.0 < g < 0.05
    assert (1.0 - g) ** 120 == pytest.approx((1.0 - 0.05) ** 30, rel=1e-12)


def _blocking_map(nc: int, block: int) -> np.ndarray:
    m = np.zeros((nc * block, nc))
    for i in range(nc * block):
        m[i, i // block] = 1.0
    return m


def test_blocked_prediction_is_the_unblocked_one_with_moves_repeated() -> None:
    model = discretize_axis(0.3, TS_120)
    blocked = axis_prediction(model, 40, 5, 4)
    free = axis_prediction(model, 40, 20, 1)
    np.testing.assert_allclose(blocked.gamma, free.gamma @ _blocking_map(5, 4), atol=1e-15)
    np.testing.assert_allclose(blocked.phi, free.phi, atol=0.0)


def test_blocked_qp_matches_a_direct_least_squares_solve() -> None:
    """Unconstrained, the QP's moves minimize sum_i ||x_i - xd_i||_Q + ||x_Np - xd_Np||_P +
    sum over the 20 periods of the moves R (u - ud)^2 (each move counted over its 4 periods):
    compared with numpy's least squares on the same cost built independently."""
    q = np.diag([3.0, 1.0])
    r = 0.1
    p_term = np.array([[40.0, 5.0], [5.0, 3.0]])
    axes = tuple(
        AxisQpData(
            model=discretize_axis(d, TS_120),
            terminal_weight=p_term,
            state_bounds=Box(np.array([-np.inf, -np.inf]), np.array([np.inf, np.inf])),
            input_bounds=Box(np.array([-1e3]), np.array([1e3])),
            initial_set=None,
        )
        for d in (0.2, 0.3, 0.4)
    )
    settings = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
    qp = CondensedTrackingQp((axes[0], axes[1], axes[2]), 40, 5, q, r, settings, 4)
    assert qp.n_variables == 15 and qp.input_steps == 20
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(3, 2))
    xd = rng.normal(size=(3, 80))
    ud = rng.normal(size=(3, 20))
    sol = qp.solve(x0, xd, ud)
    assert sol.result.ok
    m = _blocking_map(5, 4)
    for a, ax in enumerate(axes):
        # rows of sqrt-weighted residuals: predictions x_i = A^i x0 + sum_j A^(i-1-j) B u_j
        a_d, b_d = ax.model.A, ax.model.B.reshape(2)
        n_in = 40
        pred_u = np.zeros((80, n_in))
        pred_x = np.zeros(80)
        x = x0[a].copy()
        for i in range(1, 41):
            x = a_d @ x
            pred_x[2 * (i - 1) : 2 * i] = x
            for j in range(i):
                pred_u[2 * (i - 1) : 2 * i, j] = np.linalg.matrix_power(a_d, i - 1 - j) @ b_d
        # inputs after the 20 free periods hold the last move
        u_map = np.vstack([m, np.tile(m[-1], (n_in - 20, 1))])
        weights = [q] * 39 + [p_term]
        rows, rhs = [], []
        for i, w in enumerate(weights):
            chol = np.linalg.cholesky(w).T
            rows.append(chol @ pred_u[2 * i : 2 * i + 2] @ u_map)
            rhs.append(chol @ (xd[a, 2 * i : 2 * i + 2] - pred_x[2 * i : 2 * i + 2]))
        rows.append(np.sqrt(r) * m)
        rhs.append(np.sqrt(r) * ud[a])
        best, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
        np.testing.assert_allclose(sol.moves[a], best, atol=1e-6)


def test_tube_mpc_at_120_hz_is_designed_at_that_period() -> None:
    cfg = load_calibration(REPO / "calibration").controllers
    mission = replace(load_mission(REPO / "missions" / "circle.toml"), rate_hz=120.0)
    ctl = make_controller("tube-mpc", cfg, PAPER_VEHICLE, mission)
    assert ctl.period_s == pytest.approx(TS_120, rel=1e-15)
    assert ctl.horizon_steps == 40 and ctl.qp.n_variables == 15 and ctl.qp.block_steps == 4
    for ax, drag in zip(ctl.design.axes, drag_per_s_of(PAPER_VEHICLE), strict=True):
        ref = discretize_axis(drag, TS_120)
        np.testing.assert_allclose(ax.model.A, ref.A, rtol=1e-14)
        np.testing.assert_allclose(ax.model.B, ref.B, rtol=1e-14)
        # the integrator of the ancillary law sums Ts (p - p_bar) at 1/120 s
        assert ax.ancillary == "integral"
    assert ctl._ts == pytest.approx(TS_120, rel=1e-15)


def _fly(kind: str, duration_s: float) -> tuple[float, float, int, int]:
    """(max |p - p_ref| after 2 s, final height, ticks, fallbacks) of a short 120 Hz flight."""
    cal = load_calibration(REPO / "calibration")
    mission = replace(
        load_mission(REPO / "missions" / f"{kind}.toml"), rate_hz=120.0, duration_s=duration_s
    )
    ref = Reference(mission)
    errs: list[float] = []

    def hook(t_s, _tick, state) -> None:
        if t_s >= 2.0:
            p_ref = ref.preview(t_s, TS_120, 0).p_world_m[0]
            errs.append(float(np.linalg.norm(np.asarray(state.p_world_m) - p_ref)))

    res = run_sim(SimSetup(mission, "tube-mpc", 0, cal.params, cal.controllers), None, None, hook)
    return max(errs), float(res.final_state.p_world_m[2]), res.ticks, res.fallback_count


def test_takeoff_at_120_hz_flies() -> None:
    err, z_end, ticks, fallbacks = _fly("takeoff", 5.0)
    assert fallbacks == 0
    assert ticks >= 120 * 5
    assert abs(z_end - 1.0) < 0.03
    assert err < 0.1  # 0.05 m flown (seed 0): the smoothed step, after its first 2 s


def test_circle_at_120_hz_tracks() -> None:
    err, _, ticks, fallbacks = _fly("circle", 6.0)
    assert fallbacks == 0 and ticks >= 120 * 6
    assert err < 0.04  # 0.019 m flown (seed 0); 30 Hz: max error ~0.03 m over the circle
