"""Simulated disturbances (seeded, reproducible). Pure: time and state are arguments.

Units: every model here returns an *acceleration* on the vehicle's centre of mass in world ENU
(m/s^2), the quantity the model adds to V'. The paper's sigma_D is already an acceleration (it
sits next to G in V' = R F / m + G + D); the fan is physically a force (N, from the air stream),
so it is divided by the mass here, at its source, where the mass is known.

- Paper: sigma_i(t) = 0.5 sin(0.1 t) + U(0, 0.1) per axis (uniform, MATLAB's rand; bounded as a
  tube needs). The random part is drawn once per ``sample_period_s`` (zero-order hold), so
  the disturbance does not depend on the integrator's step.
- Fan: force along the fan axis, peak ``force_n`` at ``reference_distance_m``, decaying with the
  inverse square of the distance beyond it and with a Gaussian profile in the off-axis angle,
  zero behind the fan; gusts multiply it by (1 + a first-order random process).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

Vec3 = tuple[float, float, float]


class Disturbance(Protocol):
    """An external acceleration field acting on the vehicle."""

    def accel_world_mps2(self, t_s: float, p_world_m: Vec3, v_world_mps: Vec3) -> Vec3:
        """Acceleration on the centre of mass, world ENU, m/s^2, at time ``t_s``."""
        ...


@dataclass(frozen=True)
class PaperSigmaConfig:
    """The paper's sigma_i = amplitude sin(omega t) + U(0, noise) on each enabled axis."""

    amplitude_mps2: float
    """Sine amplitude, m/s^2 (paper: 0.5)."""
    omega_radps: float
    """Sine angular frequency, rad/s (paper: 0.1)."""
    noise_max_mps2: float
    """Upper end of the uniform part U(0, noise), m/s^2 (paper: 0.1)."""
    sample_period_s: float
    """Hold time of each random draw, s."""
    axes: tuple[bool, bool, bool]
    """Which world axes (x, y, z) are disturbed."""

    @property
    def bound_mps2(self) -> tuple[float, float]:
        """(lower, upper) of sigma_i over all t: [-amplitude, amplitude + noise]."""
        return (-self.amplitude_mps2, self.amplitude_mps2 + self.noise_max_mps2)


PAPER_SIGMA = PaperSigmaConfig(
    amplitude_mps2=0.5,
    omega_radps=0.1,
    noise_max_mps2=0.1,
    sample_period_s=0.01,
    axes=(True, True, True),
)


@dataclass(frozen=True)
class FanConfig:
    """A fan blowing on the flight area (fan trials)."""

    position_world_m: Vec3
    """Fan centre, world ENU, m."""
    direction_world: Vec3
    """Blowing direction, world ENU (normalized on use)."""
    force_n: float
    """Force on the vehicle on the axis at ``reference_distance_m``, N."""
    reference_distance_m: float
    """Distance up to which the on-axis force is ``force_n``, m."""
    spread_rad: float
    """Angular width (1-sigma of the Gaussian profile) of the air stream, rad."""
    gust_fraction: float
    """Standard deviation of the gust factor (0 = steady), dimensionless."""
    gust_time_constant_s: float
    """Correlation time of the gusts, s."""
    start_s: float
    """Mission time the fan switches on, s."""


class PaperSigma:
    """The paper's disturbance on each enabled axis, reproducible from a seed."""

    def __init__(self, config: PaperSigmaConfig, seed: int) -> None:
        self._config = config
        self._rng = np.random.default_rng(seed)
        self._base = 0
        self._draws: list[list[float]] = []

    def _noise(self, block: int) -> list[float]:
        """The uniform draw of time block ``block``: the k-th draw of the seeded stream, so the
        sequence depends on time alone, not on how often the caller asks. Drawn 4096 at a time;
        blocks are only visited forward, so earlier chunks are let go."""
        while block >= self._base + len(self._draws):
            self._base += len(self._draws)
            self._draws = self._rng.uniform(
                0.0, self._config.noise_max_mps2, size=(4096, 3)
            ).tolist()
        return self._draws[max(0, block - self._base)]

    def accel_world_mps2(self, t_s: float, p_world_m: Vec3, v_world_mps: Vec3) -> Vec3:
        """sigma(t) per axis, m/s^2 (random part held over ``sample_period_s``)."""
        c = self._config
        n = self._noise(max(0, int(t_s // c.sample_period_s)))
        s = c.amplitude_mps2 * math.sin(c.omega_radps * t_s)
        return (
            (s + n[0]) if c.axes[0] else 0.0,
            (s + n[1]) if c.axes[1] else 0.0,
            (s + n[2]) if c.axes[2] else 0.0,
        )


class Fan:
    """Fan force field with gusts (an Ornstein-Uhlenbeck gust factor), as an acceleration."""

    def __init__(self, config: FanConfig, mass_kg: float, seed: int) -> None:
        self._c = config
        d = np.asarray(config.direction_world, dtype=float)
        self._dir = d / np.linalg.norm(d)
        self._mass_kg = mass_kg
        self._rng = np.random.default_rng(seed + 7919)
        self._gust = 0.0
        self._t_last: float | None = None

    def force_world_n(self, t_s: float, p_world_m: Vec3) -> Vec3:
        """Fan force on a vehicle at ``p_world_m``, world ENU, N."""
        c = self._c
        if t_s < c.start_s:
            return (0.0, 0.0, 0.0)
        self._advance_gust(t_s)
        rel = np.asarray(p_world_m, dtype=float) - np.asarray(c.position_world_m, dtype=float)
        dist = float(np.linalg.norm(rel))
        if dist < 1e-6:
            return (0.0, 0.0, 0.0)
        cos_a = float(rel @ self._dir) / dist
        if cos_a <= 0.0:
            return (0.0, 0.0, 0.0)
        angle = math.acos(min(1.0, cos_a))
        radial = 1.0 if dist <= c.reference_distance_m else (c.reference_distance_m / dist) ** 2
        # Beyond 40 spreads the Gaussian is 0 in float (and squaring the ratio could overflow).
        ratio = angle / c.spread_rad
        profile = math.exp(-0.5 * ratio * ratio) if ratio < 40.0 else 0.0
        mag = c.force_n * radial * profile * max(0.0, 1.0 + self._gust)
        f = mag * self._dir
        return (float(f[0]), float(f[1]), float(f[2]))

    def accel_world_mps2(self, t_s: float, p_world_m: Vec3, v_world_mps: Vec3) -> Vec3:
        """Fan force / m, world ENU, m/s^2."""
        fx, fy, fz = self.force_world_n(t_s, p_world_m)
        return (fx / self._mass_kg, fy / self._mass_kg, fz / self._mass_kg)

    def _advance_gust(self, t_s: float) -> None:
        c = self._c
        if self._t_last is None:
            self._t_last = t_s
            return
        dt = t_s - self._t_last
        if dt <= 0.0 or c.gust_fraction <= 0.0:
            return
        self._t_last = t_s
        # Exact OU update: stationary std = gust_fraction, correlation time tau.
        a = math.exp(-dt / c.gust_time_constant_s)
        self._gust = a * self._gust + c.gust_fraction * math.sqrt(1.0 - a * a) * float(
            self._rng.standard_normal()
        )


class SumOfDisturbances:
    """Several disturbances acting together."""

    def __init__(self, parts: list[Disturbance]) -> None:
        self._parts = parts

    def accel_world_mps2(self, t_s: float, p_world_m: Vec3, v_world_mps: Vec3) -> Vec3:
        """Sum of the parts, world ENU, m/s^2."""
        x = y = z = 0.0
        for d in self._parts:
            ax, ay, az = d.accel_world_mps2(t_s, p_world_m, v_world_mps)
            x += ax
            y += ay
            z += az
        return (x, y, z)
