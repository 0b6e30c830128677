"""Adaptive tube: W estimated from residuals covers the true W on stationary bounded residuals;
a new tube takes over only when it is safe (never when the nominal state is outside the new
X_bar or the error outside the new S), each switch or refusal an event; config errors one line."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.config.controllers_loader import parse_controllers
from groundstation.core.adaptive_tube import (
    AdaptiveTubeConfig,
    ResidualWindow,
    TubeOffer,
    switch_refusal,
)
from groundstation.core.axis_model import discretize_axis
from groundstation.core.controllers.mpc_config import MpcConfig, TubeMpcConfig
from groundstation.core.controllers.suite import PAPER_DISTURBANCE
from groundstation.core.controllers.tube_mpc import TubeMpcController
from groundstation.core.controllers.tube_mpc_adaptive import AdaptiveTubeMpcController
from groundstation.core.signals import Estimate, Preview
from groundstation.core.tube import DisturbanceSet, design_tube
from groundstation.errors import ControllerConfigError

TS = 1.0 / 30.0
DRAG = (0.12, 0.12, 0.2)
BOUNDS = (np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5]))
TUBE = TubeMpcConfig(mpc=MpcConfig(input_reference="model"))


def _ab(ts: float = TS) -> tuple[np.ndarray, np.ndarray]:
    ms = [discretize_axis(d, ts) for d in DRAG]
    return np.array([m.A for m in ms]), np.array([m.B.reshape(2) for m in ms])


@pytest.mark.parametrize("steps", [1, 5])
def test_estimated_w_covers_the_true_w(steps: int) -> None:
    """Design model, sigma i.i.d. uniform in [lo, hi] per step (stationary): once the window is
    full, W_est contains [lo, hi] (for n = 1, the n-step mean's range for n > 1) and exceeds it
    by no more than the margin."""
    a, b = _ab()
    cfg = AdaptiveTubeConfig(window_s=20.0, residual_average_s=steps * TS)
    win = ResidualWindow(a, b, cfg, TS)
    assert win.average_steps == steps
    lo, hi = np.array([-0.5, -0.3, 0.0]), np.array([0.6, 0.2, 0.4])
    rng = np.random.default_rng(2)
    x = np.zeros((3, 2))
    sig_hist = []
    for k in range(1500):
        win.update(k * TS, x)
        u = rng.uniform(-1.0, 1.0, 3)
        win.applied(u)
        sigma = rng.choice([0.0, 1.0], 3) if k % 7 == 0 else rng.random(3)
        sigma = lo + (hi - lo) * sigma
        sig_hist.append(sigma)
        x = np.einsum("aij,aj->ai", a, x) + b * (u + sigma)[:, None]
    assert win.full(1499 * TS)
    w = win.estimate()
    assert w is not None
    s = np.array(sig_hist)
    means = np.array([s[i : i + steps].mean(axis=0) for i in range(len(s) - steps)])
    tail = means[-int(20.0 / TS) :]
    t_lo, t_hi = (lo, hi) if steps == 1 else (tail.min(axis=0), tail.max(axis=0))
    margin = cfg.margin_fraction * (t_hi - t_lo) + cfg.margin_mps2
    w_lo, w_hi = np.array(w.sigma_lower_mps2), np.array(w.sigma_upper_mps2)
    assert (w_lo <= t_lo - margin + 1e-6).all() and (w_hi >= t_hi + margin - 1e-6).all()
    assert (w_lo >= t_lo - margin - 0.05).all() and (w_hi <= t_hi + margin + 0.05).all()


def _sine_w_range(rate_hz: float, cfg: AdaptiveTubeConfig) -> float:
    """W_est's range on x, margins taken off, for sigma = sin(2 pi 2 t) on the design model."""
    ts = 1.0 / rate_hz
    a, b = _ab(ts)
    win = ResidualWindow(a, b, cfg, ts)
    rng = np.random.default_rng(5)
    x = np.zeros((3, 2))
    for k in range(round(8.0 * rate_hz)):
        win.update(k * ts, x)
        u = rng.uniform(-1.0, 1.0, 3)
        win.applied(u)
        sigma = np.full(3, np.sin(2.0 * np.pi * 2.0 * k * ts))
        x = np.einsum("aij,aj->ai", a, x) + b * (u + sigma)[:, None]
    w = win.estimate()
    assert w is not None
    width = w.sigma_upper_mps2[0] - w.sigma_lower_mps2[0]
    return (width - 2.0 * cfg.margin_mps2) / (1.0 + 2.0 * cfg.margin_fraction)


def test_the_residual_mean_spans_the_same_time_at_every_rate() -> None:
    """A 2 Hz sine residual averaged over 1/3 s keeps sin(2 pi / 3) / (2 pi / 3) = 0.41 of its
    amplitude whatever the control rate (10 steps at 30 Hz, 40 at 120 Hz); 10 steps at 120 Hz
    (1/12 s) would keep 0.95 of it."""
    cfg = AdaptiveTubeConfig(window_s=4.0)
    assert cfg.average_steps_at(1.0 / 30.0) == 10
    assert cfg.average_steps_at(1.0 / 120.0) == 40
    assert AdaptiveTubeConfig(residual_average_s=0.0).average_steps_at(1.0 / 30.0) == 1
    slow, fast = _sine_w_range(30.0, cfg), _sine_w_range(120.0, cfg)
    expected = 2.0 * np.sin(2.0 * np.pi / 3.0) / (2.0 * np.pi / 3.0)
    assert (
        abs(slow - expected) < 0.02 and abs(fast - expected) < 0.02
    )  # discrete sums: 0.829, 0.826
    ten_steps_fast = _sine_w_range(
        120.0, AdaptiveTubeConfig(window_s=4.0, residual_average_s=10 / 120)
    )
    assert ten_steps_fast > 1.8


def test_the_adaptive_controller_averages_over_its_own_period() -> None:
    """The controller hands its own control period to the residual window: the calibration's
    1/3 s is 10 residuals at 30 Hz and 40 at 120 Hz, the same span in time."""
    from groundstation.core.controllers.tube_mpc_adaptive import build_tube_mpc_adaptive
    from groundstation.core.params import PAPER_VEHICLE

    spans = {}
    for rate_hz, steps in ((30.0, 10), (120.0, 40)):
        ctl = build_tube_mpc_adaptive(
            AdaptiveTubeConfig(), TUBE, PAPER_VEHICLE, 1.0 / rate_hz, PAPER_DISTURBANCE
        )
        assert ctl.window.average_steps == steps
        spans[rate_hz] = ctl.window.average_steps * ctl.window.period_s
    assert abs(spans[30.0] - spans[120.0]) < 1e-12
    assert abs(spans[30.0] - AdaptiveTubeConfig().residual_average_s) < 1e-12


def test_switch_refusal_matches_the_sets() -> None:
    """Random nominal states and errors: refused iff x_bar is outside X_bar or e outside S
    (checked here on S's exact H-representation, the function under test uses an LP)."""
    design = design_tube(TUBE, DRAG, TS, PAPER_DISTURBANCE, BOUNDS)
    rng = np.random.default_rng(4)
    seen = {"ok": 0, "refused": 0}
    for _ in range(16):
        nominal = np.column_stack([rng.uniform(-2.1, 2.1, 3), rng.uniform(-2.0, 2.0, 3)])
        nominal[2, 0] = rng.uniform(-0.1, 2.6)
        scale = rng.choice([0.2, 2.0])
        error = np.column_stack(
            [rng.uniform(-0.1, 0.1, 3) * scale, rng.uniform(-0.3, 0.3, 3) * scale]
        )
        inside = all(
            ax.X_bar.contains(nominal[i]) and bool(ax.S.contains_points_2d(error[i][None])[0])
            for i, ax in enumerate(design.axes)
        )
        refused = switch_refusal(design, nominal, error)
        assert (refused is None) == inside
        seen["ok" if inside else "refused"] += 1
    assert seen["ok"] > 0 and seen["refused"] > 0


class _Designer:
    """Hands out a prepared offer on the first poll after it is armed."""

    def __init__(self) -> None:
        self.offer: TubeOffer | None = None
        self.requests: list[DisturbanceSet] = []

    def submit(self, t_s: float, disturbance: DisturbanceSet) -> bool:
        self.requests.append(disturbance)
        return True

    def poll(self) -> TubeOffer | None:
        out, self.offer = self.offer, None
        return out


def _tick(ctl: AdaptiveTubeMpcController, t: float, p: np.ndarray) -> None:
    n = ctl.horizon_steps + 1
    est = Estimate(
        t_s=t, p_world_m=p, v_world_mps=np.zeros(3), q_world_body=np.array([1.0, 0, 0, 0])
    )
    pre = Preview(
        t_s=t + TS * np.arange(n),
        p_world_m=np.tile(p, (n, 1)),
        v_world_mps=np.zeros((n, 3)),
        a_world_mps2=np.zeros((n, 3)),
        yaw_rad=np.zeros(n),
    )
    ctl.step(t, est, pre)


def _controller(w: DisturbanceSet) -> TubeMpcController:
    return TubeMpcController(TUBE, design_tube(TUBE, DRAG, TS, w, BOUNDS))


def test_no_switch_when_the_nominal_state_is_outside_the_new_sets() -> None:
    designer = _Designer()
    ctl = AdaptiveTubeMpcController(
        _controller(PAPER_DISTURBANCE), _controller, AdaptiveTubeConfig(), designer
    )
    near_wall = np.array([1.97, 0.0, 1.0])  # inside X_bar of the paper's W, next to x = 2 m
    _tick(ctl, 0.0, near_wall)
    big = DisturbanceSet((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0), origin="test")
    bigger_tube = _controller(big)
    assert not bigger_tube.design.axes[0].X_bar.contains(ctl.active.nominal_state[0])  # type: ignore[index]
    old = ctl.active
    designer.offer = TubeOffer(0.0, big, bigger_tube)
    _tick(ctl, TS, near_wall)
    assert ctl.active is old and ctl.switches == 0 and ctl.refusals == 1
    ev = ctl.drain_events()
    assert [e.kind for e in ev] == ["tube_switch_refused"] and "X_bar" in ev[0].message
    # the same W away from the wall is safe: it switches
    ctl.reset()
    _tick(ctl, 0.0, np.array([0.0, 0.0, 1.0]))
    nominal = ctl.active.nominal_state
    designer.offer = TubeOffer(0.0, big, bigger_tube)
    _tick(ctl, TS, np.array([0.0, 0.0, 1.0]))
    assert ctl.active is bigger_tube and ctl.switches == 1
    assert [e.kind for e in ctl.drain_events()] == ["tube_switch"]
    assert nominal is not None


def test_a_tube_that_does_not_fit_is_an_event_not_a_switch() -> None:
    designer = _Designer()
    ctl = AdaptiveTubeMpcController(
        _controller(PAPER_DISTURBANCE), _controller, AdaptiveTubeConfig(), designer
    )
    _tick(ctl, 0.0, np.array([0.0, 0.0, 1.0]))
    huge = DisturbanceSet((-6.0, -6.0, -6.0), (8.0, 8.0, 8.0), origin="test")
    from groundstation.core.adaptive_tube import design_offer

    designer.offer = design_offer(_controller, 0.0, huge)
    assert designer.offer.result is None and "\n" not in designer.offer.error
    old = ctl.active
    _tick(ctl, TS, np.array([0.0, 0.0, 1.0]))
    assert ctl.active is old and ctl.design_failures == 1
    assert [e.kind for e in ctl.drain_events()] == ["tube_design_failed"]


def test_config_errors_are_one_line() -> None:
    for text, field in (
        ("[tube_mpc_adaptive]\nwindow_s = 0\n", "window_s"),
        (
            "[tube_mpc_adaptive]\nresidual_average_s = -0.1\n",
            r"residual_average_s = -0.1: must be in \[0, 10\] s",
        ),
        (
            "[tube_mpc_adaptive]\nresidual_average_s = 11\n",
            r"residual_average_s = 11: must be in \[0, 10\] s",
        ),
        (
            '[tube_mpc_adaptive]\nresidual_average_s = "1"\n',
            "residual_average_s = '1': must be a number",
        ),
        (
            "[tube_mpc_adaptive]\nresidual_average_steps = 10\n",
            r"residual_average_steps = 10: .*write residual_average_s = 0\.3333",
        ),
        (
            "[tube_mpc_adaptive]\nresidual_average_steps = true\n",
            "write residual_average_s = n / 30",
        ),
        ("[tube_mpc_adaptive]\nmargin = 0.1\n", "margin"),
    ):
        with pytest.raises(ControllerConfigError, match=field) as e:
            parse_controllers(text, "controllers.toml")
        assert "\n" not in str(e.value) and "controllers.toml" in str(e.value)
