"""Model mismatch: a true vehicle that differs from the calibration the controllers are designed on.

A :class:`Mismatch` holds the factors by which the simulated plant (the rigid body, its thrust
curve and lag, its attitude loop, the fan) and the simulated mocap differ from the nominal
calibration. It is applied to the plant's copies of those parameters only
(:func:`plant_params`, :func:`plant_mocap`, :func:`plant_controllers`, :func:`plant_mission`);
the ground station's controllers, estimator, attitude mapping and thrust conversion keep the
nominal calibration, as in a lab where the vehicle is never exactly its model.

The thrust curve: the ground station converts a collective thrust T (N) to PX4's normalized
thrust with the nominal linear curve ``T = (u / u_hover) m g``. The true vehicle's full-throttle
thrust is ``m_nom g / (u_hover,nom (1 + e))`` for a hover-throttle error ``e`` (the throttle
that would hover the nominal mass is ``(1 + e)`` times the calibrated one), and its mass is
``f_m m_nom``, so its true hover throttle is ``u_hover,nom f_m (1 + e)``.

:func:`draw_mismatches` draws N of them reproducibly from a seed; :class:`MismatchRanges`
states the ranges (the defaults are the campaign's: mass +-30 %, hover throttle +-10 %,
translational drag x0.5-x2, thrust lag 0-60 ms, mocap latency 5-40 ms and noise 0.1-2 mm,
attitude-loop bandwidth x0.5-x1.5, fan strength x0.5-x2). Ratios spanning a factor above and
below 1 symmetrically in log (x0.5-x2) are drawn log-uniform, the others uniform.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.missions import Mission
from groundstation.core.params import VehicleParams


@dataclass(frozen=True)
class Mismatch:
    """How the true vehicle and mocap differ from the nominal calibration (one draw)."""

    mass_factor: float = 1.0
    """True mass / calibrated mass."""
    hover_throttle_error: float = 0.0
    """Thrust-curve error e: the throttle that hovers the calibrated mass is (1 + e) times the
    calibrated hover throttle (e > 0: weaker motors than calibrated)."""
    drag_factor: float = 1.0
    """True translational drag K_D / calibrated, every axis."""
    thrust_lag_s: float | None = None
    """True first-order collective-thrust lag, s; None = the calibration's."""
    mocap_latency_s: float | None = None
    """True mocap latency (exposure to arrival), s; None = the sim's nominal. The poses carry
    their exposure stamps, so the estimator predicts over the true latency, as in the lab."""
    mocap_noise_m: float | None = None
    """True mocap position noise, 1-sigma per axis, m; None = the sim's nominal."""
    attitude_bandwidth_factor: float = 1.0
    """Vehicle attitude loop's bandwidth / nominal: the loop's time constants divided by it
    (PX4-like: angle P and rate P times f, rate I times f^2, rate D unchanged; CFO-MCC: the
    bandwidths a_h, a_c times f, k_p times f^2, k_d times f)."""
    fan_factor: float = 1.0
    """True fan force / the mission's (fan trials; no effect without a fan)."""

    def as_row(self) -> dict[str, float | None]:
        """The draw as CSV columns (``mm_<field>``)."""
        return {f"mm_{f.name}": getattr(self, f.name) for f in dataclasses.fields(self)}


FACTORS = tuple(f.name for f in dataclasses.fields(Mismatch))
"""The mismatch factors, in field order (CSV columns ``mm_<name>``, one plot each)."""


@dataclass(frozen=True)
class MismatchRanges:
    """Where :func:`draw_mismatches` draws each factor: (low, high), inclusive."""

    mass_factor: tuple[float, float] = (0.7, 1.3)
    """Mass +-30 %."""
    hover_throttle_error: tuple[float, float] = (-0.1, 0.1)
    """Hover throttle +-10 %."""
    drag_factor: tuple[float, float] = (0.5, 2.0)
    """Translational drag x0.5-x2 (log-uniform)."""
    thrust_lag_s: tuple[float, float] = (0.0, 0.060)
    """Thrust lag 0-60 ms."""
    mocap_latency_s: tuple[float, float] = (0.005, 0.040)
    """Mocap latency 5-40 ms."""
    mocap_noise_m: tuple[float, float] = (0.0001, 0.002)
    """Mocap noise 0.1-2 mm (1-sigma)."""
    attitude_bandwidth_factor: tuple[float, float] = (0.5, 1.5)
    """Attitude-loop bandwidth x0.5-x1.5."""
    fan_factor: tuple[float, float] = (0.5, 2.0)
    """Fan strength x0.5-x2 (log-uniform)."""

    def describe(self) -> str:
        """The ranges in words (for the report)."""
        parts = []
        for f in dataclasses.fields(self):
            lo, hi = getattr(self, f.name)
            how = "log-uniform" if f.name in LOG_UNIFORM else "uniform"
            parts.append(f"{f.name} in [{lo:g}, {hi:g}] ({how})")
        return "; ".join(parts)


LOG_UNIFORM = ("drag_factor", "fan_factor")
"""Factors drawn uniform in log (so x0.5 and x2 are equally likely)."""


def draw_mismatches(n: int, seed: int, ranges: MismatchRanges | None = None) -> list[Mismatch]:
    """``n`` draws from ``ranges``, reproducible from ``seed`` (draw i is the same whatever n
    is, so a longer campaign extends a shorter one)."""
    if n < 1:
        raise ValueError(f"n = {n}: must be >= 1")
    r = ranges if ranges is not None else MismatchRanges()
    names = [f.name for f in dataclasses.fields(r)]
    out = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        u = rng.uniform(0.0, 1.0, len(names))
        values: dict[str, float] = {}
        for name, ui in zip(names, u.tolist(), strict=True):
            lo, hi = getattr(r, name)
            if name in LOG_UNIFORM:
                values[name] = math.exp(math.log(lo) + ui * (math.log(hi) - math.log(lo)))
            else:
                values[name] = lo + ui * (hi - lo)
        out.append(Mismatch(**values))
    return out


def nominal_mismatch(
    params: VehicleParams, mocap_latency_s: float, mocap_noise_m: float
) -> Mismatch:
    """The draw that changes nothing: every factor 1, every absolute value the nominal one."""
    return Mismatch(
        thrust_lag_s=params.thrust_time_constant_s,
        mocap_latency_s=mocap_latency_s,
        mocap_noise_m=mocap_noise_m,
    )


def plant_params(params: VehicleParams, m: Mismatch) -> VehicleParams:
    """The true vehicle's parameters: mass, thrust curve (hover throttle), drag and thrust lag
    changed; inertia, torque limits and the attitude mapping's limits as calibrated."""
    hover = params.hover_throttle * m.mass_factor * (1.0 + m.hover_throttle_error)
    if not 0.0 < hover < 1.0:
        raise ValueError(
            f"mismatch {m}: true hover throttle {hover:.3f} is outside (0, 1): the vehicle "
            "cannot hover"
        )
    return dataclasses.replace(
        params,
        mass_kg=params.mass_kg * m.mass_factor,
        hover_throttle=hover,
        drag_translational_nspm=(
            params.drag_translational_nspm[0] * m.drag_factor,
            params.drag_translational_nspm[1] * m.drag_factor,
            params.drag_translational_nspm[2] * m.drag_factor,
        ),
        thrust_time_constant_s=(
            params.thrust_time_constant_s if m.thrust_lag_s is None else m.thrust_lag_s
        ),
    )


def plant_controllers(controllers: ControllersConfig, m: Mismatch) -> ControllersConfig:
    """The configuration the vehicle's attitude loops are built from, with their bandwidth
    scaled by ``m.attitude_bandwidth_factor`` (the position controllers' sections are not read
    from it)."""
    f = m.attitude_bandwidth_factor
    if f == 1.0:
        return controllers
    px4 = controllers.px4_attitude
    px4 = dataclasses.replace(
        px4,
        angle_p=_scaled(px4.angle_p, f),
        rate_p=_scaled(px4.rate_p, f),
        rate_i=_scaled(px4.rate_i, f * f),
    )
    cfo = controllers.cfo_mcc
    cfo = dataclasses.replace(
        cfo,
        a_h_radps=cfo.a_h_radps * f,
        a_c_radps=cfo.a_c_radps * f,
        k_p_per_s2=cfo.k_p_per_s2 * f * f,
        k_d_per_s=cfo.k_d_per_s * f,
    )
    return dataclasses.replace(controllers, px4_attitude=px4, cfo_mcc=cfo)


def plant_mission(mission: Mission, m: Mismatch) -> Mission:
    """The mission whose simulated disturbance the vehicle meets: the fan's force scaled."""
    fan = mission.disturbance.fan
    if fan is None or m.fan_factor == 1.0:
        return mission
    fan = dataclasses.replace(fan, force_n=fan.force_n * m.fan_factor)
    return dataclasses.replace(
        mission, disturbance=dataclasses.replace(mission.disturbance, fan=fan)
    )


def _scaled(v: tuple[float, float, float], f: float) -> tuple[float, float, float]:
    return (v[0] * f, v[1] * f, v[2] * f)
