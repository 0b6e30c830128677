"""Adaptive tube: W estimated online from the model's one-step residuals, a new tube designed off
the control path, and a switch-over only where it is safe. Pure: time is an argument.

Residual per axis (the tube's own model, ``x+ = A_d x + B_d (u + sigma)``):
``m(k) = B_d^+ (x(k) - A_d x(k-1) - B_d u(k-1))``, u the input applied; on the design model
m(k) = sigma(k-1) exactly. With ``residual_average_s`` longer than one control period the
mean of the residuals over that span is used instead (n = round(residual_average_s / Ts) >= 1
of them, so the span in time is the same at every control rate): the one-step residual of the
*estimated* state is dominated by estimator noise and attitude-loop lag (on the fast sim's
circle, 30 Hz: +-4 m/s^2 at p1/p99, against a sigma of +-0.6), so n = 1 gives a W that no tube
fits in |u| <= u_max; the mean estimates the disturbance the closed loop actually meets over
n Ts. The tube's per-step guarantee covers the estimate only with n = 1 (stated, not hidden).

``W_est = [min m - margin, max m + margin]`` over the last ``window_s`` seconds, margin =
``margin_fraction * (max - min) + margin_mps2``. Every ``recompute_every_s`` the controller
asks a :class:`TubeDesigner` for the tube of W_est (the driver's background worker, or
:class:`InlineDesigner` in the fast sim, which builds it on the request's tick so runs stay
reproducible) and takes the answer on a later tick. Switch-over only if, on every axis, the
current nominal state x_bar is inside the new tightened set X_bar and the current error
(x - x_bar and, in the integral form, z) is inside the new S (an LP: zonotope membership);
otherwise the old tube is kept and the refusal counted. Every switch, refusal and failed
design is an event for the driver's ``/events``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.optimize import linprog

from groundstation.core.limits import RESIDUAL_AVERAGE_S
from groundstation.core.sets import Zonotope
from groundstation.core.signals import FloatArray
from groundstation.core.tube import DisturbanceSet, TubeDesign
from groundstation.errors import ControllerConfigError


@dataclass(frozen=True)
class AdaptiveTubeConfig:
    """How W is estimated and how often the tube is redesigned."""

    window_s: float = 5.0
    """Sliding window of residuals, s."""
    margin_fraction: float = 0.1
    """Margin added on each side, as a fraction of the window's residual range."""
    margin_mps2: float = 0.02
    """Margin added on each side, m/s^2."""
    recompute_every_s: float = 2.0
    """Cadence of redesign requests, s."""
    residual_average_s: float = 10.0 / 30.0
    """Span of the residual mean, s: n = round(residual_average_s / Ts) >= 1 control periods
    (10 at 30 Hz, 40 at 120 Hz); under 1.5 periods, the one-step residual."""
    source: str = "AdaptiveTubeConfig: "
    """Prefix naming the file and table, for messages."""

    def __post_init__(self) -> None:
        s = self.source
        for name in ("window_s", "recompute_every_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ControllerConfigError(f"{s}{name} = {v!r}: must be a finite number > 0")
        for name in ("margin_fraction", "margin_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ControllerConfigError(f"{s}{name} = {v!r}: must be a finite number >= 0")
        v = self.residual_average_s
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not RESIDUAL_AVERAGE_S.contains(v)
        ):
            raise ControllerConfigError(
                f"{s}residual_average_s = {v!r}: {RESIDUAL_AVERAGE_S.allowed}"
            )

    def average_steps_at(self, period_s: float) -> int:
        """n, the residuals averaged at control period ``period_s``: the nearest whole number
        of periods in ``residual_average_s``, at least 1."""
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ControllerConfigError(
                f"{self.source}period_s = {period_s!r}: must be a finite number > 0"
            )
        return max(1, round(self.residual_average_s / period_s))


class ResidualWindow:
    """Residuals of the per-axis model (3 axes), A_d and B_d discretized at ``period_s``, each
    averaged over ``residual_average_s``, over a sliding window of time."""

    def __init__(
        self, a: FloatArray, b: FloatArray, config: AdaptiveTubeConfig, period_s: float
    ) -> None:
        self._a = np.asarray(a, dtype=np.float64)
        self._b = np.asarray(b, dtype=np.float64)
        self._pinv = self._b / np.sum(self._b * self._b, axis=1, keepdims=True)
        self.config = config
        self.period_s = period_s
        self.average_steps = config.average_steps_at(period_s)
        """n: residuals in each mean at this control period."""
        self.reset()

    def reset(self) -> None:
        """Forget every residual and the previous step."""
        self._prev_x: FloatArray | None = None
        self._prev_u: FloatArray | None = None
        self._recent: deque[FloatArray] = deque(maxlen=self.average_steps)
        self._samples: deque[tuple[float, FloatArray]] = deque()
        self._first_t: float | None = None

    def update(self, t_s: float, x: FloatArray) -> None:
        """Fold in the state x (3, 2) measured at ``t_s`` (after :meth:`applied` of the last
        tick's input)."""
        if self._prev_x is not None and self._prev_u is not None:
            pred = np.einsum("aij,aj->ai", self._a, self._prev_x) + self._b * self._prev_u[:, None]
            m = np.sum(self._pinv * (x - pred), axis=1)
            self._recent.append(m)
            if len(self._recent) == self._recent.maxlen:
                if self._first_t is None:
                    self._first_t = t_s
                self._samples.append((t_s, np.mean(self._recent, axis=0)))
                while self._samples and self._samples[0][0] < t_s - self.config.window_s:
                    self._samples.popleft()
        self._prev_x = np.array(x, dtype=np.float64)

    def applied(self, u: FloatArray) -> None:
        """The input applied this tick, (3,) m/s^2."""
        self._prev_u = np.array(u, dtype=np.float64).reshape(3)

    def full(self, t_s: float) -> bool:
        """True once the window has been filled (``window_s`` of residuals)."""
        return self._first_t is not None and t_s - self._first_t >= self.config.window_s

    def estimate(self, origin: str = "adaptive tube") -> DisturbanceSet | None:
        """W_est with its margins, or None without residuals."""
        if not self._samples:
            return None
        m = np.array([s for _, s in self._samples])
        lo, hi = m.min(axis=0), m.max(axis=0)
        margin = self.config.margin_fraction * (hi - lo) + self.config.margin_mps2
        lo, hi = lo - margin, hi + margin
        return DisturbanceSet(
            sigma_lower_mps2=(float(lo[0]), float(lo[1]), float(lo[2])),
            sigma_upper_mps2=(float(hi[0]), float(hi[1]), float(hi[2])),
            note=f"residuals over {self.config.window_s:g} s, "
            f"each the mean over {self.average_steps * self.period_s:.3g} s "
            f"({self.average_steps} steps), with margin",
            origin=origin,
        )


def zonotope_contains(z: Zonotope, point: FloatArray, tol: float = 1e-9) -> bool:
    """Whether ``point`` is in ``z`` (any dimension): an LP for xi with ``c + G xi = point``,
    ``||xi||_inf <= 1 + tol``."""
    g = z.generators
    rhs = np.asarray(point, dtype=np.float64) - z.center
    if g.shape[1] == 0:
        return bool(np.all(np.abs(rhs) <= tol))
    res = linprog(
        np.zeros(g.shape[1]),
        A_eq=g,
        b_eq=rhs,
        bounds=[(-1.0 - tol, 1.0 + tol)] * g.shape[1],
        method="highs",
    )
    return bool(res.status == 0)


def switch_refusal(
    design: TubeDesign, nominal: FloatArray, error: FloatArray, tol: float = 1e-9
) -> str | None:
    """Why the new tube ``design`` may not take over now, or None if it may.

    ``nominal`` (3, 2): x_bar per axis for this tick; ``error`` (3, n): x - x_bar per axis and,
    in the integral form, z. Safe means: x_bar in the new X_bar and the error in the new S, so
    the new tube's invariance argument starts from a state it covers.
    """
    for i, ax in enumerate(design.axes):
        if not ax.X_bar.contains(nominal[i], tol):
            return (
                f"nominal state on {ax.axis} {np.round(nominal[i], 4).tolist()} outside the "
                f"new X_bar [{ax.X_bar.lower.tolist()}, {ax.X_bar.upper.tolist()}]"
            )
        e = np.asarray(error[i][: ax.error_dim], dtype=np.float64)
        if e.shape[0] != ax.error_dim or not zonotope_contains(ax.S, e, tol):
            return f"error on {ax.axis} {np.round(e, 5).tolist()} outside the new S"
    return None


@dataclass(frozen=True)
class TubeOffer:
    """A designer's answer to a request: the tube (and what runs on it) or why there is none."""

    requested_t_s: float
    """When the request was made, s (driver clock)."""
    disturbance: DisturbanceSet
    """The W_est asked for."""
    result: object | None
    """What the designer built (the adaptive controller's build function's value), or None."""
    error: str = ""
    """Why the design failed (one line), if it did."""


class TubeDesigner(Protocol):
    """Builds tubes away from the control step: ``submit`` a W, ``poll`` for a finished one."""

    def submit(self, t_s: float, disturbance: DisturbanceSet) -> bool:
        """Ask for the tube of ``disturbance``; False if a request is still in work."""
        ...

    def poll(self) -> TubeOffer | None:
        """A finished design, once (None if none is ready)."""
        ...


class InlineDesigner:
    """Designs on the request's call and hands the result out on the next ``poll`` (fast sim:
    reproducible; the live driver uses a background thread instead)."""

    def __init__(self, build: Callable[[DisturbanceSet], object]) -> None:
        self._build = build
        self._ready: TubeOffer | None = None

    def submit(self, t_s: float, disturbance: DisturbanceSet) -> bool:
        """Build now; the offer waits for :meth:`poll`."""
        self._ready = design_offer(self._build, t_s, disturbance)
        return True

    def poll(self) -> TubeOffer | None:
        """The last offer, once."""
        out, self._ready = self._ready, None
        return out


def design_offer(
    build: Callable[[DisturbanceSet], object], t_s: float, disturbance: DisturbanceSet
) -> TubeOffer:
    """Run ``build(disturbance)``; a configuration error (the tube does not fit) is an offer
    with ``error`` set, never an exception."""
    try:
        result = build(disturbance)
    except ControllerConfigError as exc:
        return TubeOffer(t_s, disturbance, None, str(exc))
    return TubeOffer(t_s, disturbance, result)
