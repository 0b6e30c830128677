"""Mission files (TOML) -> validated :class:`~groundstation.core.missions.Mission`.

Layout (see missions/*.toml for commented examples)::

    [mission]      name, kind, rate_hz, duration_s, yaw_deg
    [geofence]     min_m = [x, y, z], max_m = [x, y, z]
    [disturbance]  paper_sigma = true|false, sigma_axes = [bool, bool, bool]
    [disturbance.fan]  position_m, direction, force_n, reference_distance_m, spread_deg,
                       gust_fraction, gust_time_constant_s, start_s
    [takeoff] | [point_to_point] | [circle] | [fan]   the trial's own table (matching kind)
    [[wall]]       optional keep-out walls: axis = "x"|"y"|"z", max_m = v (p <= v) or min_m = v
    [formation]    optional, N vehicles on the trial as a shared reference (core/formation.py):
                   min_separation_m, on_failsafe = "land"|"hold", hold_timeout_s (default 10)
    [[formation.vehicle]]  name (mocap rigid body, log namespace), offset_m = [x, y, z]

Every number has a documented bound (``core/limits.py``; the error names it). Validation costs
the same whatever the values: the geofence is checked against the reference's exact extent (its
waypoints, hover point or the bounding box of the circle's arc), never by sampling in time.
"""

from __future__ import annotations

import math
from pathlib import Path

from groundstation.config.fields import Table, parse_table, read_text
from groundstation.core import formation as fm
from groundstation.core import limits as lim
from groundstation.core.disturbance import PAPER_SIGMA, FanConfig, PaperSigmaConfig
from groundstation.core.missions import (
    CircleTrial,
    FanTrial,
    Geofence,
    Mission,
    PointToPointTrial,
    SimDisturbance,
    TakeoffTrial,
    Trial,
    Wall,
    Waypoint,
    circle_end_angle_rad,
)
from groundstation.errors import MissionError

KINDS = ("takeoff", "point_to_point", "circle", "fan")
MAX_WALLS = 6
"""At most one wall per side of the box."""


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raises MissionError with one line on any problem."""
    text = read_text(path, MissionError)
    return _mission_from_table(parse_table(text, str(path), MissionError), text)


def parse_mission(text: str, source: str) -> Mission:
    """Validate mission TOML text (``source`` names it in errors)."""
    return _mission_from_table(parse_table(text, source, MissionError), text)


def _mission_from_table(t: Table, text: str) -> Mission:
    m = t.table("mission")
    name = m.string("name")
    kind = m.string("kind", choices=KINDS)
    rate_hz = m.number("rate_hz", 30.0, min_value=1.0, max_value=500.0)
    yaw_rad = math.radians(m.number("yaw_deg", 0.0, min_value=-180.0, max_value=180.0))
    has_duration = m.has("duration_s")
    duration_s = (
        m.number("duration_s", positive=True, bound=lim.DURATION_S) if has_duration else 0.0
    )
    m.done()

    g = t.table("geofence")
    lo, hi = g.vec3("min_m", bound=lim.POSITION_M), g.vec3("max_m", bound=lim.POSITION_M)
    for i, axis in enumerate("xyz"):
        if lo[i] >= hi[i]:
            raise g.error("max_m", list(hi), f"must exceed min_m on every axis ({axis})")
    g.done()
    fence = Geofence(lo, hi)

    disturbance = _disturbance(t.optional_table("disturbance"))
    walls = _walls(t, fence) if t.has("wall") else ()
    trial = _trial(t, kind)
    for other in KINDS:
        if other != kind and t.has(other):
            raise t.error(other, "...", f"a [{other}] table does not belong in a '{kind}' mission")
    f = t.optional_table("formation")
    formation = _formation(f) if f is not None else None
    end_s = _trial_end_s(trial)
    if not has_duration:
        duration_s = min(end_s + 2.0, lim.DURATION_S.hi)
    elif duration_s < end_s:
        raise m.error("duration_s", duration_s, f"must be >= {end_s:.2f} s, the trial's own length")
    t.done()

    mission = Mission(
        name=name,
        kind=kind,
        rate_hz=rate_hz,
        duration_s=duration_s,
        yaw_rad=yaw_rad,
        geofence=fence,
        disturbance=disturbance,
        trial=trial,
        source=t.source,
        text=text,
        walls=walls,
        formation=formation,
    )
    if f is not None and formation is not None:
        _check_formation(f, mission, formation)
    else:
        _check_inside_fence(t, mission)
    return mission


def _formation(f: Table) -> fm.Formation:
    """The ``[formation]`` table and its ``[[formation.vehicle]]`` array."""
    min_sep = f.number("min_separation_m", bound=fm.SEPARATION_M)
    rule = fm.FormationRule(f.string("on_failsafe", choices=[r.value for r in fm.FormationRule]))
    hold_s = f.number("hold_timeout_s", 10.0, bound=fm.HOLD_TIMEOUT_S)
    tables = f.tables("vehicle")
    if not fm.MIN_VEHICLES <= len(tables) <= fm.MAX_VEHICLES:
        raise f.error(
            "vehicle",
            f"{len(tables)} [[formation.vehicle]]",
            f"a formation has {fm.MIN_VEHICLES} to {fm.MAX_VEHICLES} vehicles (vehicle i uses "
            "ports 14540 + i and 14580 + i, the mock's control port 14590 + i: more would overlap)",
        )
    vehicles: list[fm.FormationVehicle] = []
    for i, v in enumerate(tables):
        name = v.string("name")
        if not fm.valid_vehicle_name(name):
            raise v.error("name", name, f"must be {fm.NAME_RULE} (a mocap rigid-body name)")
        for other in vehicles:
            if other.name == name:
                raise v.error(
                    "name",
                    name,
                    f"already names formation.vehicle[{other.index}]: names are unique",
                )
        offset = v.vec3("offset_m", bound=fm.OFFSET_M)
        v.done()
        vehicles.append(fm.FormationVehicle(name=name, index=i, offset_m=offset))
    f.done()
    return fm.Formation(
        vehicles=tuple(vehicles), min_separation_m=min_sep, on_failsafe=rule, hold_timeout_s=hold_s
    )


def _check_formation(f: Table, mission: Mission, formation: fm.Formation) -> None:
    """Separation of every pair over the whole flight, then every vehicle's own mission.

    The shift is a rigid translation: a pair keeps ``|offset_a - offset_b|`` all trial long, and
    on the floor (take-off, landing, below the start points) its horizontal part, the smaller.
    Speeds and accelerations do not change with it (checked once, on the shared trial); the
    geofence, the walls and the heights are checked on each vehicle's shifted reference.
    """
    for a, b, flight_m, floor_m in fm.pair_distances_m(formation):
        worst_m, where = (
            (floor_m, "on the floor") if floor_m < flight_m else (flight_m, "in flight")
        )
        if worst_m < formation.min_separation_m:
            raise f.error(
                "min_separation_m",
                formation.min_separation_m,
                f"vehicles {a!r} and {b!r} are {worst_m:.3g} m apart {where} (their offset_m "
                f"differ by {flight_m:.3g} m, {floor_m:.3g} m horizontally): every pair must be "
                f">= {formation.min_separation_m:g} m apart",
            )
    for v in formation.vehicles:
        shown = [round(c, 3) for c in v.offset_m]
        who = f" for formation.vehicle[{v.index}] {v.name!r} (offset_m = {shown})"
        _check_inside_fence(f, fm.vehicle_mission(mission, v), who)


def _walls(t: Table, fence: Geofence) -> tuple[Wall, ...]:
    """The ``[[wall]]`` entries: one axis and one side each, strictly inside the geofence."""
    tables = t.tables("wall")
    if len(tables) > MAX_WALLS:
        raise t.error("wall", f"{len(tables)} walls", f"at most {MAX_WALLS} allowed")
    walls: list[Wall] = []
    for w in tables:
        axis = w.string("axis", choices=("x", "y", "z"))
        if w.has("max_m") == w.has("min_m"):
            raise w.fail(
                f"{w.field_name('max_m')} / {w.field_name('min_m')}: give exactly one "
                "(max_m = v keeps p <= v, min_m = v keeps p >= v)"
            )
        key = "max_m" if w.has("max_m") else "min_m"
        value = w.number(key, bound=lim.POSITION_M)
        i = "xyz".index(axis)
        if not fence.min_m[i] < value < fence.max_m[i]:
            raise w.error(
                key,
                value,
                f"must lie strictly inside the geofence on {axis}, "
                f"({fence.min_m[i]:g}, {fence.max_m[i]:g}) m",
            )
        w.done()
        walls.append(Wall(axis=axis, position_m=value, keep_below=key == "max_m"))
    return tuple(walls)


def _disturbance(d: Table | None) -> SimDisturbance:
    if d is None:
        return SimDisturbance(paper_sigma=None, fan=None)
    sigma: PaperSigmaConfig | None = None
    if d.boolean("paper_sigma", False):
        axes = tuple(bool(a) for a in d.vector("sigma_axes", 3, [1, 1, 1]))
        sigma = PaperSigmaConfig(
            amplitude_mps2=d.number(
                "sigma_amplitude_mps2",
                PAPER_SIGMA.amplitude_mps2,
                nonnegative=True,
                bound=lim.SIGMA_ACCEL_MPS2,
            ),
            omega_radps=d.number(
                "sigma_omega_radps",
                PAPER_SIGMA.omega_radps,
                nonnegative=True,
                bound=lim.SIGMA_OMEGA_RADPS,
            ),
            noise_max_mps2=d.number(
                "sigma_noise_max_mps2",
                PAPER_SIGMA.noise_max_mps2,
                nonnegative=True,
                bound=lim.SIGMA_ACCEL_MPS2,
            ),
            sample_period_s=d.number(
                "sigma_sample_period_s",
                PAPER_SIGMA.sample_period_s,
                positive=True,
                bound=lim.SIGMA_PERIOD_S,
            ),
            axes=(axes[0], axes[1], axes[2]),
        )
    fan: FanConfig | None = None
    f = d.optional_table("fan")
    if f is not None:
        direction = f.vec3("direction", bound=lim.DIRECTION)
        if math.hypot(*direction) < 1e-9:
            raise f.error("direction", list(direction), "must be a non-zero vector")
        fan = FanConfig(
            position_world_m=f.vec3("position_m", bound=lim.POSITION_M),
            direction_world=direction,
            force_n=f.number("force_n", nonnegative=True, bound=lim.FAN_FORCE_N),
            reference_distance_m=f.number(
                "reference_distance_m", positive=True, bound=lim.FAN_DISTANCE_M
            ),
            spread_rad=math.radians(
                f.number("spread_deg", positive=True, max_value=90.0, bound=lim.FAN_SPREAD_DEG)
            ),
            gust_fraction=f.number(
                "gust_fraction", 0.0, nonnegative=True, max_value=1.0, bound=lim.GUST_FRACTION
            ),
            gust_time_constant_s=f.number(
                "gust_time_constant_s", 0.5, positive=True, bound=lim.GUST_TIME_CONSTANT_S
            ),
            start_s=f.number("start_s", 0.0, nonnegative=True, bound=lim.TIME_S),
        )
        f.done()
    d.done()
    return SimDisturbance(paper_sigma=sigma, fan=fan)


def _height(s: Table, key: str, p: tuple[float, ...]) -> None:
    if not lim.HEIGHT_M.contains(p[2]):
        allowed = "height (z) must be > 0" if p[2] <= 0.0 else f"height (z) {lim.HEIGHT_M.allowed}"
        raise s.error(key, list(p), allowed)


def _trial(t: Table, kind: str) -> Trial:
    s = t.table(kind)
    trial: Trial
    if kind == "takeoff":
        x, y = s.vector("start_m", 2, [0.0, 0.0], bound=lim.POSITION_M)
        height = s.number("height_m", positive=True, bound=lim.HEIGHT_M)
        trial = TakeoffTrial(start_m=(x, y), height_m=height)
    elif kind == "point_to_point":
        tables = s.tables("waypoints")
        if len(tables) > lim.MAX_WAYPOINTS:
            raise s.error(
                "waypoints", f"{len(tables)} waypoints", f"at most {lim.MAX_WAYPOINTS} allowed"
            )
        wps = []
        for w in tables:
            p = w.vec3("position_m", bound=lim.POSITION_M)
            _height(w, "position_m", p)
            wps.append(
                Waypoint(p_world_m=p, hold_s=w.number("hold_s", positive=True, bound=lim.HOLD_S))
            )
            w.done()
        if len(wps) < 2:
            raise s.error(
                "waypoints",
                f"{len(wps)} waypoint(s)",
                "needs at least 2 [[point_to_point.waypoints]]",
            )
        trial = PointToPointTrial(waypoints=tuple(wps))
    elif kind == "circle":
        trial = _circle(s)
    else:
        p = s.vec3("hover_m", bound=lim.POSITION_M)
        _height(s, "hover_m", p)
        trial = FanTrial(hover_m=p)
    s.done()
    return trial


def _circle(s: Table) -> CircleTrial:
    cx, cy = s.vector("center_m", 2, bound=lim.POSITION_M)
    radius = s.number("radius_m", positive=True, bound=lim.RADIUS_M)
    if s.has("speed_mps") and s.has("period_s"):
        raise s.error("period_s", s.number("period_s"), "give speed_mps or period_s, not both")
    if s.has("period_s"):
        period = s.number("period_s", positive=True, bound=lim.PERIOD_S)
        speed = 2.0 * math.pi * radius / period
        if not lim.SPEED_MPS.contains(speed):
            raise s.error(
                "period_s",
                period,
                f"gives {speed:.4g} m/s along the circle (2 pi radius_m / period_s), which "
                f"{lim.SPEED_MPS.allowed}: period_s in [{2.0 * math.pi * radius / lim.SPEED_MPS.hi:.4g}, "
                f"{2.0 * math.pi * radius / lim.SPEED_MPS.lo:.4g}] s for this radius",
            )
    else:
        speed = s.number("speed_mps", positive=True, max_value=5.0, bound=lim.SPEED_MPS)
    accel = speed * speed / radius
    if accel > lim.MAX_REFERENCE_ACCEL_MPS2:
        raise s.error(
            "radius_m",
            radius,
            f"asks for {accel:.4g} m/s^2 towards the centre (speed^2 / radius_m): must be <= "
            f"{lim.MAX_REFERENCE_ACCEL_MPS2:g} m/s^2 (about 1 g): a larger radius or a lower speed",
        )
    trial = CircleTrial(
        center_m=(cx, cy),
        radius_m=radius,
        height_m=s.number("height_m", positive=True, bound=lim.HEIGHT_M),
        speed_mps=speed,
        laps=s.number("laps", positive=True, bound=lim.LAPS),
        ramp_s=s.number("ramp_s", 3.0, positive=True, bound=lim.RAMP_S),
        start_s=s.number("start_s", 1.0, nonnegative=True, bound=lim.TIME_S),
    )
    end_s = _trial_end_s(trial)
    if end_s > lim.DURATION_S.hi:
        raise s.error(
            "laps",
            trial.laps,
            f"the trial would last {end_s:.4g} s (start_s + 2 ramp_s + laps x 2 pi radius_m / "
            f"speed): must be <= {lim.DURATION_S.hi:g} s",
        )
    return trial


def _trial_end_s(trial: Trial) -> float:
    if isinstance(trial, CircleTrial):
        w = trial.speed_mps / trial.radius_m
        return trial.start_s + 2.0 * trial.ramp_s + 2.0 * math.pi * trial.laps / w
    if isinstance(trial, PointToPointTrial):
        return sum(w.hold_s for w in trial.waypoints)
    return 0.0


def _reference_points(tr: Trial) -> list[tuple[str, tuple[float, float, float]]]:
    """The points that bound the reference's extent over [0, duration_s], each with where it is.

    Exact and of bounded cost: the reference is piecewise constant at its waypoints (takeoff,
    point-to-point, fan) or runs along an arc of the circle from angle 0 to its end angle, whose
    extent is reached at the arc's ends or at the axis crossings (multiples of 90 deg) on it.
    """
    if isinstance(tr, TakeoffTrial):
        return [("the take-off height", (tr.start_m[0], tr.start_m[1], tr.height_m))]
    if isinstance(tr, PointToPointTrial):
        return [(f"waypoint {i}", w.p_world_m) for i, w in enumerate(tr.waypoints)]
    if isinstance(tr, FanTrial):
        return [("the hover point", tr.hover_m)]
    end = circle_end_angle_rad(tr)
    angles = [0.0, end] + [k * 0.5 * math.pi for k in range(1, 5) if k * 0.5 * math.pi < end]
    return [
        (
            f"the circle at {math.degrees(a) % 360.0:.1f} deg",
            (
                tr.center_m[0] + tr.radius_m * math.cos(a),
                tr.center_m[1] + tr.radius_m * math.sin(a),
                tr.height_m,
            ),
        )
        for a in angles
    ]


def _check_inside_fence(t: Table, mission: Mission, who: str = "") -> None:
    """Every point the reference reaches in [0, duration_s] must lie inside the geofence, on the
    allowed side of every wall and above the ground (``who``: which vehicle's reference, for the
    messages of a formation; "" for a single vehicle)."""
    fence = mission.geofence
    for where, p in _reference_points(mission.trial):
        at = f"{where}, p = {[round(float(c), 3) for c in p]} m{who}"
        if not fence.contains(p):
            raise t.fail(
                f"geofence = {list(fence.min_m)}..{list(fence.max_m)}: the reference leaves it "
                f"at {at}"
            )
        for i, wall in enumerate(mission.walls):
            if not wall.allows(p):
                raise t.fail(
                    f"wall[{i}] ({wall.describe()}): the reference crosses it at {at} (a wall "
                    "must leave the reference on its allowed side)"
                )
        if who and not lim.HEIGHT_M.contains(p[2]):
            raise t.fail(f"the reference's height at {at}: {lim.HEIGHT_M.allowed}")
