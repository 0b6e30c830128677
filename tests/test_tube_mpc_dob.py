"""tube-mpc-dob: the closed loop (tracking error, observer error) stays in the tube it claims for
>= 1e4 steps on the design model with the disturbance the bound assumes; the controller itself
keeps its error in the tube; its configuration errors are one line."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.config.controllers_loader import parse_controllers
from groundstation.core.adaptive_tube import zonotope_contains
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.controllers.suite import PAPER_DISTURBANCE
from groundstation.core.controllers.tube_mpc_dob import (
    TubeMpcDobConfig,
    TubeMpcDobController,
    design_dob_tube,
)
from groundstation.core.signals import Estimate, Preview
from groundstation.errors import ControllerConfigError

TS = 1.0 / 30.0
DRAG = (0.12, 0.12, 0.2)
CFG = TubeMpcDobConfig()


@pytest.fixture(scope="module")
def design():  # type: ignore[no-untyped-def]
    return design_dob_tube(CFG, TubeMpcConfig(), DRAG, TS, PAPER_DISTURBANCE)


def _disturbance(kind: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(d_s, d_f) per step for 3 axes within the model: |Delta d_s| <= r Ts, d_f in [0, w_f]."""
    delta = CFG.rate_bound_mps3 * TS
    w_f = CFG.jump_width_mps2
    if kind == "random":
        inc = rng.uniform(-delta, delta, (n, 3))
        d_f = rng.uniform(0.0, w_f, (n, 3))
    else:  # bang-bang rate and jumps, switching at random instants
        flips = np.cumsum(rng.random((n, 3)) < 0.02, axis=0) % 2
        inc = delta * np.where(flips == 0, 1.0, -1.0)
        d_f = w_f * (np.cumsum(rng.random((n, 3)) < 0.05, axis=0) % 2)
    d_s = np.clip(0.2 + np.cumsum(inc, axis=0), -0.5, 0.5)
    return d_s, d_f


@pytest.mark.parametrize("kind", ["random", "bang-bang"])
def test_closed_loop_error_stays_in_the_tube(design, kind: str) -> None:  # type: ignore[no-untyped-def]
    """x+ = A x + B (u + d), u = u_bar - K e - d_hat with the observer; z = (e, eps_s) in S_z."""
    n = 10_000
    rng = np.random.default_rng(5 if kind == "random" else 6)
    d_s, d_f = _disturbance(kind, n, rng)
    lam = design.pole
    for i, ax in enumerate(design.axes):
        a, b = ax.tube.model.A, ax.tube.model.B.reshape(2)
        k = ax.tube.K.reshape(2)
        s = ax.S_z.outer
        dirs = rng.standard_normal((64, 3))
        dirs = np.vstack(
            [dirs / np.linalg.norm(dirs, axis=1, keepdims=True), np.eye(3), -np.eye(3)]
        )
        h = s.support_many(dirs)
        x = np.zeros(2)
        x_bar = np.zeros(2)
        d = d_s[:, i] + d_f[:, i]
        d_hat, d_hat_f = d[0], d_f[0, i]  # the observer (and its d_f share) started at the truth
        prev_x, prev_u = None, None
        zs = np.empty((n, 3))
        for t in range(n):
            if prev_x is not None:
                m = b @ (x - a @ prev_x - b * prev_u) / (b @ b)
                d_hat = lam * d_hat + (1 - lam) * m
                d_hat_f = lam * d_hat_f + (1 - lam) * d_f[t - 1, i]
            e = x - x_bar
            zs[t] = (e[0], e[1], (d[t] - d_hat) - (d_f[t, i] - d_hat_f))
            u_bar = rng.uniform(-1.0, 1.0)
            u = u_bar - k @ e - d_hat
            prev_x, prev_u = x.copy(), u
            x = a @ x + b * (u + d[t])
            x_bar = a @ x_bar + b * u_bar
        assert (zs @ dirs.T <= h + 1e-9).all()
        for t in range(0, n, 500):
            assert zonotope_contains(s, zs[t])


def test_controller_keeps_the_error_in_its_tube(design) -> None:  # type: ignore[no-untyped-def]
    ctl = TubeMpcDobController(design)
    a = np.array([ax.tube.model.A for ax in design.axes])
    b = np.array([ax.tube.model.B.reshape(2) for ax in design.axes])
    rng = np.random.default_rng(1)
    d_s, d_f = _disturbance("random", 300, rng)
    d = d_s + d_f
    x = np.zeros((3, 2))
    x[:, 0] = (0.0, 0.0, 1.0)
    np_ = ctl.horizon_steps
    ctl.observer.start_at(d[0])  # the observer started at the true d: z(0) = 0
    for k in range(300):
        t = k * TS
        est = Estimate(
            t_s=t,
            p_world_m=x[:, 0].copy(),
            v_world_mps=x[:, 1].copy(),
            q_world_body=np.array([1.0, 0.0, 0.0, 0.0]),
        )
        ref_p = np.array(
            [[np.cos(0.5 * (t + j * TS)), np.sin(0.5 * (t + j * TS)), 1.0] for j in range(np_ + 1)]
        )
        pre = Preview(
            t_s=t + TS * np.arange(np_ + 1),
            p_world_m=ref_p,
            v_world_mps=np.zeros((np_ + 1, 3)),
            a_world_mps2=np.zeros((np_ + 1, 3)),
            yaw_rad=np.zeros(np_ + 1),
        )
        out = ctl.step(t, est, pre)
        assert out.diagnostics.status == "ok"
        assert out.diagnostics.extra["tube_box_excess"] <= 1e-9
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + d[k])[:, None]


def test_config_errors_are_one_line() -> None:
    with pytest.raises(ControllerConfigError, match="observer_bandwidth_radps") as e:
        TubeMpcDobConfig(observer_bandwidth_radps=-1.0)
    assert "\n" not in str(e.value)
    for text, field in (
        ("[tube_mpc_dob]\nobserver_bandwith_radps = 4.0\n", "observer_bandwith_radps"),
        ("[tube_mpc_dob]\nrate_bound_mps3 = -0.1\n", "rate_bound_mps3"),
        ('[tube_mpc_dob]\njump_width_mps2 = "wide"\n', "jump_width_mps2"),
    ):
        with pytest.raises(ControllerConfigError, match=field) as e:
            parse_controllers(text, "controllers.toml")
        assert "\n" not in str(e.value) and "controllers.toml" in str(e.value)


def test_tube_is_sized_for_the_observer_error(design) -> None:  # type: ignore[no-untyped-def]
    """Smaller than the plain proportional tube for the whole W (what the observer buys)."""
    from groundstation.core.tube import design_tube

    plain = design_tube(TubeMpcConfig(), DRAG, TS, PAPER_DISTURBANCE)
    assert (design.tube.tube_halfwidth_m < 0.5 * plain.tube_halfwidth_m).all()
