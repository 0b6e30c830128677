"""The position disturbance observer: its error stays in the set it claims, for >= 1e4 steps of
disturbances whose rate-bounded part moves by at most r Ts per step and whose jump part stays in
a range of width w_f (random, bang-bang rate, worst case), on the per-axis design model."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core.axis_model import discretize_axis
from groundstation.core.position_observer import (
    DisturbanceObserver,
    observer_error_bound,
    observer_pole,
    rate_error_bound,
)

TS = 1.0 / 30.0
STEPS = 10_000
RATE = 0.05  # m/s^3, the paper's sine: 0.5 * 0.1
JUMP = 0.1  # m/s^2, the paper's U(0, 0.1)


def _model() -> tuple[np.ndarray, np.ndarray]:
    ms = [discretize_axis(d, TS) for d in (0.12, 0.12, 0.2)]
    return np.array([m.A for m in ms]), np.array([m.B.reshape(2) for m in ms])


def _run(d_s: np.ndarray, d_f: np.ndarray, pole: float) -> np.ndarray:
    """|d - d_hat| per step (STEPS, 3) for d = d_s + d_f on the design model, random inputs."""
    a, b = _model()
    obs = DisturbanceObserver(a, b, pole, 50.0)
    d = d_s + d_f
    rng = np.random.default_rng(3)
    x = np.zeros((3, 2))
    err = np.empty_like(d)
    for k in range(d.shape[0]):
        d_hat = obs.update(x)
        if k == 0:
            obs.start_at(d[0])  # started at the true d: the claim holds from k = 0
            d_hat = obs.d_hat
        err[k] = d[k] - d_hat
        u = rng.uniform(-2.0, 2.0, 3)
        obs.applied(u)
        x = np.einsum("aij,aj->ai", a, x) + b * (u + d[k])[:, None]
    return np.abs(err)


def _rate_part(increments: np.ndarray) -> np.ndarray:
    return 0.3 + np.cumsum(increments, axis=0)


def test_scalar_bound_is_the_closed_form() -> None:
    lam = observer_pole(4.0, TS)
    assert lam == pytest.approx(np.exp(-4.0 * TS))
    assert rate_error_bound(lam, RATE * TS) == pytest.approx(RATE * TS / (1 - lam), rel=1e-6)


@pytest.mark.parametrize(
    ("kind", "bandwidth"), [("random", 4.0), ("bang-bang", 4.0), ("worst", 4.0), ("worst", 20.0)]
)
def test_error_stays_in_the_claimed_interval(kind: str, bandwidth: float) -> None:
    lam = observer_pole(bandwidth, TS)
    bound = observer_error_bound(lam, RATE, JUMP, TS)
    delta = RATE * TS
    rng = np.random.default_rng(11)
    if kind == "random":
        inc = rng.uniform(-delta, delta, (STEPS, 3))
        d_f = rng.uniform(0.0, JUMP, (STEPS, 3))
    elif kind == "bang-bang":
        sign = np.where(np.cumsum(rng.random((STEPS, 3)) < 0.01, axis=0) % 2 == 0, 1.0, -1.0)
        inc = delta * sign
        d_f = JUMP * (rng.random((STEPS, 3)) < 0.5)
    else:  # a long ramp at the rate bound, then a jump from the low to the high end
        inc = np.full((STEPS, 3), delta)
        inc[STEPS // 2 :] *= -1.0
        d_f = np.zeros((STEPS, 3))
        d_f[STEPS // 2 - 1 :] = JUMP
        d_f[STEPS // 2 + 400 :] = 0.0
    err = _run(_rate_part(inc), d_f, lam)
    assert err.max() <= bound + 1e-9
    if kind == "worst":
        assert err.max() >= 0.95 * bound  # the bound is reached, not loose


def test_a_disturbance_outside_the_model_leaves_the_interval() -> None:
    """A jump twice the assumed width: the claim is not met, so the test above could fail."""
    lam = observer_pole(4.0, TS)
    bound = observer_error_bound(lam, RATE, JUMP, TS)
    d_f = np.zeros((400, 3))
    d_f[200:] = 2.0 * JUMP
    err = _run(np.zeros((400, 3)), d_f, lam)
    assert err.max() > bound
