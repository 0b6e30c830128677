"""calibration/vehicle.toml -> VehicleParams (validated; defaults are the paper's table)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.config.fields import Table, load_table, parse_table
from groundstation.core import limits as lim
from groundstation.core.params import DEFAULT_AIRFRAME, PAPER_VEHICLE, VehicleParams
from groundstation.errors import CalibrationError


@dataclass(frozen=True)
class Provenance:
    """Where a calibration file's values came from."""

    method: str
    """How they were obtained."""
    date: str
    """When (ISO date)."""
    log: str
    """The log they were estimated from, if any."""


def read_provenance(t: Table) -> Provenance:
    """The ``[source]`` table every calibration file carries."""
    s = t.table("source")
    p = Provenance(method=s.string("method"), date=s.string("date"), log=s.string("log", ""))
    s.done()
    return p


AIRFRAME_LOOP_TABLES = ("px4_attitude", "cfo_mcc")
"""controllers.toml tables an airframe file may also carry: that airframe's own settings of the
vehicle-side attitude loops, key by key over controllers.toml's."""


@dataclass(frozen=True)
class Airframe:
    """One vehicle file: the airframe's parameters and its own attitude-loop settings."""

    params: VehicleParams
    """The ``[vehicle]`` table."""
    provenance: Provenance
    """The ``[source]`` table."""
    loop_tables: dict[str, dict[str, Any]]
    """Raw ``[px4_attitude]`` / ``[cfo_mcc]`` tables present in the file (validated when merged
    into controllers.toml's, see ``config/controllers_loader.py``)."""


def load_airframe(path: str | Path, airframe: str = DEFAULT_AIRFRAME) -> Airframe:
    """Read a vehicle file (calibration/vehicle.toml or airframes/<name>.toml); every
    ``[vehicle]`` field is required (no silent physical defaults). ``airframe`` is the name
    the parameters carry.

    Every value has a documented bound (``core/limits.py``), and drag over inertia (or mass) is
    at most ``MAX_DECAY_RATE_PER_S``, so the 1200 Hz physics step resolves every decay.
    """
    return _airframe_from(load_table(path, CalibrationError), airframe)


def load_vehicle(
    path: str | Path, airframe: str = DEFAULT_AIRFRAME
) -> tuple[VehicleParams, Provenance]:
    """:func:`load_airframe`'s parameters and provenance."""
    a = load_airframe(path, airframe)
    return a.params, a.provenance


def parse_vehicle(
    text: str, source: str, airframe: str = DEFAULT_AIRFRAME
) -> tuple[VehicleParams, Provenance]:
    """Validate vehicle TOML text (``source`` names it in errors)."""
    a = _airframe_from(parse_table(text, source, CalibrationError), airframe)
    return a.params, a.provenance


def _airframe_from(t: Table, airframe: str) -> Airframe:
    params, prov = _vehicle_from(t, airframe)
    loops: dict[str, dict[str, Any]] = {}
    for name in AIRFRAME_LOOP_TABLES:
        table = t.optional_table(name)
        if table is not None:
            keys = table.keys()
            loops[name] = {k: table.raw(k) for k in keys}
    t.done()
    return Airframe(params=params, provenance=prov, loop_tables=loops)


def _vehicle_from(t: Table, airframe: str) -> tuple[VehicleParams, Provenance]:
    v = t.table("vehicle")
    mass = v.number("mass_kg", positive=True, bound=lim.MASS_KG)
    j = v.vec3("inertia_kgm2")
    if any(c <= 0.0 for c in j):
        raise v.error("inertia_kgm2", list(j), "every moment of inertia must be > 0")
    if not all(lim.INERTIA_KGM2.contains(c) for c in j):
        raise v.error("inertia_kgm2", list(j), f"every moment {lim.INERTIA_KGM2.allowed}")
    kd = v.vec3("drag_translational_nspm")
    kr = v.vec3("drag_rotational_nmsprad")
    for key, vec, bound in (
        ("drag_translational_nspm", kd, lim.DRAG_TRANSLATIONAL_NSPM),
        ("drag_rotational_nmsprad", kr, lim.DRAG_ROTATIONAL_NMSPRAD),
    ):
        if any(c < 0.0 for c in vec):
            raise v.error(key, list(vec), "drag coefficients must be >= 0")
        if not all(bound.contains(c) for c in vec):
            raise v.error(key, list(vec), f"every coefficient {bound.allowed}")
    torque = v.vec3("max_torque_nm")
    if not all(lim.AIRFRAME_TORQUE_NM.contains(c) for c in torque):
        raise v.error("max_torque_nm", list(torque), f"every axis {lim.AIRFRAME_TORQUE_NM.allowed}")
    fastest = lim.MAX_DECAY_RATE_PER_S
    if any(k / mass > fastest for k in kd):
        raise v.error(
            "drag_translational_nspm",
            list(kd),
            f"drag / mass_kg must be <= {fastest:g} 1/s (the physics step must resolve it)",
        )
    if any(k / jj > fastest for k, jj in zip(kr, j, strict=True)):
        raise v.error(
            "drag_rotational_nmsprad",
            list(kr),
            f"drag / inertia must be <= {fastest:g} 1/s per axis (the physics step must resolve it)",
        )
    params = VehicleParams(
        mass_kg=mass,
        inertia_kgm2=j,
        drag_translational_nspm=kd,
        drag_rotational_nmsprad=kr,
        hover_throttle=v.number("hover_throttle", min_value=0.05, max_value=0.95),
        thrust_time_constant_s=v.number(
            "thrust_time_constant_s", nonnegative=True, bound=lim.LAG_S
        ),
        torque_time_constant_s=v.number(
            "torque_time_constant_s", nonnegative=True, bound=lim.LAG_S
        ),
        max_tilt_rad=math.radians(
            v.number("max_tilt_deg", positive=True, max_value=80.0, bound=lim.TILT_DEG)
        ),
        min_thrust_n=v.number("min_thrust_n", nonnegative=True, bound=lim.THRUST_N),
        max_thrust_n=v.number("max_thrust_n", positive=True, bound=lim.THRUST_N),
        max_torque_nm=torque,
        airframe=airframe,
    )
    v.done()
    if params.max_thrust_n > params.full_throttle_thrust_n:
        raise v.error(
            "max_thrust_n",
            params.max_thrust_n,
            f"must be <= full-throttle thrust {params.full_throttle_thrust_n:.3f} N "
            "(m g / hover_throttle)",
        )
    if params.max_thrust_n <= params.hover_thrust_n:
        raise v.error(
            "max_thrust_n", params.max_thrust_n, f"must exceed m g = {params.hover_thrust_n:.3f} N"
        )
    if params.min_thrust_n >= params.hover_thrust_n:
        raise v.error(
            "min_thrust_n",
            params.min_thrust_n,
            f"must be below m g = {params.hover_thrust_n:.3f} N (or the vehicle cannot descend)",
        )
    return params, read_provenance(t)


def default_vehicle() -> VehicleParams:
    """The paper's vehicle, for when no calibration directory is given."""
    return PAPER_VEHICLE
