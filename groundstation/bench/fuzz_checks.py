"""Independent checks of what a loader accepted: finite, within the documented bounds of
``core/limits.py``, the reference inside the geofence. Written apart from the loaders so that a
loader bug is not checked by itself."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from groundstation.config.mocap_config import MocapConfig
from groundstation.core import limits as lim
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.disturbance import Fan, PaperSigma
from groundstation.core.formation import MAX_VEHICLES, MIN_VEHICLES
from groundstation.core.missions import CircleTrial, Mission, PointToPointTrial, Reference
from groundstation.core.params import VehicleParams
from groundstation.core.tube import DisturbanceSet


def _floats(obj: Any, path: str = "") -> Iterator[tuple[str, float]]:
    """Every float or int inside a dataclass tree (bools and strings skipped)."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str | bytes):
        return
    if isinstance(obj, int | float):
        yield path, float(obj)
    elif isinstance(obj, np.ndarray):
        for i, v in enumerate(obj.reshape(-1).tolist()):
            yield f"{path}[{i}]", float(v)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            yield from _floats(getattr(obj, f.name), f"{path}.{f.name}")
    elif isinstance(obj, tuple | list):
        for i, v in enumerate(obj):
            yield from _floats(v, f"{path}[{i}]")


def _non_finite(obj: Any) -> str | None:
    for path, v in _floats(obj):
        if not math.isfinite(v):
            return f"{path} = {v!r} is not finite"
    return None


def _out(name: str, v: float, b: lim.Bound) -> str | None:
    return None if b.contains(v) else f"{name} = {v!r} outside {b.allowed}"


def _first(*reasons: str | None) -> str | None:
    return next((r for r in reasons if r is not None), None)


def check_mission(m: Mission) -> str | None:
    """None if the mission is finite and within the documented bounds and its reference stays
    finite, under the speed limit and inside the geofence; else what is wrong."""
    bad = _non_finite(m)
    if bad:
        return bad
    reasons = [
        _out("duration_s", m.duration_s, lim.DURATION_S),
        None if 1.0 <= m.rate_hz <= 500.0 else f"rate_hz = {m.rate_hz}",
        None if abs(m.yaw_rad) <= math.pi + 1e-12 else f"yaw_rad = {m.yaw_rad}",
    ]
    reasons += [_out("geofence", c, lim.POSITION_M) for c in (*m.geofence.min_m, *m.geofence.max_m)]
    tr = m.trial
    if isinstance(tr, CircleTrial):
        reasons += [
            _out("radius_m", tr.radius_m, lim.RADIUS_M),
            _out("speed_mps", tr.speed_mps, lim.SPEED_MPS),
            _out("laps", tr.laps, lim.LAPS),
            _out("ramp_s", tr.ramp_s, lim.RAMP_S),
            _out("height_m", tr.height_m, lim.HEIGHT_M),
            None
            if tr.speed_mps**2 / tr.radius_m <= lim.MAX_REFERENCE_ACCEL_MPS2 * (1 + 1e-12)
            else "centripetal acceleration above the limit",
        ]
    if isinstance(tr, PointToPointTrial):
        reasons.append(None if 2 <= len(tr.waypoints) <= lim.MAX_WAYPOINTS else "waypoint count")
        reasons += [_out("hold_s", w.hold_s, lim.HOLD_S) for w in tr.waypoints]
    sig, fan = m.disturbance.paper_sigma, m.disturbance.fan
    if sig is not None:
        reasons += [
            _out("sigma_amplitude_mps2", sig.amplitude_mps2, lim.SIGMA_ACCEL_MPS2),
            _out("sigma_sample_period_s", sig.sample_period_s, lim.SIGMA_PERIOD_S),
        ]
    if fan is not None:
        reasons += [
            _out("spread_deg", math.degrees(fan.spread_rad), lim.FAN_SPREAD_DEG),
            _out("force_n", fan.force_n, lim.FAN_FORCE_N),
        ]
    bad = _first(*reasons)
    if bad:
        return bad
    ref = Reference(m)
    fence = m.geofence
    tol = 1e-9 * (1.0 + max(abs(c) for c in (*fence.min_m, *fence.max_m)))
    for t in np.linspace(0.0, m.duration_s, 24).tolist():
        s = ref.sample(t)
        pva = (*s.p_world_m.tolist(), *s.v_world_mps.tolist(), *s.a_world_mps2.tolist())
        if not all(math.isfinite(c) for c in pva):
            return f"reference at t = {t} is not finite: {pva}"
        p = s.p_world_m
        if not all(
            lo - tol <= c <= hi + tol for lo, c, hi in zip(fence.min_m, p, fence.max_m, strict=True)
        ):
            return f"reference at t = {t} leaves the geofence: {p.tolist()}"
        if float(np.linalg.norm(s.v_world_mps)) > lim.MAX_SPEED_MPS * (1 + 1e-9):
            return f"reference at t = {t} is faster than {lim.MAX_SPEED_MPS} m/s"
    if fan is not None:
        f = Fan(fan, 0.318, 0)
        for t in (fan.start_s, fan.start_s + 0.1):
            for q in (fan.position_world_m, tuple(ref.sample(0.0).p_world_m.tolist())):
                a = f.accel_world_mps2(t, (q[0] + 0.3, q[1], q[2]), (0.0, 0.0, 0.0))
                if not all(math.isfinite(c) for c in a):
                    return f"fan acceleration not finite: {a}"
    if sig is not None:
        a = PaperSigma(sig, 0).accel_world_mps2(m.duration_s, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
        if not all(math.isfinite(c) for c in a):
            return f"sigma not finite: {a}"
    if m.formation is not None:
        return _check_formation(m, ref, tol)
    return None


def _check_formation(m: Mission, ref: Reference, tol: float) -> str | None:
    """Every vehicle's path (the shared reference plus its offset) inside the geofence, every
    pair at least the minimum apart in the air and on the floor, names unique, MIN_VEHICLES..
    MAX_VEHICLES of them."""
    f = m.formation
    assert f is not None
    names = [v.name for v in f.vehicles]
    if not MIN_VEHICLES <= len(names) <= MAX_VEHICLES or len(set(names)) != len(names):
        return f"formation vehicles {names}"
    if not f.min_separation_m > 0.0 or not f.hold_timeout_s > 0.0:
        return f"formation min_separation_m {f.min_separation_m}, hold {f.hold_timeout_s}"
    offsets = [np.asarray(v.offset_m, dtype=float) for v in f.vehicles]
    for i, a in enumerate(offsets):
        for b in offsets[i + 1 :]:
            d = a - b
            if min(float(np.linalg.norm(d)), float(np.hypot(d[0], d[1]))) < f.min_separation_m:
                return f"formation pair {a.tolist()} / {b.tolist()} closer than the minimum"
    fence = m.geofence
    for t in np.linspace(0.0, m.duration_s, 24).tolist():
        p0 = ref.sample(t).p_world_m
        for v, off in zip(f.vehicles, offsets, strict=True):
            p = p0 + off
            if not all(
                lo - tol <= c <= hi + tol
                for lo, c, hi in zip(fence.min_m, p, fence.max_m, strict=True)
            ):
                return f"formation vehicle {v.name} at t = {t} leaves the geofence: {p.tolist()}"
    return None


def check_vehicle(v: VehicleParams) -> str | None:
    """None if the vehicle is finite, within bounds and its decays resolvable by the physics."""
    reasons = [
        _non_finite(v),
        _out("mass_kg", v.mass_kg, lim.MASS_KG),
        _out("thrust_time_constant_s", v.thrust_time_constant_s, lim.LAG_S),
        _out("torque_time_constant_s", v.torque_time_constant_s, lim.LAG_S),
        _out("max_tilt_deg", math.degrees(v.max_tilt_rad), lim.TILT_DEG),
        None if 0.05 <= v.hover_throttle <= 0.95 else "hover_throttle",
        None if v.min_thrust_n < v.hover_thrust_n < v.max_thrust_n else "thrust limits vs m g",
        None if v.max_thrust_n <= v.full_throttle_thrust_n * (1 + 1e-12) else "max_thrust_n",
    ]
    for j, kd, kt in zip(
        v.inertia_kgm2, v.drag_rotational_nmsprad, v.drag_translational_nspm, strict=True
    ):
        reasons += [
            _out("inertia", j, lim.INERTIA_KGM2),
            _out("drag_rotational", kd, lim.DRAG_ROTATIONAL_NMSPRAD),
            _out("drag_translational", kt, lim.DRAG_TRANSLATIONAL_NSPM),
            None if kd / j <= lim.MAX_DECAY_RATE_PER_S * (1 + 1e-12) else "rotational decay",
            None if kt / v.mass_kg <= lim.MAX_DECAY_RATE_PER_S * (1 + 1e-12) else "drag decay",
        ]
    return _first(*reasons)


def check_controllers(c: ControllersConfig) -> str | None:
    """None if every number is finite and the vehicle-side loops sit on the physics grid."""
    return _first(
        _non_finite(c),
        None if lim.divides_physics_rate(c.px4_attitude.rate_hz) else "px4 rate_hz",
        None if lim.divides_physics_rate(c.cfo_mcc.rate_hz) else "cfo_mcc rate_hz",
        None if c.mpc.horizon_np <= lim.HORIZON_STEPS[1] else "mpc horizon",
        None if c.tube_mpc.mrpi_max_terms <= lim.MRPI_MAX_TERMS[1] else "mrpi_max_terms",
        _out("residual_average_s", c.tube_mpc_adaptive.residual_average_s, lim.RESIDUAL_AVERAGE_S),
    )


def check_disturbance(d: DisturbanceSet) -> str | None:
    """None if the bound is finite, within limits and not empty."""
    reasons = [_non_finite(d)]
    for lo, hi in zip(d.sigma_lower_mps2, d.sigma_upper_mps2, strict=True):
        reasons += [
            _out("lower", lo, lim.SIGMA_BOUND_MPS2),
            _out("upper", hi, lim.SIGMA_BOUND_MPS2),
            None if lo <= hi else "empty",
        ]
    return _first(*reasons)


def check_mocap_config(c: MocapConfig) -> str | None:
    """None if the mocap calibration is finite, in the room, and gives a valid frame."""
    reasons = [_non_finite(c), _out("max_position_m", c.gate.max_position_m, lim.GATE_POSITION_M)]
    reasons += [_out("p_world_mocap_m", v, lim.POSITION_M) for v in c.p_world_mocap_m]
    bad = _first(*reasons)
    if bad:
        return bad
    return _non_finite(c.frame)
