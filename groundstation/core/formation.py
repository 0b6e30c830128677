"""Formation missions: N vehicles flying one shared reference, each shifted by its own offset.

A formation mission is a normal mission (its trial is the *shared reference*) plus a
:class:`Formation`: the vehicles, each with a world ENU offset from the reference, the minimum
separation between any two of them, and what the others do when one leaves the formation.
Vehicle ``i`` flies ``reference(t) + offset_i`` (:func:`vehicle_mission`), a rigid translation,
so a pair stays exactly ``|offset_a - offset_b|`` apart for the whole trial; on the floor (before
take-off, after landing) they stand below their start points, ``|offset_a - offset_b|`` projected
on the ground apart. The loader (``config/mission_loader.py``) checks both against
``min_separation_m`` and every vehicle's own mission against the geofence and walls; in flight
:func:`separation_breaches` gives the pairs that came too close.

Vehicle ``i`` (0-based, the file's order) follows PX4 SITL's instance convention (offboard port
14540 + i, vehicle port 14580 + i, system id i + 1, the mock's control port 14590 + i), hence at
most :data:`MAX_VEHICLES`. Its name is its mocap rigid body and its log namespace ("/<name>/...").
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from groundstation.core.limits import Bound
from groundstation.core.missions import (
    CircleTrial,
    FanTrial,
    Mission,
    PointToPointTrial,
    Reference,
    TakeoffTrial,
    Trial,
    Vec3,
    Waypoint,
)
from groundstation.core.signals import FloatArray

MIN_VEHICLES = 2
"""Fewer is a single-vehicle mission (no [formation] table)."""
MAX_VEHICLES = 10
"""Instance ports: vehicles send from 14580 + i and the mock listens on 14590 + i, which overlap
from i = 10 on."""
OFFSET_M = Bound(-100.0, 100.0, "m", "per axis, a formation within a lab")
SEPARATION_M = Bound(0.01, 100.0, "m", "between two vehicles in a lab")
HOLD_TIMEOUT_S = Bound(0.1, 600.0, "s", "a hover the battery allows")
RESERVED_NAMES = frozenset(
    {"control", "estimate", "events", "formation", "mocap", "reference", "scene", "tf", "vehicle"}
)
"""The first parts of a log's own channel names (``/control/setpoint``, ``/mocap/<body>/pose``,
``/formation/separation``, ...): a vehicle so named would be read as one of them."""
NAME_RULE = (
    "1 to 32 letters, digits, '_', '-' or '.', starting with a letter, and not one of "
    + ", ".join(sorted(RESERVED_NAMES))
)
"""Vehicle names are mocap rigid-body names (their zenoh key), log namespaces ("/<name>/...")
and command-line arguments: a subset of what the mocap config accepts for a body (no spaces, no
'/', no zenoh wildcards)."""
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_.\-]{0,31}")


def valid_vehicle_name(name: str) -> bool:
    """Whether ``name`` follows :data:`NAME_RULE`."""
    return _NAME.fullmatch(name) is not None and name not in RESERVED_NAMES


class FormationRule(StrEnum):
    """What the other vehicles do when one leaves the formation (a failsafe, a landing)."""

    LAND = "land"
    """Land where they are."""
    HOLD = "hold"
    """Hover where they are for ``hold_timeout_s``, then land."""


@dataclass(frozen=True)
class FormationVehicle:
    """One vehicle of a formation."""

    name: str
    """Mocap rigid-body name and log namespace (:data:`NAME_RULE`)."""
    index: int
    """Instance i, 0-based (the file's order): ports 14540 + i / 14580 + i, system id i + 1."""
    offset_m: Vec3
    """Offset from the shared reference, world ENU, m."""


@dataclass(frozen=True)
class Formation:
    """The vehicles of a formation mission and its separation rule."""

    vehicles: tuple[FormationVehicle, ...]
    """In instance order (``vehicles[i].index == i``), names unique."""
    min_separation_m: float
    """No two vehicles closer than this, m (checked at load, monitored in flight)."""
    on_failsafe: FormationRule
    """What the others do when one vehicle leaves the formation."""
    hold_timeout_s: float
    """With ``HOLD``: how long the others hover before landing, s."""

    @property
    def names(self) -> tuple[str, ...]:
        """The vehicles' names in instance order."""
        return tuple(v.name for v in self.vehicles)

    def vehicle(self, name: str) -> FormationVehicle:
        """The vehicle called ``name``; KeyError naming the formation's vehicles if none is."""
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(f"no vehicle {name!r} in the formation (vehicles: {', '.join(self.names)})")


def _shift(p: Vec3, d: Vec3) -> Vec3:
    return (p[0] + d[0], p[1] + d[1], p[2] + d[2])


def shifted_trial(trial: Trial, offset_m: Vec3) -> Trial:
    """``trial`` translated by ``offset_m`` (world ENU, m): every position of its reference moves
    by the offset, every time, speed and ramp stays."""
    dx, dy, dz = offset_m
    if isinstance(trial, TakeoffTrial):
        return TakeoffTrial(
            start_m=(trial.start_m[0] + dx, trial.start_m[1] + dy), height_m=trial.height_m + dz
        )
    if isinstance(trial, PointToPointTrial):
        return PointToPointTrial(
            waypoints=tuple(
                Waypoint(p_world_m=_shift(w.p_world_m, offset_m), hold_s=w.hold_s)
                for w in trial.waypoints
            )
        )
    if isinstance(trial, CircleTrial):
        return replace(
            trial,
            center_m=(trial.center_m[0] + dx, trial.center_m[1] + dy),
            height_m=trial.height_m + dz,
        )
    if isinstance(trial, FanTrial):
        return FanTrial(hover_m=_shift(trial.hover_m, offset_m))
    raise TypeError(f"unknown trial type {type(trial).__name__}")


def vehicle_mission(mission: Mission, vehicle: FormationVehicle) -> Mission:
    """The vehicle's own single-vehicle mission: the trial shifted by its offset, named
    ``"<mission>/<vehicle>"``, no formation; geofence, walls, disturbance (the fan stays where it
    stands in the room), rate, yaw and duration unchanged."""
    return replace(
        mission,
        name=f"{mission.name}/{vehicle.name}",
        trial=shifted_trial(mission.trial, vehicle.offset_m),
        formation=None,
    )


def start_points_m(mission: Mission) -> dict[str, FloatArray]:
    """Where each vehicle's trial starts, world ENU, m, by name (the take-off point on the floor
    for a take-off trial); ValueError for a mission without a formation."""
    if mission.formation is None:
        raise ValueError(f"mission {mission.name!r} has no [formation]")
    return {
        v.name: Reference(vehicle_mission(mission, v)).start_position()
        for v in mission.formation.vehicles
    }


def pair_distances_m(formation: Formation) -> list[tuple[str, str, float, float]]:
    """Every pair (a, b, distance in flight m, distance on the floor m), in file order: in flight
    the rigid translation keeps ``|offset_a - offset_b|``; on the floor (below the start points)
    its horizontal part."""
    out = []
    vs = formation.vehicles
    for i, a in enumerate(vs):
        for b in vs[i + 1 :]:
            d = [a.offset_m[k] - b.offset_m[k] for k in range(3)]
            out.append((a.name, b.name, math.hypot(*d), math.hypot(d[0], d[1])))
    return out


def separation_breaches(
    p_world_m: Mapping[str, FloatArray | Vec3], min_separation_m: float
) -> list[tuple[str, str, float]]:
    """Pairs closer than ``min_separation_m``: (a, b, distance m) with a < b, sorted by (a, b).

    ``p_world_m``: each vehicle's position, world ENU, m, by name (vehicles without a position
    now are simply left out)."""
    names = sorted(p_world_m)
    pts = [np.asarray(p_world_m[n], dtype=np.float64).tolist() for n in names]
    out = []
    for i, a in enumerate(names):
        for j in range(i + 1, len(names)):
            d = math.dist(pts[i], pts[j])
            if d < min_separation_m:
                out.append((a, names[j], d))
    return out


def closest_pair(p_world_m: Mapping[str, FloatArray | Vec3]) -> tuple[str, str, float] | None:
    """The two vehicles closest to each other (a < b) and their distance, m (None: fewer than
    two positions); ``p_world_m`` as for :func:`separation_breaches`."""
    found = separation_breaches(p_world_m, math.inf)
    return min(found, key=lambda x: x[2]) if found else None
