"""Disturbance observer per world axis for the position loop, and the set its error stays in.

Per axis the design model is ``x(k+1) = A_d x(k) + B_d (u(k) + d(k))``, x = (p, v), d the
lumped acceleration disturbance (m/s^2) held over a control period. The position loop measures
(p, v) (the estimator's), so of the extended state (p, v, d) only d is unknown: the minimal
(reduced-order) extended-state observer has one state per axis. Its measurement is the one-step
residual mapped onto the input direction (least squares over (p, v)),

    m(k) = B_d^+ (x(k) - A_d x(k-1) - B_d u(k-1)) = d(k-1)   (on the design model),

and the observer is ``d_hat(k) = lambda d_hat(k-1) + (1 - lambda) m(k)``, the pole placed by
pole mapping from a bandwidth, ``lambda = exp(-omega_o Ts)`` (as the paper discretizes its CFO).

Disturbance assumption: ``d = d_s + d_f`` with a rate-bounded part, ``|d_s(k+1) - d_s(k)| <=
delta = r Ts`` (``|d_s'| <= r``), and a part with no rate bound, ``d_f(k) in [f_lo, f_hi]``
(jumps; width ``w_f = f_hi - f_lo``). The error ``eps = d - d_hat`` then splits by linearity:

    eps_s(k+1) = lambda eps_s(k) + Delta d_s(k),     |Delta d_s| <= delta,
    eps_f(k) = d_f(k) - d_hat_f(k) in [-w_f, w_f]    (d_hat_f a convex mix of past d_f),

so eps_s lies in the mRPI set of a scalar system (``[-delta / (1 - lambda), delta / (1 -
lambda)]``, computed here with ``core/sets.mrpi_outer`` like the tube) and eps in that set plus
``[-w_f, w_f]``, once the initial error has decayed (the exact statement: ``eps_s(k) -
lambda^k eps_s(0)`` is in the set for every k; an observer started at the true d is in it from
k = 0). Mocap noise is not in this bound (the residual differentiates the estimate: a noise
term of the measured state enters m(k) at 1 / Ts gain); it is a stated limit.

For the paper's sigma = 0.5 sin(0.1 t) + U(0, 0.1) redrawn every 10 ms: the sine has ``|d'| <=
0.05 m/s^3`` (r), the uniform part jumps by up to 0.1 m/s^2 at every draw and has no rate bound,
so it is the d_f part, ``w_f = 0.1 m/s^2``. A rate bound alone does not hold for the paper's
sigma.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.core.controllers.mpc import InputDisturbanceEstimator
from groundstation.core.sets import Zonotope, mrpi_outer
from groundstation.core.signals import FloatArray


def observer_pole(bandwidth_radps: float, period_s: float) -> float:
    """``lambda = exp(-omega_o Ts)``: the continuous pole -omega_o mapped to the z-plane."""
    return math.exp(-bandwidth_radps * period_s)


def rate_error_bound(pole: float, step_bound_mps2: float, epsilon: float = 1e-9) -> float:
    """Half-width of the mRPI set of ``eps+ = lambda eps + Delta``, ``|Delta| <= delta``, m/s^2.

    Computed with :func:`groundstation.core.sets.mrpi_outer` (the tube's machinery); it equals
    ``delta / (1 - lambda)`` within ``epsilon``.
    """
    if step_bound_mps2 == 0.0:
        return 0.0
    w = Zonotope.from_segment([1.0], -step_bound_mps2, step_bound_mps2)
    approx = mrpi_outer(np.array([[pole]]), w, epsilon, 100_000)
    return float(approx.outer.interval_upper()[0])


def observer_error_bound(
    pole: float, rate_bound_mps3: float, jump_width_mps2: float, period_s: float
) -> float:
    """Half-width of the interval the observer error ``d - d_hat`` stays in, m/s^2:
    ``r Ts / (1 - lambda) + w_f`` (see the module docstring)."""
    return rate_error_bound(pole, rate_bound_mps3 * period_s) + jump_width_mps2


class DisturbanceObserver(InputDisturbanceEstimator):
    """The reduced-order extended-state observer of d on x, y, z (``update``/``applied`` as
    the input-disturbance estimator's, whose filter it shares: ``d_hat += (1 - lambda) (m -
    d_hat)``).

    Unlike the offset-free option it is not clamped to the sigma bound (it estimates the lumped
    disturbance, bias and model error included) but only to ``+-limit`` (the input bound: an
    estimate beyond it cannot be cancelled); inside the guarantee's assumptions the clamp is
    inactive, so the linear error analysis holds.
    """

    def __init__(self, a: FloatArray, b: FloatArray, pole: float, limit_mps2: float) -> None:
        lim = np.full(3, float(limit_mps2))
        super().__init__(a, b, 1.0 - pole, -lim, lim)
        self.pole = pole
        """lambda, the observer's discrete pole."""

    def start_at(self, d_hat_mps2: FloatArray) -> None:
        """Start the estimate at ``d_hat_mps2`` (3,) instead of 0 (tests: a known initial d)."""
        self.d_hat = np.asarray(d_hat_mps2, dtype=np.float64).reshape(3).copy()
