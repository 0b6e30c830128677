"""The mock vehicle on the wall clock: PX4 look-alike on MAVLink UDP + the lab's mocap on zenoh.

One asyncio loop runs three tasks:

* **physics** at ``loop_hz`` (250 Hz default): ``MockPx4.step(t)`` (commander, failsafes, land
  detector, position control) integrates the :class:`SimulatedVehicle` to now, then the due
  telemetry goes out;
* **mocap** at ``rate_hz`` (120 Hz): the true pose ``latency_s`` ago, with noise, in the mocap
  frame (``MocapFrame.from_world``), stamped with its exposure time on UNIX time, through the
  zenoh adapter's :class:`MocapPublisher`;
* **control** (optional): a JSON-over-UDP channel on 127.0.0.1 for tests and the CLI to inject
  faults and read the state (:func:`control_request` is its client).

Inbound MAVLink is handled as it arrives (``Px4VehicleLink`` callback -> ``MockPx4.handle``), so a
setpoint takes effect at the next physics step (<= 4 ms).

Faults (:class:`MockFaults`, by config at start or at run time, optionally for a duration):
mocap dropout / freeze / NaN poses / garbage payloads, MAVLink link down, packet loss and delay
(both directions), wind (a constant force) and a fan (``core.disturbance.Fan``).

Time: the vehicle's clock is ``time.monotonic() - t0`` (t0 at start), which is also PX4's boot
time in its messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import socket
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Protocol

import numpy as np

from groundstation.config.mocap_config import MocapConfig
from groundstation.core.attitude.base import AttitudeController
from groundstation.core.attitude.cfo_mcc import CfoMccAttitude
from groundstation.core.attitude.px4_like import Px4LikeAttitude
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.disturbance import Fan, FanConfig
from groundstation.core.params import PAPER_VEHICLE, VehicleParams
from groundstation.core.rotations import Quat, Vec3, euler_to_quat, quat_mul
from groundstation.core.vehicle import RigidBodyState, SimulatedVehicle
from groundstation.edges.mavlink.px4_vehicle_side import (
    AttitudeTargetIn,
    LinkImpairment,
    Px4VehicleLink,
    Received,
    VehicleLinkConfig,
)
from groundstation.errors import UsageError
from groundstation.mock.px4 import MockPx4, MockPx4Config

_log = logging.getLogger(__name__)

ATTITUDE_LOOPS = ("px4", "cfo-mcc")


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MockMocapConfig:
    """The simulated motion-capture system."""

    enabled: bool = True
    """Publish poses (needs a :class:`MocapConfig` in :class:`MockConfig`)."""
    rate_hz: float = 120.0
    """Pose rate, Hz (the paper's lab: 120 Hz)."""
    position_noise_std_m: float = 0.0005
    """White position noise, 1-sigma per axis, m."""
    attitude_noise_std_rad: float = 0.002
    """White attitude noise, 1-sigma per axis (small-angle), rad."""
    latency_s: float = 0.005
    """Exposure -> publish, s (the pose is the true one this long ago, stamped with its
    exposure time)."""
    body: str | None = None
    """Rigid body to publish (default: the first body of the mocap calibration)."""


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
    mocap_nan: bool = False
    """Poses are published with NaN positions (bad input the ground station must reject)."""
    mocap_garbage: bool = False
    """Malformed payloads are published instead of poses."""
    link_down: bool = False
    """MAVLink: nothing in, nothing out."""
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
        if len(self.wind_force_n) != 3 or not all(math.isfinite(c) for c in self.wind_force_n):
            raise UsageError(f"fault wind_force_n = {self.wind_force_n}: must be 3 finite numbers")


@dataclass(frozen=True)
class MockConfig:
    """Everything ``groundstation mock`` runs with."""

    link: VehicleLinkConfig = field(default_factory=VehicleLinkConfig)
    """MAVLink UDP (PX4 SITL's 14580 -> 14540 by default)."""
    px4: MockPx4Config = field(default_factory=MockPx4Config)
    """PX4 behaviour."""
    params: VehicleParams = PAPER_VEHICLE
    """The airframe (calibration/vehicle.toml)."""
    controllers: ControllersConfig = field(default_factory=ControllersConfig)
    """Attitude-loop configurations (calibration/controllers.toml)."""
    attitude: str = "px4"
    """Vehicle attitude loop: "px4" or "cfo-mcc"."""
    physics_hz: float = 1200.0
    """RK4 rate of the vehicle, Hz."""
    loop_hz: float = 250.0
    """Rate of the physics/telemetry task on the wall clock, Hz."""
    mocap: MockMocapConfig = field(default_factory=MockMocapConfig)
    """Simulated mocap."""
    mocap_config: MocapConfig | None = None
    """Mocap calibration (frame, key, payload format, zenoh endpoints); None = no mocap."""
    initial_p_world_m: Vec3 = (0.0, 0.0, 0.0)
    """Where the vehicle sits at start, world ENU, m (z = 0: on the ground)."""
    initial_yaw_rad: float = 0.0
    """Its heading at start, rad (ENU: 0 = east)."""
    faults: MockFaults = field(default_factory=MockFaults)
    """Faults active from the start."""
    control_port: int | None = None
    """UDP port of the JSON control channel on 127.0.0.1 (None = no channel, 0 = any free)."""
    seed: int = 0
    """Seeds mocap noise, packet loss and the fan's gusts."""

    def __post_init__(self) -> None:
        if self.attitude not in ATTITUDE_LOOPS:
            raise UsageError(
                f"attitude {self.attitude!r}: unknown attitude loop "
                f"(allowed: {', '.join(ATTITUDE_LOOPS)})"
            )
        if not 20.0 <= self.loop_hz <= 2000.0:
            raise UsageError(f"loop_hz = {self.loop_hz}: must be in [20, 2000]")
        if not 1.0 <= self.mocap.rate_hz <= 1000.0:
            raise UsageError(f"mocap rate_hz = {self.mocap.rate_hz}: must be in [1, 1000]")


@dataclass(frozen=True)
class MockHooks:
    """Optional observers (the bench measures latency through them); called on the loop."""

    on_mocap_published: Callable[[int, float, float], None] | None = None
    """(seq, t_publish_monotonic_s, t_source_unix_s) after every pose sent."""
    on_attitude_target: Callable[[float, AttitudeTargetIn], None] | None = None
    """(t_arrival_monotonic_s, setpoint) for every SET_ATTITUDE_TARGET received."""


class MocapSink(Protocol):
    """What the mock needs of the zenoh adapter's ``MocapPublisher``."""

    def start(self) -> None:
        """Open the session and declare the publishers."""
        ...

    def close(self) -> None:
        """Undeclare and close."""
        ...

    def publish(
        self,
        body: str,
        t_source_s: float,
        p_mocap_m: Any,
        q_mocap_rb: Any,
        seq: int,
    ) -> None:
        """Send one pose."""
        ...

    def publish_raw(self, body: str, payload: bytes) -> None:
        """Send arbitrary bytes on a body's key."""
        ...


# --------------------------------------------------------------------------------------------
# Faults: parsing (CLI / control channel) and the run-time disturbance
# --------------------------------------------------------------------------------------------

_FAULT_ALIASES = {
    "mocap-dropout": "mocap_dropout",
    "mocap-freeze": "mocap_freeze",
    "mocap-nan": "mocap_nan",
    "mocap-garbage": "mocap_garbage",
    "link-loss": "link_down",
    "link-down": "link_down",
    "packet-loss": "packet_loss",
    "delay": "link_delay_s",
    "link-delay": "link_delay_s",
    "wind": "wind_force_n",
    "fan": "fan",
}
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
    ``wind_force_n`` three numbers; ``fan`` true/false, a force in N, or FanConfig fields.
    """
    kw: dict[str, Any] = {}
    for raw_key, value in changes.items():
        key = _FAULT_ALIASES.get(raw_key, raw_key)
        if key in ("mocap_dropout", "mocap_freeze", "mocap_nan", "mocap_garbage", "link_down"):
            if value in (True, 1, "1", "true", "on"):
                kw[key] = True
            elif value in (False, 0, "0", "false", "off"):
                kw[key] = False
            else:
                raise UsageError(f"fault {raw_key} = {value!r}: must be true or false")
        elif key in ("packet_loss", "link_delay_s"):
            kw[key] = _float(raw_key, value)
        elif key == "wind_force_n":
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


class _RuntimeDisturbance:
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


# --------------------------------------------------------------------------------------------
# The service
# --------------------------------------------------------------------------------------------


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


@dataclass
class _Timing:
    """Wall-clock periods of a periodic task (for jitter figures)."""

    nominal_s: float
    periods_s: deque[float] = field(default_factory=lambda: deque(maxlen=5000))
    last_t: float | None = None
    overruns: int = 0

    def tick(self, t: float) -> None:
        if self.last_t is not None:
            self.periods_s.append(t - self.last_t)
        self.last_t = t

    def summary(self) -> dict[str, float]:
        dev = [abs(p - self.nominal_s) * 1e3 for p in self.periods_s]
        return {
            "nominal_ms": self.nominal_s * 1e3,
            "samples": float(len(dev)),
            "jitter_p50_ms": _percentile(dev, 50),
            "jitter_p99_ms": _percentile(dev, 99),
            "jitter_max_ms": max(dev) if dev else math.nan,
            "overruns": float(self.overruns),
        }


def make_attitude(config: MockConfig) -> AttitudeController:
    """The vehicle's attitude loop by name."""
    if config.attitude == "cfo-mcc":
        return CfoMccAttitude(config.controllers.cfo_mcc, config.params)
    return Px4LikeAttitude(config.controllers.px4_attitude, config.params)


class MockVehicleService:
    """The running mock: ``await start()``, ``await stop()``; faults at run time with
    :meth:`set_faults` / :meth:`apply_faults` or over the control channel."""

    def __init__(
        self,
        config: MockConfig,
        *,
        mocap_sink: MocapSink | None = None,
        hooks: MockHooks | None = None,
        clock: Callable[[], float] = time.monotonic,
        unix_clock: Callable[[], float] = time.time,
    ) -> None:
        self._config = config
        self._hooks = hooks or MockHooks()
        self._clock = clock
        self._unix = unix_clock
        self._rng = np.random.default_rng(config.seed + 424_242)
        self._disturbance = _RuntimeDisturbance(config.params.mass_kg, config.seed)
        q0 = euler_to_quat(0.0, 0.0, config.initial_yaw_rad)
        initial = RigidBodyState(
            t_s=0.0,
            p_world_m=config.initial_p_world_m,
            v_world_mps=(0.0, 0.0, 0.0),
            q_world_body=(float(q0[0]), float(q0[1]), float(q0[2]), float(q0[3])),
            w_body_radps=(0.0, 0.0, 0.0),
            thrust_n=0.0,
        )
        self._vehicle = SimulatedVehicle(
            config.params,
            make_attitude(config),
            physics_hz=config.physics_hz,
            disturbance=self._disturbance,
            initial=initial,
        )
        self._px4 = MockPx4(config.px4, self._vehicle)
        self._link = Px4VehicleLink(config.link, self._on_receive, clock=clock, seed=config.seed)
        self._mocap_sink = mocap_sink
        if self._mocap_sink is None and config.mocap.enabled and config.mocap_config is not None:
            from groundstation.edges.mocap_zenoh import MocapPublisher

            self._mocap_sink = MocapPublisher(config.mocap_config)
        self._body = config.mocap.body or (
            config.mocap_config.bodies[0] if config.mocap_config is not None else "quad"
        )
        self._faults = MockFaults()
        self._fault_timers: list[asyncio.TimerHandle] = []
        self._t0 = 0.0
        self._tasks: list[asyncio.Task[None]] = []
        self._history: deque[tuple[float, Vec3, Quat]] = deque(maxlen=512)
        self._mocap_seq = 0
        self._frozen: tuple[Any, Any] | None = None
        self._mocap_published = 0
        self._physics_timing = _Timing(1.0 / config.loop_hz)
        self._mocap_timing = _Timing(1.0 / config.mocap.rate_hz)
        self._control: _ControlChannel | None = None
        self._started = False
        self.set_faults(config.faults)

    # -- life ---------------------------------------------------------------------------------

    @property
    def px4(self) -> MockPx4:
        """The PX4 state machine (read it; change it only through messages or faults)."""
        return self._px4

    @property
    def link(self) -> Px4VehicleLink:
        """The MAVLink endpoint."""
        return self._link

    @property
    def faults(self) -> MockFaults:
        """Faults in force."""
        return self._faults

    @property
    def control_port(self) -> int | None:
        """Bound port of the control channel, or None."""
        return None if self._control is None else self._control.port

    def now(self) -> float:
        """The vehicle's clock, s."""
        return self._clock() - self._t0

    async def start(self) -> None:
        """Bind the MAVLink port, open the mocap publisher and the control channel, start the
        tasks. Raises OSError if a port is taken (ZenohSessionError for the mocap session)."""
        loop = asyncio.get_running_loop()
        self._t0 = self._clock()
        await self._link.open()
        try:
            if self._mocap_sink is not None:
                await loop.run_in_executor(None, self._mocap_sink.start)
            if self._config.control_port is not None:
                self._control = _ControlChannel(self)
                await self._control.open(self._config.control_port)
        except BaseException:
            self._link.close()
            raise
        self._started = True
        self._tasks = [loop.create_task(self._physics_task(), name="mock-physics")]
        if self._mocap_sink is not None:
            self._tasks.append(loop.create_task(self._mocap_task(), name="mock-mocap"))
        _log.info(
            "mock vehicle up: MAVLink %s -> %s, mocap %s",
            self._link.local_address,
            self._link.destinations(),
            "on" if self._mocap_sink is not None else "off",
        )

    async def stop(self) -> None:
        """Cancel the tasks (awaited) and close every socket and session."""
        for h in self._fault_timers:
            h.cancel()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        if self._control is not None:
            self._control.close()
            self._control = None
        self._link.close()
        if self._mocap_sink is not None and self._started:
            self._mocap_sink.close()
        self._started = False

    # -- faults -------------------------------------------------------------------------------

    def set_faults(self, faults: MockFaults) -> None:
        """Put ``faults`` in force now."""
        if faults.mocap_freeze and not self._faults.mocap_freeze:
            self._frozen = None
        self._faults = faults
        self._link.set_impairment(
            LinkImpairment(
                down=faults.link_down, loss=faults.packet_loss, delay_s=faults.link_delay_s
            )
        )
        self._disturbance.configure(faults)

    def apply_faults(
        self, changes: Mapping[str, Any], duration_s: float | None = None
    ) -> MockFaults:
        """Apply ``changes`` (see :func:`apply_fault_changes`); with ``duration_s`` the changed
        fields return to their previous values after that long."""
        before = self._faults
        after = apply_fault_changes(before, changes)
        self.set_faults(after)
        if duration_s is not None:
            changed = [
                f.name
                for f in fields(MockFaults)
                if getattr(before, f.name) != getattr(after, f.name)
            ]
            restore = {name: getattr(before, name) for name in changed}

            def revert() -> None:
                self.set_faults(replace(self._faults, **restore))
                _log.info("fault %s over", ", ".join(changed))

            loop = asyncio.get_running_loop()
            self._fault_timers.append(loop.call_later(duration_s, revert))
        return after

    # -- tasks --------------------------------------------------------------------------------

    def _on_receive(self, rx: Received) -> None:
        t = rx.t_rx_s - self._t0
        if isinstance(rx.message, AttitudeTargetIn) and self._hooks.on_attitude_target:
            self._hooks.on_attitude_target(rx.t_rx_s, rx.message)
        for out in self._px4.handle(t, rx):
            self._link.send(out)

    async def _physics_task(self) -> None:
        period = 1.0 / self._config.loop_hz
        next_t = self._clock()
        while True:
            now = self._clock()
            self._physics_timing.tick(now)
            t = now - self._t0
            self._px4.step(t)
            s = self._vehicle.state
            self._history.append((t, s.p_world_m, s.q_world_body))
            for out in self._px4.telemetry(t):
                self._link.send(out)
            next_t += period
            delay = next_t - self._clock()
            if delay < -period:
                # Fell behind by more than a period (a stall): skip ahead, do not burst.
                self._physics_timing.overruns += 1
                next_t = self._clock() + period
                delay = period
            await asyncio.sleep(max(0.0, delay))

    def _pose_at(self, t: float) -> tuple[Vec3, Quat]:
        """The newest recorded true pose at or before ``t`` (the oldest one if none is)."""
        chosen = self._history[0]
        for entry in reversed(self._history):
            if entry[0] <= t:
                chosen = entry
                break
        return chosen[1], chosen[2]

    def _noisy(self, p: Vec3, q: Quat) -> tuple[Vec3, Quat]:
        m = self._config.mocap
        n = self._rng.standard_normal(6)
        sp, sa = m.position_noise_std_m, 0.5 * m.attitude_noise_std_rad
        pn = (p[0] + sp * float(n[0]), p[1] + sp * float(n[1]), p[2] + sp * float(n[2]))
        qn = quat_mul(q, (1.0, sa * float(n[3]), sa * float(n[4]), sa * float(n[5])))
        norm = math.sqrt(sum(c * c for c in qn))
        return pn, (qn[0] / norm, qn[1] / norm, qn[2] / norm, qn[3] / norm)

    async def _mocap_task(self) -> None:
        sink = self._mocap_sink
        assert sink is not None
        cfg = self._config
        frame = cfg.mocap_config.frame if cfg.mocap_config is not None else None
        period = 1.0 / cfg.mocap.rate_hz
        next_t = self._clock()
        while True:
            delay = next_t - self._clock()
            if delay > 0.0:
                await asyncio.sleep(delay)
            now = self._clock()
            next_t += period
            if next_t < now - period:
                self._mocap_timing.overruns += 1
                next_t = now + period
            self._mocap_timing.tick(now)
            f = self._faults
            if f.mocap_dropout or not self._history:
                continue
            if f.mocap_garbage:
                sink.publish_raw(self._body, b"\x00not a pose\xff")
                continue
            if f.mocap_freeze and self._frozen is not None:
                p_m, q_m = self._frozen
            else:
                p, q = self._noisy(*self._pose_at(now - self._t0 - cfg.mocap.latency_s))
                if frame is not None:
                    p_m, q_m = frame.from_world(p, q)
                else:
                    p_m, q_m = np.array(p), np.array(q)
                if f.mocap_freeze:
                    self._frozen = (p_m, q_m)
            if f.mocap_nan:
                p_m = np.array([math.nan, math.nan, math.nan])
            t_source = self._unix() - cfg.mocap.latency_s
            sink.publish(self._body, t_source, p_m, q_m, self._mocap_seq)
            if self._hooks.on_mocap_published is not None:
                self._hooks.on_mocap_published(self._mocap_seq, self._clock(), t_source)
            self._mocap_seq += 1
            self._mocap_published += 1

    # -- status -------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """A JSON-able snapshot: PX4 state, true state, faults, counters, timing."""
        t = self.now()
        s = self._vehicle.state
        faults = asdict(self._faults)
        link = asdict(self._link.stats())
        return {
            "t_s": t,
            "armed": self._px4.armed,
            "mode": self._px4.mode.name,
            "landed": self._px4.landed,
            "failsafe": self._px4.failsafe,
            "ev_fused": self._px4.ev_fused(t),
            "origin_set": self._px4.origin is not None,
            "p_world_m": list(s.p_world_m),
            "v_world_mps": list(s.v_world_mps),
            "q_world_body": list(s.q_world_body),
            "on_ground": self._vehicle.on_ground,
            "faults": faults,
            "counters": dict(self._px4.counters),
            "link": link,
            "peer": list(self._link.peer) if self._link.peer else None,
            "mocap_published": self._mocap_published,
            "physics_timing": self._physics_timing.summary(),
            "mocap_timing": self._mocap_timing.summary(),
            "events": [[et, text] for et, text in self._px4.events[-20:]],
        }


# --------------------------------------------------------------------------------------------
# Control channel: JSON over UDP on 127.0.0.1
# --------------------------------------------------------------------------------------------


class _ControlChannel(asyncio.DatagramProtocol):
    """Requests (one JSON object per datagram), answered to the sender:

    * ``{"cmd": "status"}`` -> ``{"ok": true, "status": {...}}``
    * ``{"cmd": "faults", "set": {"link-loss": true, ...}, "for_s": 2.0}`` -> the faults now
    * ``{"cmd": "battery", "remaining": 0.15}`` (null returns to the model)
    * ``{"cmd": "param", "name": "COM_OF_LOSS_T", "value": 0.5}`` (as from the PX4 shell)

    Errors answer ``{"ok": false, "error": "..."}``; the channel never raises into the loop.
    """

    def __init__(self, service: MockVehicleService) -> None:
        self._service = service
        self._transport: asyncio.DatagramTransport | None = None
        self.port: int | None = None

    async def open(self, port: int) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", port))
        assert self._transport is not None
        self.port = int(self._transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        try:
            request = json.loads(data.decode("utf-8"))
            if not isinstance(request, dict):
                raise UsageError("request must be a JSON object")
            reply = self._answer(request)
        except (UsageError, ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": str(exc)}
        if self._transport is not None:
            self._transport.sendto(json.dumps(reply, default=str).encode("utf-8"), addr)

    def _answer(self, request: dict[str, Any]) -> dict[str, Any]:
        service = self._service
        cmd = request.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": service.status()}
        if cmd == "faults":
            changes = request.get("set", {})
            if not isinstance(changes, dict):
                raise UsageError("faults: 'set' must be an object")
            duration = request.get("for_s")
            after = service.apply_faults(changes, None if duration is None else float(duration))
            return {"ok": True, "faults": asdict(after)}
        if cmd == "battery":
            remaining = request.get("remaining")
            service.px4.set_battery_remaining(None if remaining is None else float(remaining))
            return {"ok": True}
        if cmd == "param":
            service.px4.set_param(str(request["name"]), request["value"])
            return {"ok": True, "value": service.px4.param(str(request["name"]))}
        raise UsageError(f"unknown cmd {cmd!r} (allowed: status, faults, battery, param)")


def control_request(
    port: int, request: Mapping[str, Any], *, host: str = "127.0.0.1", timeout_s: float = 2.0
) -> dict[str, Any]:
    """Send one request to a running mock's control channel and return its JSON answer
    (blocking; raises TimeoutError if no answer comes)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.sendto(json.dumps(dict(request)).encode("utf-8"), (host, port))
        data, _ = sock.recvfrom(65536)
    reply: dict[str, Any] = json.loads(data.decode("utf-8"))
    return reply


async def run_mock(
    config: MockConfig,
    *,
    stop: asyncio.Event | None = None,
    duration_s: float | None = None,
    timed_faults: tuple[tuple[Mapping[str, Any], float], ...] = (),
    on_started: Callable[[MockVehicleService], None] | None = None,
) -> MockVehicleService:
    """Run the mock until ``stop`` is set or ``duration_s`` passes (forever if neither);
    ``timed_faults`` are (changes, duration_s) applied at start. Returns the stopped service."""
    service = MockVehicleService(config)
    await service.start()
    try:
        for changes, dur in timed_faults:
            service.apply_faults(changes, dur)
        if on_started is not None:
            on_started(service)
        waiter = stop if stop is not None else asyncio.Event()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(waiter.wait(), timeout=duration_s)
    finally:
        await service.stop()
    return service
