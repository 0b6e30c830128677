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

The vehicle never stops stepping: an exception from handling one message, from one physics step
or from sending one message is caught, counted by kind (``status()["errors"]``), logged the first
time of its kind, and the loop goes on (the message is lost, the next step runs).

Faults (:class:`MockFaults`, by config at start or at run time, optionally for a duration):
mocap dropout / freeze (fresh or repeated stamps) / offset and drift / NaN poses / garbage
payloads, MAVLink link down (both directions or one), packet loss and delay (both directions),
wind (a constant force) and a fan (``core.disturbance.Fan``).

Time: the vehicle's clock is ``time.monotonic() - t0`` (t0 at start), which is also PX4's boot
time in its messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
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
from groundstation.mock.control import ControlChannel
from groundstation.mock.control import control_request as control_request
from groundstation.mock.faults import FAULT_NAMES as FAULT_NAMES
from groundstation.mock.faults import MockFaults as MockFaults
from groundstation.mock.faults import RuntimeDisturbance
from groundstation.mock.faults import apply_fault_changes as apply_fault_changes
from groundstation.mock.faults import parse_fault_spec as parse_fault_spec
from groundstation.mock.foreign_dialect import ForeignMavlinkMessage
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

    @property
    def body(self) -> str:
        """The rigid body it publishes: ``mocap.body``, else the calibration's first body."""
        if self.mocap.body:
            return self.mocap.body
        return self.mocap_config.bodies[0] if self.mocap_config is not None else "quad"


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
        self._disturbance = RuntimeDisturbance(config.params.mass_kg, config.seed)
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
        self._body = config.body
        self._faults = MockFaults()
        self._fault_timers: list[asyncio.TimerHandle] = []
        self._t0 = 0.0
        self._tasks: list[asyncio.Task[None]] = []
        self._history: deque[tuple[float, Vec3, Quat]] = deque(maxlen=512)
        self._mocap_seq = 0
        self._frozen: tuple[Any, Any] | None = None
        self._frozen_sample: tuple[float, Any, Any, int] | None = None
        self._drift_t0 = 0.0
        self._drift_base_m: Vec3 = (0.0, 0.0, 0.0)
        self._mocap_published = 0
        self._physics_timing = _Timing(1.0 / config.loop_hz)
        self._mocap_timing = _Timing(1.0 / config.mocap.rate_hz)
        self._control: ControlChannel | None = None
        self._started = False
        self._errors: dict[str, int] = {}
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
    def body(self) -> str:
        """The rigid body whose poses it publishes."""
        return self._body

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
                self._control = ControlChannel(self)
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
        if faults.mocap_freeze_stamp and not self._faults.mocap_freeze_stamp:
            self._frozen_sample = None
        if faults.mocap_drift_mps != self._faults.mocap_drift_mps:
            now = self._clock()
            self._drift_base_m = self._drift_m(now)
            self._drift_t0 = now
        self._faults = faults
        self._link.set_impairment(
            LinkImpairment(
                down=faults.link_down,
                down_in=faults.link_down_in,
                down_out=faults.link_down_out,
                loss=faults.packet_loss,
                delay_s=faults.link_delay_s,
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

    @property
    def errors(self) -> dict[str, int]:
        """Exceptions caught in handling, stepping and sending, by "what:ExceptionType" (a
        copy); each was logged the first time of its kind."""
        return dict(self._errors)

    def _guarded(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # one bad message or step must not stop the vehicle
            kind = f"{what}:{type(exc).__name__}"
            n = self._errors.get(kind, 0)
            self._errors[kind] = n + 1
            if n == 0:
                _log.warning("mock: %s raised %r (counted by kind from now on)", what, exc)

    def _on_receive(self, rx: Received) -> None:
        self._guarded(f"handle {type(rx.message).__name__}", self._handle, rx)

    def _handle(self, rx: Received) -> None:
        t = rx.t_rx_s - self._t0
        if isinstance(rx.message, AttitudeTargetIn) and self._hooks.on_attitude_target:
            self._hooks.on_attitude_target(rx.t_rx_s, rx.message)
        for out in self._px4.handle(t, rx):
            self._guarded(f"send {type(out).__name__}", self._link.send, out)

    def _step(self, t: float) -> None:
        self._px4.step(t)
        s = self._vehicle.state
        self._history.append((t, s.p_world_m, s.q_world_body))
        for out in self._px4.telemetry(t):
            self._guarded(f"send {type(out).__name__}", self._link.send, out)
        self._send_foreign(t)

    async def _physics_task(self) -> None:
        period = 1.0 / self._config.loop_hz
        next_t = self._clock()
        while True:
            now = self._clock()
            self._physics_timing.tick(now)
            self._guarded("step", self._step, now - self._t0)
            next_t += period
            delay = next_t - self._clock()
            if delay < -period:
                # Fell behind by more than a period (a stall): skip ahead, do not burst.
                self._physics_timing.overruns += 1
                next_t = self._clock() + period
                delay = period
            await asyncio.sleep(max(0.0, delay))

    def _send_foreign(self, t: float) -> None:
        """PX4's messages outside the dialect (the codec cannot encode them); a link that is
        down or losing packets drops them too."""
        stats = self._link.stats()
        due = self._px4.foreign_messages(t, stats.messages_out, stats.messages_in)
        imp = self._link.impairment
        for msg in due:
            if imp.down or imp.down_out or (imp.loss > 0.0 and self._rng.random() < imp.loss):
                continue
            data = self._link.pack(ForeignMavlinkMessage(msg))  # signed as every other frame
            self._link.transmit(data, self._link.destinations())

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

    def _drift_m(self, now: float) -> Vec3:
        """The drift's bias at ``now``: what it grew to before the rate last changed, plus the
        current rate since then (a drift stopped keeps its bias: a slipped marker stays)."""
        b, r, dt = self._drift_base_m, self._faults.mocap_drift_mps, now - self._drift_t0
        return (b[0] + r[0] * dt, b[1] + r[1] * dt, b[2] + r[2] * dt)

    def _biased(self, p: Vec3, now: float) -> Vec3:
        """``p`` with the offset and drift faults added (world ENU, m)."""
        o, d = self._faults.mocap_offset_m, self._drift_m(now)
        return (p[0] + o[0] + d[0], p[1] + o[1] + d[1], p[2] + o[2] + d[2])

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
            if f.mocap_freeze_stamp and self._frozen_sample is not None:
                sink.publish(self._body, *self._frozen_sample)
                continue
            if f.mocap_freeze and self._frozen is not None:
                p_m, q_m = self._frozen
            else:
                p, q = self._noisy(*self._pose_at(now - self._t0 - cfg.mocap.latency_s))
                p = self._biased(p, now)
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
            if f.mocap_freeze_stamp:
                self._frozen_sample = (t_source, p_m, q_m, self._mocap_seq)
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
            "errors": dict(self._errors),
            "link": link,
            "peer": list(self._link.peer) if self._link.peer else None,
            "mocap_published": self._mocap_published,
            "physics_timing": self._physics_timing.summary(),
            "mocap_timing": self._mocap_timing.summary(),
            "events": [[et, text] for et, text in self._px4.events[-20:]],
        }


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
