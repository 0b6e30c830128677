"""Missions (typed, validated on load by config/mission_loader.py) and their references.

A mission's reference gives position, velocity, acceleration and yaw at any mission time t (s,
0 = trial start), in world ENU. Trials start where ``reference(0)`` is: the live service takes off
to it first; the fast sim starts the vehicle there (on the ground for ``takeoff``).

- ``takeoff``: a step from the ground (start_m at z = 0) to ``height_m`` at t = 0.
- ``point_to_point``: steps through waypoints, holding each for its ``hold_s``.
- ``circle``: constant-speed laps around a centre at a height; the angular rate ramps up and down
  with a smoothstep (zero slope at both ends), so the reference acceleration is continuous.
- ``fan``: hover at a point while a fan blows (the fan is part of the simulated disturbance).

Any mission may add keep-out walls (``[[wall]]``): planes normal to a world axis the vehicle must
stay on one side of. They and the geofence form the position box X the MPC and the Tube-MPC
impose as a state constraint (:meth:`Mission.state_bounds_m`); with no wall X is the geofence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from groundstation.core.disturbance import FanConfig, PaperSigmaConfig
from groundstation.core.signals import FloatArray, Preview, ReferenceSample

if TYPE_CHECKING:
    # core/formation.py builds on this module (vehicle_mission shifts a Mission's trial).
    from groundstation.core.formation import Formation

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Geofence:
    """Axis-aligned box the vehicle must stay in, world ENU, m."""

    min_m: Vec3
    """Lower corner (x, y, z), m."""
    max_m: Vec3
    """Upper corner (x, y, z), m."""

    def contains(self, p_world_m: FloatArray | Vec3) -> bool:
        """True if the point is inside (boundary included)."""
        return all(
            lo <= float(p) <= hi
            for lo, p, hi in zip(self.min_m, p_world_m, self.max_m, strict=True)
        )


AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Wall:
    """A keep-out wall: the plane ``p[axis] = position_m`` (world ENU), the vehicle on one side."""

    axis: str
    """World axis normal to the wall: "x", "y" or "z"."""
    position_m: float
    """Where the plane crosses that axis, m."""
    keep_below: bool
    """True: the vehicle must keep ``p[axis] <= position_m`` (file key ``max_m``); False:
    ``p[axis] >= position_m`` (``min_m``)."""

    @property
    def index(self) -> int:
        """0, 1 or 2 for x, y, z."""
        return AXES.index(self.axis)

    def allows(self, p_world_m: FloatArray | Vec3) -> bool:
        """True if the point is on the allowed side (the plane included)."""
        v = float(p_world_m[self.index])
        return v <= self.position_m if self.keep_below else v >= self.position_m

    def describe(self) -> str:
        """``"x <= 1.02 m"``."""
        return f"{self.axis} {'<=' if self.keep_below else '>='} {self.position_m:g} m"


@dataclass(frozen=True)
class SimDisturbance:
    """The simulated disturbance a mission asks for (fast sim and mock only)."""

    paper_sigma: PaperSigmaConfig | None
    """The paper's sigma on the position axes, or None."""
    fan: FanConfig | None
    """A fan, or None."""


@dataclass(frozen=True)
class Waypoint:
    """A point-to-point waypoint."""

    p_world_m: Vec3
    """Position, world ENU, m."""
    hold_s: float
    """Time the reference stays here before the next step, s."""


@dataclass(frozen=True)
class TakeoffTrial:
    """Step from the ground to a height."""

    start_m: tuple[float, float]
    """(x, y) of the take-off point, world ENU, m."""
    height_m: float
    """Target height, m."""


@dataclass(frozen=True)
class PointToPointTrial:
    """Steps through waypoints."""

    waypoints: tuple[Waypoint, ...]
    """At least two; the trial starts hovering at the first."""


@dataclass(frozen=True)
class CircleTrial:
    """Laps of a horizontal circle."""

    center_m: tuple[float, float]
    """(x, y) of the centre, world ENU, m."""
    radius_m: float
    """Radius, m."""
    height_m: float
    """Height, m."""
    speed_mps: float
    """Cruise speed along the circle, m/s."""
    laps: float
    """Number of laps at cruise (entry and exit ramps add to it)."""
    ramp_s: float
    """Duration of the smooth entry and of the smooth exit, s."""
    start_s: float
    """Hover time at the start point before the entry ramp, s."""


@dataclass(frozen=True)
class FanTrial:
    """Hover at a point while the fan blows."""

    hover_m: Vec3
    """Hover point, world ENU, m."""


Trial = TakeoffTrial | PointToPointTrial | CircleTrial | FanTrial


@dataclass(frozen=True)
class Mission:
    """A mission file, validated."""

    name: str
    """Mission name (from the file)."""
    kind: str
    """"takeoff", "point_to_point", "circle" or "fan"."""
    rate_hz: float
    """Control rate, Hz."""
    duration_s: float
    """Trial length, s (metrics use [0, duration_s])."""
    yaw_rad: float
    """Heading held during the trial, rad."""
    geofence: Geofence
    """Box the vehicle must stay in."""
    disturbance: SimDisturbance
    """Simulated disturbance (ignored on a real vehicle)."""
    trial: Trial
    """The trial's own parameters."""
    source: str = ""
    """Path of the file it was loaded from."""
    text: str = field(default="", repr=False)
    """The file's text (recorded in log metadata)."""
    walls: tuple[Wall, ...] = ()
    """Keep-out walls inside the geofence (none: the state constraint is the geofence)."""
    formation: Formation | None = None
    """The vehicles flying this mission's trial as a shared reference, each shifted by its offset
    (``[formation]``, ``core/formation.py``); None: a single-vehicle mission."""

    def state_bounds_m(self) -> tuple[FloatArray, FloatArray]:
        """(lower (3,), upper (3,)) world ENU, m: the position box X of the MPCs, the geofence
        cut by every wall (exactly the geofence when there is none)."""
        lo = np.array(self.geofence.min_m, dtype=np.float64)
        hi = np.array(self.geofence.max_m, dtype=np.float64)
        for w in self.walls:
            if w.keep_below:
                hi[w.index] = min(hi[w.index], w.position_m)
            else:
                lo[w.index] = max(lo[w.index], w.position_m)
        return lo, hi

    @property
    def step_like(self) -> bool:
        """True for trials judged on step-response metrics (rise, overshoot, settling)."""
        return self.kind in ("takeoff", "point_to_point")


def circle_end_angle_rad(trial: CircleTrial) -> float:
    """Angle the circle's reference has turned through when it stops, rad (from angle 0).

    The entry and exit ramps each add half a ramp at cruise rate: 2 pi laps + w ramp_s.
    """
    return 2.0 * math.pi * trial.laps + trial.speed_mps / trial.radius_m * trial.ramp_s


def _smoothstep_integral(tau: float) -> float:
    """Integral from 0 to tau of s(u) = 3u^2 - 2u^3."""
    return tau**3 - 0.5 * tau**4


class Reference:
    """The reference of a mission at any time (vectorized over t for previews)."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self._yaw = mission.yaw_rad
        tr = mission.trial
        if isinstance(tr, PointToPointTrial):
            self._switch_t = np.cumsum([w.hold_s for w in tr.waypoints[:-1]])
            self._wps = np.array([w.p_world_m for w in tr.waypoints])

    def start_position(self) -> FloatArray:
        """Where the trial starts (the vehicle is brought here first), world ENU, m."""
        tr = self.mission.trial
        if isinstance(tr, TakeoffTrial):
            return np.array([tr.start_m[0], tr.start_m[1], 0.0])
        return self.sample(0.0).p_world_m

    def step_times_s(self) -> list[float]:
        """Mission times at which a step-like reference steps (empty for smooth trials)."""
        tr = self.mission.trial
        if isinstance(tr, TakeoffTrial):
            return [0.0]
        if isinstance(tr, PointToPointTrial):
            return [float(t) for t in self._switch_t]
        return []

    def sample(self, t_s: float) -> ReferenceSample:
        """The reference at mission time ``t_s``."""
        p, v, a = self._pva(np.array([t_s]))
        return ReferenceSample(t_s, p[0], v[0], a[0], self._yaw)

    def preview(self, t_s: float, period_s: float, steps: int) -> Preview:
        """Rows i = 0..steps: the reference at t + i * period_s."""
        ts = t_s + period_s * np.arange(steps + 1, dtype=np.float64)
        p, v, a = self._pva(ts)
        return Preview(ts, p, v, a, np.full(steps + 1, self._yaw))

    def _pva(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        tr = self.mission.trial
        n = t.shape[0]
        zeros = np.zeros((n, 3))
        if isinstance(tr, TakeoffTrial):
            p = np.tile([tr.start_m[0], tr.start_m[1], tr.height_m], (n, 1))
            p[t < 0.0, 2] = 0.0
            return p, zeros, zeros.copy()
        if isinstance(tr, PointToPointTrial):
            idx = np.searchsorted(self._switch_t, t, side="right")
            return self._wps[idx].copy(), zeros, zeros.copy()
        if isinstance(tr, FanTrial):
            return np.tile(tr.hover_m, (n, 1)), zeros, zeros.copy()
        return self._circle(tr, t)

    @staticmethod
    def _circle(tr: CircleTrial, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Angle theta(t): hover until t1, smoothstep ramp of the rate to t2, cruise to t3,
        smoothstep ramp down to t3 + ramp, then stopped. Scalar math per sample: previews
        have ~11 samples, where numpy's per-call overhead would dominate."""
        w_max = tr.speed_mps / tr.radius_m
        ramp = tr.ramp_s
        cruise = 2.0 * math.pi * tr.laps / w_max
        t1 = tr.start_s
        t2 = t1 + ramp
        t3 = t2 + cruise
        r, cx, cy, h = tr.radius_m, tr.center_m[0], tr.center_m[1], tr.height_m
        rows_p, rows_v, rows_a = [], [], []
        for ti in t.tolist():
            u_in = min(max((ti - t1) / ramp, 0.0), 1.0)
            u_out = min(max((ti - t3) / ramp, 0.0), 1.0)
            omega = w_max * ((3 - 2 * u_in) * u_in * u_in - (3 - 2 * u_out) * u_out * u_out)
            alpha = w_max * 6.0 * (u_in * (1 - u_in) - u_out * (1 - u_out)) / ramp
            theta = w_max * (
                ramp * _smoothstep_integral(u_in)
                + min(max(ti - t2, 0.0), cruise)
                + ramp * (u_out - _smoothstep_integral(u_out))
            )
            c, s = math.cos(theta), math.sin(theta)
            rows_p.append((cx + r * c, cy + r * s, h))
            rows_v.append((-r * s * omega, r * c * omega, 0.0))
            rows_a.append(
                (
                    -r * c * omega * omega - r * s * alpha,
                    -r * s * omega * omega + r * c * alpha,
                    0.0,
                )
            )
        return np.array(rows_p), np.array(rows_v), np.array(rows_a)
