"""Faults the mock vehicle can play, how the CLI and the control channel name them, and the
wind/fan disturbance they put on the airframe."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

from groundstation.core.disturbance import Fan, FanConfig
from groundstation.core.rotations import Vec3
from groundstation.errors import UsageError

DEFAULT_FAN = FanConfig(
    position_world_m=(-1.5, 0.0, 1.0),
    direction_world=(1.0, 0.0, 0.0),
    force_n=0.5,
    reference_distance_m=1.0,
    spread_rad=0.35,
    gust_fraction=0.2,
    gust_time_constant_s=0.5,
    start_s=0.0,
)
"""A desk fan 1.5 m west of the origin at 1 m height blowing east (``--fault fan``)."""


@dataclass(frozen=True)
class MockFaults:
    """Faults the mock can play; all off by default."""

    mocap_dropout: bool = False
    """No poses are published."""
    mocap_freeze: bool = False
    """The last pose is published again and again, with fresh stamps and sequence numbers."""
    mocap_freeze_stamp: bool = False
    """The last pose is published again and again with its own stamp and sequence number (a
    driver re-sending one frame: the same stamp repeated)."""
    mocap_offset_m: Vec3 = (0.0, 0.0, 0.0)
    """Added to every published position, world ENU, m (on for a few poses: an outlier jump)."""
    mocap_drift_mps: Vec3 = (0.0, 0.0, 0.0)
    """A position bias growing at this rate from when it is set, world ENU, m/s (a slow drift:
    a marker slipping, a calibration walking); set back to zero it stops growing and the bias
    it reached stays."""
    mocap_nan: bool = False
    """Poses are published with NaN positions (bad input the ground station must reject)."""
    mocap_garbage: bool = False
    """Malformed payloads are published instead of poses."""
    link_down: bool = False
    """MAVLink: nothing in, nothing out."""
    link_down_in: bool = False
    """MAVLink ground -> vehicle lost: the vehicle hears nothing, it still sends."""
    link_down_out: bool = False
    """MAVLink vehicle -> ground lost: nothing the vehicle sends arrives, it still hears."""
    packet_loss: float = 0.0
    """MAVLink: probability of losing each datagram, each direction, 0..1."""
    link_delay_s: float = 0.0
    """MAVLink: extra latency of every datagram, each direction, s."""
    wind_force_n: Vec3 = (0.0, 0.0, 0.0)
    """A constant force on the vehicle, world ENU, N."""
    fan: FanConfig | None = None
    """A fan blowing on the flight area."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.packet_loss <= 1.0:
            raise UsageError(f"fault packet_loss = {self.packet_loss}: must be in [0, 1]")
        if not (math.isfinite(self.link_delay_s) and 0.0 <= self.link_delay_s <= 10.0):
            raise UsageError(f"fault link_delay_s = {self.link_delay_s}: must be in [0, 10] s")
        for name in ("wind_force_n", "mocap_offset_m", "mocap_drift_mps"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise UsageError(f"fault {name} = {v}: must be 3 finite numbers")


_FAULT_ALIASES = {
    "mocap-dropout": "mocap_dropout",
    "mocap-freeze": "mocap_freeze",
    "mocap-freeze-stamp": "mocap_freeze_stamp",
    "mocap-jump": "mocap_offset_m",
    "mocap-offset": "mocap_offset_m",
    "mocap-drift": "mocap_drift_mps",
    "mocap-nan": "mocap_nan",
    "mocap-garbage": "mocap_garbage",
    "link-loss": "link_down",
    "link-down": "link_down",
    "link-loss-to-vehicle": "link_down_in",
    "link-loss-to-ground": "link_down_out",
    "packet-loss": "packet_loss",
    "delay": "link_delay_s",
    "link-delay": "link_delay_s",
    "wind": "wind_force_n",
    "fan": "fan",
}
_BOOL_FAULTS = frozenset(
    {
        "mocap_dropout",
        "mocap_freeze",
        "mocap_freeze_stamp",
        "mocap_nan",
        "mocap_garbage",
        "link_down",
        "link_down_in",
        "link_down_out",
    }
)
FAULT_NAMES = tuple(sorted(_FAULT_ALIASES))
"""Names ``--fault`` accepts."""


def _float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise UsageError(f"fault {name} = {value!r}: must be a number")
    try:
        f = float(value)
    except ValueError:
        raise UsageError(f"fault {name} = {value!r}: must be a number") from None
    if not math.isfinite(f):
        raise UsageError(f"fault {name} = {value!r}: must be finite")
    return f


def _vec3(name: str, value: Any) -> Vec3:
    parts = value.split(",") if isinstance(value, str) else value
    if not isinstance(parts, list | tuple) or len(parts) != 3:
        raise UsageError(f"fault {name} = {value!r}: must be three numbers x,y,z")
    x, y, z = (_float(name, c) for c in parts)
    return (x, y, z)


def _fan(value: Any) -> FanConfig | None:
    if value is None or value is False:
        return None
    if value is True:
        return DEFAULT_FAN
    if isinstance(value, int | float | str) and not isinstance(value, bool):
        return replace(DEFAULT_FAN, force_n=_float("fan", value))
    if isinstance(value, Mapping):
        allowed = {f.name for f in fields(FanConfig)}
        unknown = set(value) - allowed
        if unknown:
            raise UsageError(
                f"fault fan: unknown keys {sorted(unknown)} (allowed {sorted(allowed)})"
            )
        kw: dict[str, Any] = {}
        for k, v in value.items():
            kw[k] = (
                _vec3(f"fan.{k}", v)
                if k in ("position_world_m", "direction_world")
                else (_float(f"fan.{k}", v))
            )
        return replace(DEFAULT_FAN, **kw)
    raise UsageError(f"fault fan = {value!r}: must be true/false, a force in N or a table")


def apply_fault_changes(faults: MockFaults, changes: Mapping[str, Any]) -> MockFaults:
    """``faults`` with ``changes`` applied; keys are field names or CLI names ("link-loss").

    Booleans take true/false (or 1/0); ``packet_loss``/``link_delay_s`` numbers;
    ``wind_force_n``, ``mocap_offset_m`` and ``mocap_drift_mps`` three numbers; ``fan`` true/false, a force in N, or FanConfig fields.
    """
    kw: dict[str, Any] = {}
    for raw_key, value in changes.items():
        key = _FAULT_ALIASES.get(raw_key, raw_key)
        if key in _BOOL_FAULTS:
            if value in (True, 1, "1", "true", "on"):
                kw[key] = True
            elif value in (False, 0, "0", "false", "off"):
                kw[key] = False
            else:
                raise UsageError(f"fault {raw_key} = {value!r}: must be true or false")
        elif key in ("packet_loss", "link_delay_s"):
            kw[key] = _float(raw_key, value)
        elif key in ("wind_force_n", "mocap_offset_m", "mocap_drift_mps"):
            kw[key] = _vec3(raw_key, value)
        elif key == "fan":
            kw[key] = _fan(value)
        else:
            allowed = ", ".join(f.name for f in fields(MockFaults))
            raise UsageError(f"fault {raw_key!r}: unknown (allowed: {allowed})")
    return replace(faults, **kw)


def parse_fault_spec(spec: str) -> tuple[dict[str, Any], float | None]:
    """One ``--fault`` argument -> (changes, duration_s or None).

    ``NAME`` switches a fault on (``fan`` = the default fan); ``NAME=VALUE`` sets a value
    (``packet-loss=0.2``, ``delay=0.05``, ``wind=0.2,0,0``, ``fan=0.8``); a trailing ``@S``
    limits it to S seconds from start (``mocap-dropout@2``, ``link-loss@1.5``).
    """
    duration: float | None = None
    body = spec.strip()
    if "@" in body:
        body, _, dur = body.rpartition("@")
        duration = _float(f"{body} duration", dur)
        if duration <= 0.0:
            raise UsageError(f"--fault {spec!r}: the duration after @ must be > 0")
    name, sep, value = body.partition("=")
    if name not in _FAULT_ALIASES and name not in {f.name for f in fields(MockFaults)}:
        raise UsageError(f"--fault {spec!r}: unknown fault (allowed: {', '.join(FAULT_NAMES)})")
    return {name: value if sep else True}, duration


class RuntimeDisturbance:
    """Wind and fan as the faults currently say (the vehicle reads it every attitude step)."""

    def __init__(self, mass_kg: float, seed: int) -> None:
        self._mass_kg = mass_kg
        self._seed = seed
        self._wind: Vec3 = (0.0, 0.0, 0.0)
        self._fan: Fan | None = None
        self._fan_config: FanConfig | None = None

    def configure(self, faults: MockFaults) -> None:
        self._wind = faults.wind_force_n
        if faults.fan != self._fan_config:
            self._fan_config = faults.fan
            self._fan = None if faults.fan is None else Fan(faults.fan, self._mass_kg, self._seed)

    def accel_world_mps2(self, t_s: float, p_world_m: Vec3, v_world_mps: Vec3) -> Vec3:
        m = self._mass_kg
        ax, ay, az = self._wind[0] / m, self._wind[1] / m, self._wind[2] / m
        if self._fan is not None:
            fx, fy, fz = self._fan.accel_world_mps2(t_s, p_world_m, v_world_mps)
            ax, ay, az = ax + fx, ay + fy, az + fz
        return (ax, ay, az)
