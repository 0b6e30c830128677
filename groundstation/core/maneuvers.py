"""References for the parts of a flight around a trial: take-off to the start point, landing,
and the loiter's hover in place.

Each has the same interface as :class:`groundstation.core.missions.Reference` (``sample``,
``preview``), so the same pipeline flies them. A move is a straight line at constant speed with
smoothstep ends (no velocity step), from ``p_from`` to ``p_to``, starting at time ``t0_s``.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from groundstation.core.signals import FloatArray, Preview, ReferenceSample


class ReferenceSource(Protocol):
    """Anything that gives a reference at any time."""

    def sample(self, t_s: float) -> ReferenceSample:
        """The reference at ``t_s``."""
        ...

    def preview(self, t_s: float, period_s: float, steps: int) -> Preview:
        """Rows i = 0..steps: the reference at t + i * period_s."""
        ...


class LinearMove:
    """From ``p_from`` to ``p_to`` (world ENU, m) at ``speed_mps``, smoothstep-shaped in time."""

    def __init__(
        self, p_from: FloatArray, p_to: FloatArray, speed_mps: float, yaw_rad: float, t0_s: float
    ) -> None:
        if not (math.isfinite(speed_mps) and speed_mps > 0.0):
            raise ValueError(f"speed_mps = {speed_mps!r}: must be a finite number > 0")
        self._p0 = np.asarray(p_from, dtype=float).copy()
        self._d = np.asarray(p_to, dtype=float) - self._p0
        dist = float(np.linalg.norm(self._d))
        # Smoothstep peaks at 1.5x the mean speed: size the duration so the peak is speed_mps.
        self._duration_s = max(1.5 * dist / speed_mps, 1e-3)
        self._yaw = yaw_rad
        self._t0 = t0_s

    @property
    def end_s(self) -> float:
        """Time the move arrives, s."""
        return self._t0 + self._duration_s

    def _pva(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        T = self._duration_s
        u = min(max((t_s - self._t0) / T, 0.0), 1.0)
        s = (3.0 - 2.0 * u) * u * u
        inside = 0.0 < u < 1.0
        ds = 6.0 * u * (1.0 - u) / T if inside else 0.0
        dds = (6.0 - 12.0 * u) / (T * T) if inside else 0.0
        return self._p0 + s * self._d, ds * self._d, dds * self._d

    def sample(self, t_s: float) -> ReferenceSample:
        """The reference at ``t_s``."""
        p, v, a = self._pva(t_s)
        return ReferenceSample(t_s, p, v, a, self._yaw)

    def preview(self, t_s: float, period_s: float, steps: int) -> Preview:
        """Rows i = 0..steps: the reference at t + i * period_s."""
        ts = np.asarray(t_s + period_s * np.arange(steps + 1), dtype=np.float64)
        rows = [self._pva(float(t)) for t in ts]
        return Preview(
            ts,
            np.array([r[0] for r in rows]),
            np.array([r[1] for r in rows]),
            np.array([r[2] for r in rows]),
            np.full(steps + 1, self._yaw),
        )


class StationaryReference:
    """Hovering at ``p_world_m`` (world ENU, m) with heading ``yaw_rad``: the loiter's reference
    (a :class:`ReferenceSource`, as the take-off and landing moves are)."""

    def __init__(self, p_world_m: FloatArray, yaw_rad: float) -> None:
        self.p_world_m = np.asarray(p_world_m, dtype=np.float64).copy()
        self._yaw = yaw_rad

    def sample(self, t_s: float) -> ReferenceSample:
        """The reference at ``t_s``: the point, at rest."""
        zero = np.zeros(3)
        return ReferenceSample(t_s, self.p_world_m.copy(), zero, zero.copy(), self._yaw)

    def preview(self, t_s: float, period_s: float, steps: int) -> Preview:
        """Rows i = 0..steps: the point at rest."""
        n = steps + 1
        return Preview(
            np.asarray(t_s + period_s * np.arange(n), dtype=np.float64),
            np.tile(self.p_world_m, (n, 1)),
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.full(n, self._yaw),
        )


def landing_move(p_now: FloatArray, speed_mps: float, yaw_rad: float, t0_s: float) -> LinearMove:
    """Straight down from ``p_now`` to 5 cm below the ground (so touchdown is certain)."""
    target = np.array([p_now[0], p_now[1], -0.05])
    return LinearMove(p_now, target, speed_mps, yaw_rad, t0_s)


HoldableBox = tuple[FloatArray, FloatArray]
"""(lo, hi) per axis, world ENU, m: the positions a controller can hold the vehicle at."""


def takeoff_target(p_start: FloatArray, holdable_m: HoldableBox | None) -> FloatArray:
    """Where a take-off to the trial's start point ``p_start`` ends (world ENU, m): the start
    point clipped into ``holdable_m`` (None: anywhere). Tube-MPC holds its nominal inside its
    tightened set X_bar, a tube half-width inside the geofence: a start point on the floor (a
    take-off trial's) becomes the point that half-width above it, where it can hover."""
    start = np.asarray(p_start, dtype=np.float64)
    if holdable_m is None:
        return start.copy()
    return np.clip(start, holdable_m[0], holdable_m[1])


def start_distance_m(
    p_world_m: FloatArray, p_start: FloatArray, holdable_m: HoldableBox | None
) -> float:
    """How far ``p_world_m`` is from the trial's start point for arriving there (m): the nearer
    of the start point itself (on the ground at a take-off trial's start: the trial starts from
    there) and the take-off's :func:`takeoff_target` (hovering as near it as the controller
    can hold)."""
    p = np.asarray(p_world_m, dtype=np.float64)
    return float(
        min(
            np.linalg.norm(p - np.asarray(p_start, dtype=np.float64)),
            np.linalg.norm(p - takeoff_target(p_start, holdable_m)),
        )
    )


def takeoff_move(
    p_now: FloatArray,
    p_start: FloatArray,
    speed_mps: float,
    yaw_rad: float,
    t0_s: float,
    holdable_m: HoldableBox | None = None,
) -> LinearMove:
    """From where the vehicle sits to the trial's start point (its :func:`takeoff_target`
    within ``holdable_m``)."""
    start = takeoff_target(p_start, holdable_m)
    if math.isclose(float(np.linalg.norm(start - p_now)), 0.0):
        start = start + np.array([0.0, 0.0, 1e-3])
    return LinearMove(p_now, start, speed_mps, yaw_rad, t0_s)
