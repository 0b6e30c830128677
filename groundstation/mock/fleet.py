"""N mock vehicles in one asyncio loop, on PX4 SITL's instance ports, their poses on one zenoh session.

Vehicle instance ``i`` (0-based, the order of the names) is configured from one base
:class:`MockConfig` by :func:`instance_config`, as PX4 SITL numbers its instances:

* MAVLink: binds ``base bind port + i`` (14580 + i), sends to ``base target port + i`` (14540 + i,
  the ground station's offboard-API port of instance i) on the same target host;
* MAVLink system id ``i + 1`` (PX4 SITL's MAV_SYS_ID = instance + 1), in the link and in PX4's
  parameter table;
* JSON control channel on ``base control port + i`` (14590 + i), which reaches only vehicle i
  (a fault set there drops only that vehicle's mocap);
* rigid body = the vehicle's name (``quad{i+1}`` unless names are given), on
  ``MocapConfig.key_for(name)``;
* its own seed (``base seed + i * SEED_STRIDE``: mocap noise, packet loss, gusts and the
  estimator's IMU noise differ between vehicles; instance 0 keeps the base seed), its own faults
  and its own physics.

Port value 0 (any free port) stays 0 for every instance. The instance ranges must fit in
1..65535 and must not overlap each other (:func:`check_ports`): with the default ports that is
at most 10 vehicles (14580..14589 and 14590..14599).

One :class:`MocapPublisher` (one zenoh session, one publisher per body) is shared by every
vehicle: :class:`MockFleet` opens it before the vehicles start and closes it after they stop.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from groundstation.core.rotations import Vec3
from groundstation.errors import UsageError
from groundstation.mock.service import MocapSink, MockConfig, MockHooks, MockVehicleService

SEED_STRIDE = 7919
"""Vehicle i's seeds are the base seeds + i * this (a prime: no two instances share a stream)."""

DEFAULT_SPACING_M: Vec3 = (1.0, 0.0, 0.0)
"""Vehicle i starts at start + i * spacing (world ENU, m) unless positions are given."""


def default_names(count: int) -> tuple[str, ...]:
    """``quad1`` .. ``quad<count>``: the default rigid-body (and vehicle) names."""
    return tuple(f"quad{i + 1}" for i in range(count))


def spaced_starts(start_m: Vec3, spacing_m: Vec3, count: int) -> tuple[Vec3, ...]:
    """Vehicle i at ``start_m + i * spacing_m`` (world ENU, m)."""
    return tuple(
        (
            start_m[0] + i * spacing_m[0],
            start_m[1] + i * spacing_m[1],
            start_m[2] + i * spacing_m[2],
        )
        for i in range(count)
    )


def _instance_port(base: int, index: int) -> int:
    return 0 if base == 0 else base + index


def _is_loopback(host: str) -> bool:
    return host == "localhost" or host.startswith("127.")


def check_ports(base: MockConfig, count: int) -> None:
    """Raise UsageError (one line, naming the limit) if ``count`` instances of ``base`` do not
    fit: a range past 65535, or two of the local ranges overlapping (MAVLink bind ports, control
    ports, and the target ports when the target host is this host's loopback)."""
    if count < 1:
        raise UsageError(f"{count} vehicles: must be at least 1")
    ranges: list[tuple[str, int]] = [("MAVLink", base.link.bind_port)]
    if base.control_port is not None:
        ranges.append(("control", base.control_port))
    if _is_loopback(base.link.target_host):
        ranges.append(("target", base.link.target_port))
    for name, first in ranges:
        if first != 0 and first + count - 1 > 65535:
            raise UsageError(
                f"{count} vehicles: {name} ports {first}..{first + count - 1} pass 65535 "
                f"(at most {65536 - first} vehicles from port {first})"
            )
    fixed = [(name, first) for name, first in ranges if first != 0]
    for a, (name_a, first_a) in enumerate(fixed):
        for name_b, first_b in fixed[a + 1 :]:
            gap = abs(first_a - first_b)
            if gap < count:
                raise UsageError(
                    f"{count} vehicles: {name_a} ports {first_a}..{first_a + count - 1} overlap "
                    f"{name_b} ports {first_b}..{first_b + count - 1} (at most {gap} vehicles "
                    "with these base ports; give --ports / --control-port further apart)"
                )


def instance_config(base: MockConfig, index: int, name: str, start_m: Vec3) -> MockConfig:
    """Vehicle ``index``'s configuration: ``base`` on that instance's ports, system id, seeds,
    rigid body ``name`` and start position (faults as in ``base``)."""
    system_id = index + 1
    offset = index * SEED_STRIDE
    return replace(
        base,
        link=replace(
            base.link,
            bind_port=_instance_port(base.link.bind_port, index),
            target_port=base.link.target_port + index,
            system_id=system_id,
        ),
        px4=replace(base.px4, system_id=system_id, seed=base.px4.seed + offset),
        mocap=replace(base.mocap, body=name),
        initial_p_world_m=start_m,
        control_port=None
        if base.control_port is None
        else _instance_port(base.control_port, index),
        seed=base.seed + offset,
    )


def fleet_configs(
    base: MockConfig, names: Sequence[str], starts_m: Sequence[Vec3]
) -> tuple[MockConfig, ...]:
    """One configuration per vehicle (``names[i]`` starts at ``starts_m[i]``); ports checked."""
    if len(names) != len(starts_m):
        raise UsageError(f"{len(names)} vehicle names but {len(starts_m)} start positions")
    if len(set(names)) != len(names):
        raise UsageError(f"vehicle names {', '.join(names)}: must be unique")
    for name, p in zip(names, starts_m, strict=True):
        if p[2] < 0.0:
            raise UsageError(f"{name} would start at z = {p[2]:g} m: below the ground (z = 0)")
    check_ports(base, len(names))
    return tuple(
        instance_config(base, i, n, p) for i, (n, p) in enumerate(zip(names, starts_m, strict=True))
    )


def _bound_port(vehicle: MockVehicleService) -> int | None:
    try:
        return vehicle.link.local_address[1]
    except ConnectionError:  # not started, or stopped
        return None


class _SharedSink:
    """A vehicle's view of the fleet's publisher: publishes through it; opening and closing it
    is the fleet's (once for all vehicles), so a vehicle's start and stop leave it alone."""

    def __init__(self, fleet: MockFleet) -> None:
        self._fleet = fleet

    def start(self) -> None:
        """The fleet opened the session already."""

    def close(self) -> None:
        """The fleet closes the session after the last vehicle stopped."""

    def publish(
        self, body: str, t_source_s: float, p_mocap_m: Any, q_mocap_rb: Any, seq: int
    ) -> None:
        self._fleet.sink().publish(body, t_source_s, p_mocap_m, q_mocap_rb, seq)

    def publish_raw(self, body: str, payload: bytes) -> None:
        self._fleet.sink().publish_raw(body, payload)


class MockFleet:
    """N :class:`MockVehicleService` in one loop: ``await start()``, ``await stop()``.

    ``configs`` come from :func:`fleet_configs` (or are given one per vehicle); every vehicle
    that publishes mocap must share the same mocap calibration (one session). ``mocap_sink``
    replaces the zenoh publisher (tests); ``hooks[i]`` observes vehicle i.
    """

    def __init__(
        self,
        configs: Sequence[MockConfig],
        *,
        mocap_sink: MocapSink | None = None,
        hooks: Sequence[MockHooks | None] | None = None,
        publisher_factory: Callable[[Any], MocapSink] | None = None,
    ) -> None:
        if not configs:
            raise UsageError("a mock fleet needs at least one vehicle")
        hooks = tuple(hooks) if hooks is not None else (None,) * len(configs)
        if len(hooks) != len(configs):
            raise ValueError(f"{len(hooks)} hooks for {len(configs)} vehicles")
        publishing = [
            c.mocap_config for c in configs if c.mocap.enabled and c.mocap_config is not None
        ]
        if any(m != publishing[0] for m in publishing):
            raise ValueError("every vehicle of a fleet publishes through one mocap calibration")
        self._sink = mocap_sink
        shared = _SharedSink(self)
        self._vehicles = tuple(
            MockVehicleService(
                c,
                mocap_sink=shared if c.mocap.enabled and c.mocap_config is not None else None,
                hooks=h,
            )
            for c, h in zip(configs, hooks, strict=True)
        )
        self._names = tuple(v.body for v in self._vehicles)
        if len(set(self._names)) != len(self._names):
            raise UsageError(f"rigid bodies {', '.join(self._names)}: must be unique")
        if self._sink is None and publishing:
            mocap_config = replace(publishing[0], bodies=self._names)
            if publisher_factory is None:
                from groundstation.edges.mocap_zenoh import MocapPublisher

                self._sink = MocapPublisher(mocap_config)
            else:
                self._sink = publisher_factory(mocap_config)
        self._publishing = bool(publishing)
        self._sink_open = False

    @property
    def vehicles(self) -> tuple[MockVehicleService, ...]:
        """The vehicles, instance order."""
        return self._vehicles

    @property
    def names(self) -> tuple[str, ...]:
        """Their rigid-body names, instance order."""
        return self._names

    def vehicle(self, name: str) -> MockVehicleService:
        """The vehicle publishing rigid body ``name`` (UsageError naming the known ones)."""
        if name not in self._names:
            raise UsageError(f"vehicle {name!r}: unknown (allowed: {', '.join(self._names)})")
        return self._vehicles[self._names.index(name)]

    def sink(self) -> MocapSink:
        """The shared publisher (open while the fleet runs)."""
        if self._sink is None:
            raise RuntimeError("this fleet publishes no mocap")
        return self._sink

    async def start(self) -> None:
        """Open the zenoh session, then start every vehicle; if one fails (OSError for a port
        taken, ZenohSessionError for the session), the started ones are stopped, the session
        closed, and the error raised."""
        loop = asyncio.get_running_loop()
        if self._sink is not None and self._publishing:
            await loop.run_in_executor(None, self._sink.start)
            self._sink_open = True
        started: list[MockVehicleService] = []
        try:
            for v in self._vehicles:
                await v.start()
                started.append(v)
        except BaseException:
            for v in started:
                with contextlib.suppress(Exception):
                    await v.stop()
            self._close_sink()
            raise

    async def stop(self) -> None:
        """Stop every vehicle (tasks awaited, sockets closed), then close the session."""
        try:
            for v in self._vehicles:
                await v.stop()
        finally:
            self._close_sink()

    def _close_sink(self) -> None:
        if self._sink is not None and self._sink_open:
            self._sink_open = False
            self._sink.close()

    def status(self) -> dict[str, dict[str, Any]]:
        """Each vehicle's :meth:`MockVehicleService.status` by name, with its system id and
        ports added (``system_id``, ``mavlink_port``, ``control_port``)."""
        out: dict[str, dict[str, Any]] = {}
        for name, v in zip(self._names, self._vehicles, strict=True):
            s = v.status()
            s["system_id"] = v.px4.config.system_id
            s["mavlink_port"] = _bound_port(v)
            s["control_port"] = v.control_port
            out[name] = s
        return out
