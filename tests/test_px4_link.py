"""The PX4 link over real UDP sockets on 127.0.0.1 against a tiny fake vehicle written here.

The fake vehicle encodes and decodes with pymavlink's generated dialect (an independent use of the
codec, not the link's code) and reacts the way PX4 does where a test needs it: COMMAND_ACK with
target_system/component set to the sender, PARAM_VALUE with integers byte-packed in the float,
TIMESYNC answers. Expected NED/FRD values are derived from the axis definitions in each test.
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import replace
from typing import Any, cast

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink2

from groundstation.config.fields import parse_table
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.rotations import euler_to_quat, quat_rotate, quat_to_euler
from groundstation.core.signals import AttitudeSetpoint, PoseSample
from groundstation.edges.mavlink.commands import (
    CommandTimeoutError,
    MavResult,
    NotConnectedError,
    ParamTimeoutError,
)
from groundstation.edges.mavlink.link_config import (
    DEFAULT_COMPONENT_ID,
    LinkEndpoint,
    Px4LinkConfig,
    VisionConfig,
    parse_link_url,
)
from groundstation.edges.mavlink.px4_link import Px4Link, yaw_enu_to_ned
from groundstation.edges.mavlink.px4_modes import AUTO_LAND, OFFBOARD
from groundstation.edges.mavlink.wire import (
    GlobalOrigin,
    LandedState,
    ParamType,
    pack_param_value,
    param_from_bytes,
)
from groundstation.errors import ConfigError, UsageError

ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARM_CMD = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


class FakeClock:
    """A settable clock for the link (monotonic seconds)."""

    def __init__(self, t_s: float = 100.0):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


class FakeVehicle(asyncio.DatagramProtocol):
    """A few lines of PX4 behaviour on a real UDP socket."""

    def __init__(self, sysid: int = 1, compid: int = 1):
        self.mav = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.target: tuple[str, int] | None = None
        self.received: list[Any] = []
        self.arrivals_s: list[float] = []
        self.command_policy: Callable[[Any], int | None] = lambda m: mavlink2.MAV_RESULT_ACCEPTED
        self.params: dict[str, tuple[int | float, int]] = {}
        self.clock_offset_s = 0.0

    # pymavlink writes encoded frames here
    def write(self, buf: bytes) -> None:
        assert self.transport is not None and self.target is not None
        self.transport.sendto(buf, self.target)

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None and self.target is not None
        self.transport.sendto(data, self.target)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.target is None:
            self.target = addr  # like PX4: answer whoever talked first
        for m in self.parser.parse_buffer(data) or []:
            self.received.append(m)
            self.arrivals_s.append(time.monotonic())
            self._react(m)

    def _react(self, m: Any) -> None:
        kind = m.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            result = self.command_policy(m)
            if result is not None:
                self.ack(m.command, result, target=(m.get_srcSystem(), m.get_srcComponent()))
        elif kind == "PARAM_REQUEST_READ":
            name = m.param_id.decode() if isinstance(m.param_id, bytes) else m.param_id
            if name in self.params:
                value, ptype = self.params[name]
                self.mav.send(
                    self.mav.param_value_encode(
                        name.encode(), pack_param_value(value, ptype), ptype, 1000, 7
                    )
                )
        elif kind == "TIMESYNC" and m.tc1 == 0:
            now_ns = round((time.monotonic() + self.clock_offset_s) * 1e9)
            self.mav.send(self.mav.timesync_encode(now_ns, m.ts1))

    def ack(self, command: int, result: int, *, target: tuple[int, int]) -> None:
        self.mav.send(self.mav.command_ack_encode(command, result, 0, 0, *target))

    def heartbeat(
        self,
        custom_mode: int = 0,
        base_mode: int = CUSTOM,
        autopilot: int = mavlink2.MAV_AUTOPILOT_PX4,
        vtype: int = mavlink2.MAV_TYPE_QUADROTOR,
    ) -> None:
        self.mav.send(
            self.mav.heartbeat_encode(
                vtype, autopilot, base_mode, custom_mode, mavlink2.MAV_STATE_STANDBY
            )
        )

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]

    async def wait_for(
        self,
        name: str,
        count: int = 1,
        timeout_s: float = 2.0,
        pred: Callable[[Any], bool] = lambda m: True,
    ) -> list[Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            found = [m for m in self.of_type(name) if pred(m)]
            if len(found) >= count:
                return found
            if time.monotonic() > deadline:
                raise AssertionError(f"fake vehicle: {len(found)} of {count} {name} received")
            await asyncio.sleep(0.005)


async def open_fake(target: tuple[str, int] | None, sysid: int = 1, compid: int = 1) -> FakeVehicle:
    fake = FakeVehicle(sysid, compid)
    loop = asyncio.get_running_loop()
    await loop.create_datagram_endpoint(lambda: fake, local_addr=("127.0.0.1", 0))
    fake.target = target
    return fake


def fake_address(fake: FakeVehicle) -> tuple[str, int]:
    assert fake.transport is not None
    host, port = fake.transport.get_extra_info("sockname")[:2]
    return (host, port)


async def until(cond: Callable[[], bool], timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.002)


def fast_config(**kw: Any) -> Px4LinkConfig:
    base = Px4LinkConfig(
        url="udpin://127.0.0.1:0",
        ack_timeout_s=0.05,
        command_retries=2,
        param_timeout_s=0.05,
        param_retries=1,
        timesync_rate_hz=0.0,
    )
    return replace(base, **kw)


@asynccontextmanager
async def connected(
    config: Px4LinkConfig | None = None, clock: Callable[[], float] = time.monotonic, **kw: Any
) -> AsyncIterator[tuple[Px4Link, FakeVehicle]]:
    link = Px4Link(config or fast_config(), clock=clock, **kw)
    await link.start()
    fake = await open_fake(link.local_address)
    try:
        fake.heartbeat()
        await link.wait_for_vehicle(2.0)
        yield link, fake
    finally:
        await link.close()
        assert fake.transport is not None
        fake.transport.close()


def run(coro: Awaitable[None]) -> None:
    asyncio.run(asyncio.wait_for(coro, 20.0))


def quat_yaw(yaw_rad: float) -> np.ndarray:
    return np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


# --------------------------------------------------------------------------- URL and config


def test_url_forms() -> None:
    assert parse_link_url("udpin://0.0.0.0:14540") == LinkEndpoint("udpin", "0.0.0.0", 14540)
    assert parse_link_url("udpin://:14540") == LinkEndpoint("udpin", "0.0.0.0", 14540)
    assert parse_link_url("udp://:14540") == LinkEndpoint("udpin", "0.0.0.0", 14540)
    assert parse_link_url("udpout://127.0.0.1:14580") == LinkEndpoint("udpout", "127.0.0.1", 14580)
    assert Px4LinkConfig().url == "udpin://0.0.0.0:14540"
    assert DEFAULT_COMPONENT_ID == mavlink2.MAV_COMP_ID_MISSIONPLANNER


@pytest.mark.parametrize(
    "url", ["tcp://127.0.0.1:5760", "udpin://host", "udpout://:14580", "udpin://h:1/x", "serial:"]
)
def test_bad_urls_raise_usage_error(url: str) -> None:
    with pytest.raises(UsageError, match="vehicle link URL"):
        parse_link_url(url)


def test_vision_rate_above_50_hz_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="rate_hz"):
        VisionConfig(rate_hz=120.0)


def test_config_from_table_reads_fields_and_names_bad_ones() -> None:
    t = parse_table(
        'url = "udpout://127.0.0.1:14580"\nsystem_id = 200\n'
        '[vision]\nrate_hz = 30\nposition_std_m = 0.002\npose_frame = "ned"\n',
        "lab.toml",
    )
    cfg = Px4LinkConfig.from_table(t)
    assert cfg.url == "udpout://127.0.0.1:14580"
    assert cfg.system_id == 200
    assert cfg.vision.rate_hz == 30.0
    assert cfg.vision.position_std_m == 0.002
    assert cfg.vision.pose_frame == "ned"
    assert cfg.vision.angle_std_rad is None
    with pytest.raises(ConfigError, match=r"lab\.toml: vision\.rate_hz = 100"):
        Px4LinkConfig.from_table(parse_table("[vision]\nrate_hz = 100\n", "lab.toml"))
    with pytest.raises(ConfigError, match=r"lab\.toml: url = 'tcp://x:1'"):
        Px4LinkConfig.from_table(parse_table('url = "tcp://x:1"\n', "lab.toml"))
    with pytest.raises(ConfigError, match="unknown key"):
        Px4LinkConfig.from_table(parse_table("heartbeat_hz = 1\n", "lab.toml"))


# --------------------------------------------------------------------------- discovery, heartbeat


def test_discovery_learns_the_autopilot_and_its_address() -> None:
    async def body() -> None:
        link = Px4Link(fast_config())
        await link.start()
        try:
            gcs = await open_fake(link.local_address, sysid=255, compid=190)
            vehicle = await open_fake(link.local_address)
            assert link.vehicle is None and not link.link_up()
            # A second GCS talking first must not become "the vehicle".
            gcs.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_INVALID, vtype=mavlink2.MAV_TYPE_GCS)
            await until(lambda: link.counters().before_discovery == 1)
            assert link.vehicle is None
            with pytest.raises(NotConnectedError):
                await link.arm()
            vehicle.heartbeat()
            info = await link.wait_for_vehicle(2.0)
            assert (info.system_id, info.component_id) == (1, 1)
            assert info.autopilot == mavlink2.MAV_AUTOPILOT_PX4
            assert info.address == fake_address(vehicle)
            assert link.link_up()
            # From now on the GCS's address is foreign.
            gcs.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_INVALID, vtype=mavlink2.MAV_TYPE_GCS)
            await until(lambda: link.counters().foreign_address == 1)
            for f in (gcs, vehicle):
                assert f.transport is not None
                f.transport.close()
        finally:
            await link.close()

    run(body())


def test_link_goes_down_without_heartbeats() -> None:
    clock = FakeClock()

    async def body() -> None:
        async with connected(fast_config(link_timeout_s=1.0), clock=clock) as (link, _):
            assert link.link_up()
            clock.t_s += 0.9
            assert link.link_up()
            clock.t_s += 0.2
            assert not link.link_up()
            assert link.vehicle_message_age_s() == pytest.approx(1.1)

    run(body())


def test_any_valid_vehicle_message_keeps_the_link_up_but_not_a_stranger() -> None:
    """On a lossy link the 1 Hz HEARTBEAT can miss three times in a row while telemetry flows:
    the link is up while the vehicle's autopilot sends anything valid, and only that."""
    clock = FakeClock()

    async def body() -> None:
        async with connected(fast_config(link_timeout_s=1.0), clock=clock) as (link, fake):
            stranger = await open_fake(link.local_address, sysid=7)
            for boot_ms in (1000, 2000, 3000):
                clock.t_s += 0.9
                fake.mav.send(fake.mav.attitude_quaternion_encode(boot_ms, 1.0, 0, 0, 0, 0, 0, 0))
                await until(lambda ms=boot_ms: _attitude_boot_ms(link) == ms)  # type: ignore[misc]
                assert link.link_up()
            clock.t_s += 0.9
            n = link.counters().foreign_address
            stranger.heartbeat()
            await until(lambda: link.counters().foreign_address == n + 1)
            clock.t_s += 0.2
            assert not link.link_up()
            assert stranger.transport is not None
            stranger.transport.close()

    run(body())


def _attitude_boot_ms(link: Px4Link) -> int | None:
    q = link.telemetry().attitude
    return None if q is None else round(q.time_boot_s * 1000.0)


def test_gcs_heartbeat_rate_and_fields() -> None:
    async def body() -> None:
        async with connected(fast_config(heartbeat_rate_hz=20.0)) as (_, fake):
            hbs = await fake.wait_for("HEARTBEAT", count=12, timeout_s=3.0)
            idx = [i for i, m in enumerate(fake.received) if m.get_type() == "HEARTBEAT"]
            t = np.array([fake.arrivals_s[i] for i in idx])
            intervals = np.diff(t[1:])  # the first one may come right at discovery
            assert np.mean(intervals) == pytest.approx(0.05, rel=0.2)
            hb = hbs[-1]
            assert hb.type == mavlink2.MAV_TYPE_GCS
            assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
            assert (hb.get_srcSystem(), hb.get_srcComponent()) == (245, 190)

    assert Px4LinkConfig().heartbeat_rate_hz == 1.0
    run(body())


def test_no_heartbeat_before_the_vehicle_is_known_in_udpin() -> None:
    async def body() -> None:
        link = Px4Link(fast_config(heartbeat_rate_hz=50.0))
        await link.start()
        fake = await open_fake(link.local_address)
        await asyncio.sleep(0.1)
        assert fake.received == []
        assert link.counters().messages_out == 0
        await link.close()
        assert fake.transport is not None
        fake.transport.close()

    run(body())


def test_udpout_sends_first_and_discovers_from_the_answer() -> None:
    async def body() -> None:
        fake = await open_fake(None)
        host, port = fake_address(fake)
        link = Px4Link(fast_config(url=f"udpout://{host}:{port}", heartbeat_rate_hz=20.0))
        await link.start()
        try:
            await fake.wait_for("HEARTBEAT")  # fake.target is now the link's address
            fake.heartbeat()
            info = await link.wait_for_vehicle(2.0)
            assert info.address == (host, port)
        finally:
            await link.close()
            assert fake.transport is not None
            fake.transport.close()

    run(body())


def test_peer_is_relearned_only_after_the_link_timed_out() -> None:
    clock = FakeClock()

    async def body() -> None:
        async with connected(fast_config(link_timeout_s=1.0), clock=clock) as (link, fake):
            moved = await open_fake(link.local_address)
            moved.heartbeat()
            await until(lambda: link.counters().foreign_address == 1)
            assert link.vehicle is not None and link.vehicle.address == fake_address(fake)
            clock.t_s += 2.0  # vehicle silent: link down
            moved.heartbeat()
            await until(lambda: link.counters().peer_changes == 1)
            assert link.vehicle is not None and link.vehicle.address == fake_address(moved)
            assert moved.transport is not None
            moved.transport.close()

    run(body())


# --------------------------------------------------------------------------- telemetry


def test_mode_and_armed_state_from_heartbeat() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            fake.heartbeat(custom_mode=6 << 16, base_mode=CUSTOM | ARMED)
            await until(lambda: (hb := link.telemetry().heartbeat) is not None and hb.armed)
            hb = link.telemetry().heartbeat
            assert hb is not None and hb.mode == OFFBOARD and hb.mode.is_offboard
            fake.heartbeat(custom_mode=(4 << 16) | (6 << 24), base_mode=CUSTOM)
            await until(lambda: (hb := link.telemetry().heartbeat) is not None and not hb.armed)
            hb = link.telemetry().heartbeat
            assert hb is not None and hb.mode == AUTO_LAND and hb.mode.name == "AUTO.LAND"

    run(body())


def test_telemetry_is_converted_to_enu_flu_and_si() -> None:
    seen: list[Any] = []

    async def body() -> None:
        async with connected(on_telemetry=seen.append) as (link, fake):
            m = fake.mav
            # Body FRD facing east (NED yaw 90 deg), rolling at p = 0.1 rad/s.
            q_ned_frd = euler_to_quat(0.0, 0.0, math.pi / 2)
            m.send(m.attitude_quaternion_encode(1500, *q_ned_frd, 0.1, 0.2, 0.3))
            m.send(m.local_position_ned_encode(1500, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3))
            m.send(m.extended_sys_state_encode(0, mavlink2.MAV_LANDED_STATE_IN_AIR))
            m.send(m.sys_status_encode(0, 0, 0, 0, 11800, 1250, 77, 0, 0, 0, 0, 0, 0))
            m.send(m.statustext_encode(mavlink2.MAV_SEVERITY_WARNING, b"Preflight Fail: EKF"))
            m.send(m.gps_global_origin_encode(473977420, 85455940, 488000))
            m.send(
                m.estimator_status_encode(5, 1 | 8 | 32, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.01, 0.02)
            )
            await until(lambda: link.telemetry().estimator_status is not None)
            snap = link.telemetry()
            att, pos = snap.attitude, snap.local_position
            assert att is not None and pos is not None
            # Facing east in NED is yaw 0 in ENU; FRD rates (p, q, r) are FLU (p, -q, -r).
            assert quat_to_euler(att.q_world_body) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
            np.testing.assert_allclose(att.omega_body_radps, [0.1, -0.2, -0.3], rtol=1e-6)
            assert att.time_boot_s == pytest.approx(1.5)
            np.testing.assert_allclose(pos.p_world_m, [2.0, 1.0, 3.0], rtol=1e-6)
            np.testing.assert_allclose(pos.v_world_mps, [0.2, 0.1, 0.3], rtol=1e-6)
            assert snap.extended_sys_state is not None
            assert snap.extended_sys_state.landed_state is LandedState.IN_AIR
            assert snap.battery is not None
            assert snap.battery.voltage_v == pytest.approx(11.8)
            assert snap.battery.current_a == pytest.approx(12.5)
            assert snap.battery.remaining_fraction == pytest.approx(0.77)
            assert snap.status_text is not None and snap.status_text.text == "Preflight Fail: EKF"
            assert snap.global_origin is not None
            assert snap.global_origin.origin.lat_deg == pytest.approx(47.397742)
            assert snap.global_origin.origin.alt_m == pytest.approx(488.0)
            est = snap.estimator_status
            assert est is not None and est.horizontal_position_ok and est.vertical_position_ok
            kinds = {type(s).__name__ for s in seen}
            assert {"AttitudeTelemetry", "LocalPositionTelemetry", "StatusText"} <= kinds

    run(body())


def test_battery_status_sums_cells_and_marks_unknowns_nan() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            cells = [4000, 4010, 3990] + [0xFFFF] * 7
            fake.mav.send(fake.mav.battery_status_encode(0, 0, 0, 0, cells, -1, -1, -1, -1))
            await until(lambda: link.telemetry().battery is not None)
            b = link.telemetry().battery
            assert b is not None and b.source == "BATTERY_STATUS"
            assert b.voltage_v == pytest.approx(12.0)
            assert math.isnan(b.current_a) and math.isnan(b.remaining_fraction)

    run(body())


# --------------------------------------------------------------------------- commands


def test_arm_ack_accepted() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            ack = await link.arm()
            assert ack.accepted and ack.result is MavResult.ACCEPTED
            assert ack.transmissions == 1
            (cmd,) = fake.of_type("COMMAND_LONG")
            assert cmd.command == ARM_CMD and cmd.param1 == 1.0 and cmd.param2 == 0.0
            assert cmd.confirmation == 0
            assert (cmd.target_system, cmd.target_component) == (1, 1)
            dis = await link.disarm(force=True)
            assert dis.accepted
            assert fake.of_type("COMMAND_LONG")[-1].param2 == 21196.0

    run(body())


def test_temporarily_rejected_is_retried_until_accepted() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            answers = iter([1, 1, 1, 0])  # TEMPORARILY_REJECTED x3, then ACCEPTED
            fake.command_policy = lambda m: next(answers)
            ack = await link.arm_until(time.monotonic() + 3.0, retry_interval_s=0.02)
            assert ack.accepted
            cmds = fake.of_type("COMMAND_LONG")
            assert len(cmds) == 4
            # Each attempt is a new command (an ACK came back), so confirmation restarts at 0.
            assert [c.confirmation for c in cmds] == [0, 0, 0, 0]

    run(body())


def test_temporarily_rejected_until_the_deadline_returns_the_rejection() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            fake.command_policy = lambda m: mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
            t0 = time.monotonic()
            ack = await link.arm_until(t0 + 0.3, retry_interval_s=0.05)
            elapsed = time.monotonic() - t0
            assert ack.result is MavResult.TEMPORARILY_REJECTED
            assert 0.2 <= elapsed <= 0.6
            assert len(fake.of_type("COMMAND_LONG")) >= 4

    run(body())


def test_denied_is_not_retried() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            fake.command_policy = lambda m: mavlink2.MAV_RESULT_DENIED
            ack = await link.arm_until(time.monotonic() + 2.0, retry_interval_s=0.02)
            assert ack.result is MavResult.DENIED
            assert len(fake.of_type("COMMAND_LONG")) == 1

    run(body())


def test_missing_ack_retransmits_with_confirmation_incremented() -> None:
    async def body() -> None:
        async with connected(fast_config(command_retries=3)) as (link, fake):
            fake.command_policy = lambda m: None if m.confirmation < 2 else 0
            ack = await link.set_offboard()
            assert ack.accepted and ack.transmissions == 3
            cmds = fake.of_type("COMMAND_LONG")
            assert [c.confirmation for c in cmds] == [0, 1, 2]
            assert all(c.command == mavlink2.MAV_CMD_DO_SET_MODE for c in cmds)
            assert (cmds[0].param1, cmds[0].param2, cmds[0].param3) == (1.0, 6.0, 0.0)
            assert link.counters().command_retransmissions == 2

    run(body())


def test_ack_timeout_raises_a_narrow_error() -> None:
    async def body() -> None:
        async with connected(fast_config(command_retries=2, ack_timeout_s=0.05)) as (link, fake):
            fake.command_policy = lambda m: None
            t0 = time.monotonic()
            with pytest.raises(CommandTimeoutError) as err:
                await link.land()
            assert isinstance(err.value, TimeoutError)
            assert err.value.attempts == 3
            assert time.monotonic() - t0 == pytest.approx(0.15, abs=0.1)
            cmds = fake.of_type("COMMAND_LONG")
            assert [c.confirmation for c in cmds] == [0, 1, 2]
            assert cmds[0].command == mavlink2.MAV_CMD_NAV_LAND
            assert link.counters().command_timeouts == 1

    run(body())


def test_in_progress_ack_waits_for_the_final_one_without_resending() -> None:
    async def body() -> None:
        async with connected(fast_config(in_progress_timeout_s=1.0)) as (link, fake):

            def policy(m: Any) -> None:
                target = (m.get_srcSystem(), m.get_srcComponent())
                fake.ack(m.command, mavlink2.MAV_RESULT_IN_PROGRESS, target=target)
                loop = asyncio.get_running_loop()
                # The final ACK comes later than ack_timeout_s: only IN_PROGRESS keeps it alive.
                loop.call_later(0.2, lambda: fake.ack(m.command, 0, target=target))

            fake.command_policy = policy
            ack = await link.set_mode_land()
            assert ack.accepted
            assert len(fake.of_type("COMMAND_LONG")) == 1

    run(body())


def test_acks_for_someone_else_are_ignored_and_counted() -> None:
    async def body() -> None:
        async with connected() as (link, fake):

            def policy(m: Any) -> int:
                fake.ack(m.command, 0, target=(99, 190))  # for another GCS: must not count
                return mavlink2.MAV_RESULT_DENIED

            fake.command_policy = policy
            ack = await link.arm()
            assert ack.result is MavResult.DENIED
            assert link.counters().wrongly_targeted == 1
            fake.ack(ARM_CMD, 0, target=(245, 190))  # nothing in flight now
            await until(lambda: link.counters().unmatched_acks == 1)

    run(body())


def test_global_origin_message_and_command() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            origin = GlobalOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
            assert await link.set_global_origin(origin) is None
            (msg,) = await fake.wait_for("SET_GPS_GLOBAL_ORIGIN")
            assert (msg.latitude, msg.longitude, msg.altitude) == (473977420, 85455940, 488000)
            assert msg.target_system == 1
            fake.command_policy = lambda m: mavlink2.MAV_RESULT_UNSUPPORTED
            ack = await link.set_global_origin(origin, use_command=True)
            assert ack is not None and ack.result is MavResult.UNSUPPORTED
            (cmd,) = fake.of_type("COMMAND_INT")
            assert cmd.command == mavlink2.MAV_CMD_DO_SET_GLOBAL_ORIGIN
            assert (cmd.x, cmd.y, cmd.z) == (473977420, 85455940, pytest.approx(488.0))

    run(body())


# --------------------------------------------------------------------------- parameters


def test_param_read_decodes_integers_from_the_float_bytes() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            fake.params = {
                "COM_OBL_RC_ACT": (5, ParamType.INT32),
                "EKF2_EV_CTRL": (15, ParamType.INT32),
                "EKF2_HGT_REF": (-1, ParamType.INT32),
                "COM_OF_LOSS_T": (1.5, ParamType.REAL32),
                "SYS_AUTOSTART": (4001, ParamType.INT32),
            }
            for name, (value, ptype) in fake.params.items():
                pv = await link.read_param(name)
                assert pv.name == name and pv.param_type == ptype
                assert pv.value == value
                assert isinstance(pv.value, int) == (ptype == ParamType.INT32)
            # The naive reading of the float field gives a denormal, not 5:
            assert pack_param_value(5, ParamType.INT32) != 5.0
            req = fake.of_type("PARAM_REQUEST_READ")[0]
            assert req.param_index == -1 and (req.target_system, req.target_component) == (1, 1)

    run(body())


def test_param_read_times_out_narrowly() -> None:
    async def body() -> None:
        async with connected(fast_config(param_retries=2)) as (link, fake):
            with pytest.raises(ParamTimeoutError):
                await link.read_param("NO_SUCH_PARAM")
            assert len(fake.of_type("PARAM_REQUEST_READ")) == 3

    run(body())


@given(st.integers(-(2**31), 2**31 - 1))
def test_int32_param_bytes_round_trip(value: int) -> None:
    assert param_from_bytes(struct.pack("<i", value), ParamType.INT32) == value


@given(st.integers(0, 255), st.integers(-128, 127), st.integers(0, 2**16 - 1))
def test_small_int_param_bytes_round_trip(u8: int, i8: int, u16: int) -> None:
    assert param_from_bytes(struct.pack("<B", u8).ljust(4, b"\0"), ParamType.UINT8) == u8
    assert param_from_bytes(struct.pack("<b", i8).ljust(4, b"\0"), ParamType.INT8) == i8
    assert param_from_bytes(struct.pack("<H", u16).ljust(4, b"\0"), ParamType.UINT16) == u16


# --------------------------------------------------------------------------- external vision


def test_odometry_fields_and_frames() -> None:
    clock = FakeClock(50.0)

    async def body() -> None:
        async with connected(clock=clock) as (link, fake):
            # Facing north in ENU (yaw +90 deg): in NED that is yaw 0, the identity attitude.
            pose = PoseSample(
                t_s=49.99, p_world_m=np.array([1.0, 2.0, 3.0]), q_world_body=quat_yaw(math.pi / 2)
            )
            assert link.send_vision_pose(pose)
            (odo,) = await fake.wait_for("ODOMETRY")
            assert (odo.x, odo.y, odo.z) == pytest.approx((2.0, 1.0, -3.0))
            q = np.array(odo.q) * np.sign(odo.q[0])
            np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-6)
            assert odo.frame_id == mavlink2.MAV_FRAME_LOCAL_FRD
            assert odo.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
            assert odo.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VISION
            assert odo.time_usec == 49_990_000
            assert all(math.isnan(v) for v in (odo.vx, odo.vy, odo.vz))
            assert math.isnan(odo.pose_covariance[0]) and math.isnan(odo.velocity_covariance[0])

            # Velocity goes in body FRD: facing east (ENU yaw 0), moving north and up at 1 m/s
            # each is to the left (FRD -y) and up (FRD -z).
            clock.t_s = 50.03
            pose2 = replace(pose, t_s=50.02, q_world_body=quat_yaw(0.0))
            assert link.send_vision_pose(pose2, v_world_mps=[0.0, 1.0, 1.0])
            odo2 = (await fake.wait_for("ODOMETRY", count=2))[1]
            assert (odo2.vx, odo2.vy, odo2.vz) == pytest.approx((0.0, -1.0, -1.0), abs=1e-6)

    run(body())


def test_odometry_attitude_maps_body_axes_like_the_axis_definitions() -> None:
    """For random attitudes: R_ned_frd maps each FRD axis to the NED image of the FLU axis."""
    clock = FakeClock(10.0)
    rng = np.random.default_rng(7)

    async def body() -> None:
        async with connected(clock=clock) as (link, fake):
            sent = []
            for k in range(12):
                q = rng.normal(size=4)
                q /= np.linalg.norm(q)
                clock.t_s += 0.05
                assert link.send_vision_pose(
                    PoseSample(t_s=clock.t_s, p_world_m=np.zeros(3), q_world_body=q)
                ), k
                sent.append(q)
            odos = await fake.wait_for("ODOMETRY", count=len(sent))
            for q_enu_flu, odo in zip(sent, odos, strict=True):
                w, x, y, z = (float(c) for c in odo.q)
                q_ned_frd = (w, x, y, z)
                for b_flu in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
                    w_enu = quat_rotate(tuple(q_enu_flu), b_flu)
                    w_ned = (w_enu[1], w_enu[0], -w_enu[2])  # (N, E, D) = (y_north, x_east, -z_up)
                    b_frd = (b_flu[0], -b_flu[1], -b_flu[2])
                    got = quat_rotate(q_ned_frd, b_frd)
                    np.testing.assert_allclose(got, w_ned, atol=1e-5)

    run(body())


def test_ev_covariance_from_configured_std() -> None:
    clock = FakeClock(10.0)
    vision = VisionConfig(position_std_m=0.01, angle_std_rad=0.02, pose_frame="ned")

    async def body() -> None:
        async with connected(fast_config(vision=vision), clock=clock) as (link, fake):
            link.send_vision_pose(PoseSample(10.0, np.zeros(3), np.array([1.0, 0, 0, 0])))
            (odo,) = await fake.wait_for("ODOMETRY")
            cov = odo.pose_covariance
            assert [cov[i] for i in (0, 6, 11)] == pytest.approx([1e-4] * 3)
            assert [cov[i] for i in (15, 18, 20)] == pytest.approx([4e-4] * 3)
            assert cov[1] == 0.0
            assert odo.frame_id == mavlink2.MAV_FRAME_LOCAL_NED
            assert odo.quality == 100

    run(body())


def test_ev_is_rate_limited_and_never_stale() -> None:
    clock = FakeClock(200.0)

    async def body() -> None:
        cfg = fast_config(vision=VisionConfig(rate_hz=40.0, max_age_s=0.05))
        async with connected(cfg, clock=clock) as (link, fake):
            q = np.array([1.0, 0.0, 0.0, 0.0])
            sent_t = []
            t0 = 200.0
            for k in range(120):  # one second of 120 Hz mocap
                t = t0 + k / 120.0
                clock.t_s = t + 0.003  # arrives 3 ms after its stamp
                if link.send_vision_pose(PoseSample(t, np.array([0.0, 0.0, k * 0.01]), q)):
                    sent_t.append(t)
            assert 38 <= len(sent_t) <= 41
            assert np.min(np.diff(sent_t)) >= 0.95 / 40.0
            c = link.counters()
            assert c.ev_sent == len(sent_t) and c.ev_rate_limited == 120 - len(sent_t)
            last = PoseSample(sent_t[-1], np.zeros(3), q)
            clock.t_s = sent_t[-1] + 1.0
            assert not link.send_vision_pose(last)  # already sent
            older = PoseSample(sent_t[-1] - 0.1, np.zeros(3), q)
            assert not link.send_vision_pose(older)  # older than the last one sent
            too_old = PoseSample(clock.t_s - 0.06, np.zeros(3), q)
            assert not link.send_vision_pose(too_old)  # fresh stamp order, but 60 ms old
            assert link.counters().ev_stale == 3
            bad = PoseSample(clock.t_s, np.array([math.nan, 0.0, 0.0]), q)
            assert not link.send_vision_pose(bad)
            assert link.counters().ev_invalid == 1
            odos = await fake.wait_for("ODOMETRY", count=len(sent_t))
            await asyncio.sleep(0.05)
            assert len(fake.of_type("ODOMETRY")) == len(sent_t)
            stamps = [o.time_usec for o in odos]
            assert stamps == sorted(set(stamps))

    run(body())


def test_nothing_streams_before_discovery() -> None:
    async def body() -> None:
        link = Px4Link(fast_config())
        await link.start()
        try:
            pose = PoseSample(time.monotonic(), np.zeros(3), np.array([1.0, 0, 0, 0]))
            assert not link.send_vision_pose(pose)
            assert not link.send_attitude_target([1.0, 0, 0, 0], 0.5)
            assert link.counters().not_connected_drops == 2
        finally:
            await link.close()

    run(body())


# --------------------------------------------------------------------------- timesync


def test_timesync_requests_are_answered_on_the_link_clock() -> None:
    clock = FakeClock(50.0)

    async def body() -> None:
        async with connected(clock=clock) as (link, fake):
            fake.mav.send(fake.mav.timesync_encode(0, 123_456_789))
            (ans,) = await fake.wait_for("TIMESYNC")
            assert ans.ts1 == 123_456_789
            assert ans.tc1 == 50_000_000_000
            assert link.counters().timesync_answered == 1

    run(body())


def test_timesync_offset_estimate() -> None:
    async def body() -> None:
        async with connected(fast_config(timesync_rate_hz=50.0)) as (link, fake):
            fake.clock_offset_s = 7.5
            await until(lambda: (ts := link.timesync()) is not None and ts.samples >= 5)
            ts = link.timesync()
            assert ts is not None
            assert ts.offset_s == pytest.approx(7.5, abs=0.01)
            assert 0.0 <= ts.rtt_s < 0.05

    run(body())


# --------------------------------------------------------------------------- setpoints


def test_set_attitude_target_mask_quaternion_and_thrust() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            # Facing east (ENU yaw 0), rolled 10 deg right-wing-down about the forward axis:
            # FLU roll +10 deg lifts the left (y) axis; in FRD that is also roll +10 deg, and the
            # heading east is NED yaw +90 deg.
            roll = math.radians(10.0)
            q_enu_flu = euler_to_quat(roll, 0.0, 0.0)
            assert link.send_attitude_target(q_enu_flu, 0.62)
            (sp,) = await fake.wait_for("SET_ATTITUDE_TARGET")
            assert sp.type_mask == 7
            assert (sp.target_system, sp.target_component) == (1, 1)
            assert sp.thrust == pytest.approx(0.62)
            r, p, y = quat_to_euler(sp.q)
            assert (r, p, y) == pytest.approx((roll, 0.0, math.pi / 2), abs=1e-6)

    run(body())


def test_attitude_setpoint_thrust_from_newtons_via_calibration() -> None:
    clock = FakeClock(30.0)

    async def body() -> None:
        async with connected(clock=clock) as (link, fake):
            hover = AttitudeSetpoint(
                t_s=29.99,
                q_world_body=np.array([1.0, 0, 0, 0]),
                thrust_n=PAPER_VEHICLE.hover_thrust_n,
            )
            assert link.send_attitude_setpoint(hover, PAPER_VEHICLE.thrust_n_to_normalized)
            (sp,) = await fake.wait_for("SET_ATTITUDE_TARGET")
            assert sp.thrust == pytest.approx(PAPER_VEHICLE.hover_throttle)
            stale = replace(hover, t_s=29.0)
            assert not link.send_attitude_setpoint(stale, PAPER_VEHICLE.thrust_n_to_normalized)
            assert link.counters().setpoints_stale == 1
            with pytest.raises(ValueError, match="thrust"):
                link.send_attitude_target([1.0, 0, 0, 0], 1.2)
            with pytest.raises(ValueError, match="quaternion"):
                link.send_attitude_target([1.0, 1.0, 0, 0], 0.5)
            with pytest.raises(ValueError, match="thrust"):
                link.send_attitude_setpoint(replace(hover, t_s=30.0), lambda n: math.nan)

    run(body())


def test_position_target_local_ned() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            assert link.send_position_target([1.0, 2.0, 3.0], 0.0, v_world_mps=[0.1, 0.2, 0.3])
            (sp,) = await fake.wait_for("SET_POSITION_TARGET_LOCAL_NED")
            assert sp.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
            ignored = (
                mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
            )
            assert sp.type_mask == ignored
            assert (sp.x, sp.y, sp.z) == pytest.approx((2.0, 1.0, -3.0))
            assert (sp.vx, sp.vy, sp.vz) == pytest.approx((0.2, 0.1, -0.3))
            assert sp.yaw == pytest.approx(math.pi / 2)  # facing east
            link.send_position_target([0, 0, 1.0], math.pi / 2, [0, 0, 0], [0.0, 0.0, 1.0])
            sp2 = (await fake.wait_for("SET_POSITION_TARGET_LOCAL_NED", count=2))[1]
            assert sp2.type_mask == mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
            assert sp2.afz == pytest.approx(-1.0) and sp2.yaw == pytest.approx(0.0)

    run(body())


@given(st.floats(-10.0, 10.0))
def test_yaw_conversion_turns_the_heading_vector_correctly(yaw_enu: float) -> None:
    # Heading vector in ENU (cos, sin, 0) must equal the NED heading (cos, sin) rotated into ENU.
    yaw_ned = yaw_enu_to_ned(yaw_enu)
    east, north = math.cos(yaw_enu), math.sin(yaw_enu)
    assert (math.cos(yaw_ned), math.sin(yaw_ned)) == pytest.approx((north, east), abs=1e-9)
    assert -math.pi <= yaw_ned <= math.pi


# --------------------------------------------------------------------------- bad input


def _frame_with_unknown_id() -> bytes:
    # MAVLink 2 header for message id 60000 (unknown to the dialect); pymavlink reports it as
    # unknown before checking the CRC, which it could not compute anyway.
    payload = b"\x01\x02\x03"
    header = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 0, 1, 1) + (60000).to_bytes(
        3, "little"
    )
    return header + payload + b"\x00\x00"


def test_garbage_and_foreign_messages_are_counted_never_fatal() -> None:
    async def body() -> None:
        async with connected() as (link, fake):
            good = fake.mav.heartbeat_encode(2, 12, CUSTOM, 0, 3).pack(fake.mav)
            corrupted = bytearray(good)
            corrupted[-1] ^= 0xFF  # bad CRC
            fake.send_raw(b"\x00garbage\xff" * 5)
            fake.send_raw(bytes(corrupted))
            fake.send_raw(good[: len(good) // 2])  # truncated
            fake.send_raw(_frame_with_unknown_id())
            second_vehicle = FakeVehicle(sysid=2)
            second_vehicle.transport = fake.transport
            second_vehicle.target = fake.target
            second_vehicle.heartbeat()  # another autopilot, same address
            second_gcs = FakeVehicle(sysid=255, compid=190)
            second_gcs.transport = fake.transport
            second_gcs.target = fake.target
            second_gcs.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_INVALID, vtype=6)
            second_gcs.mav.send(
                second_gcs.mav.command_long_encode(1, 1, ARM_CMD, 0, 1, 0, 0, 0, 0, 0, 0)
            )
            await until(lambda: link.counters().other_system >= 2)
            c = link.counters()
            assert c.bad_data >= 2
            assert c.truncated_datagrams >= 1
            # An id outside the dialect from the vehicle is counted per id, not as bad input.
            assert c.undecoded_messages == 1 and c.unknown_messages == 0
            assert link.undecoded_ids() == {60000: 1}
            assert c.other_vehicle == 1
            assert c.datagrams_in == 8
            # The link still works.
            ack = await link.arm()
            assert ack.accepted

    run(body())


def test_every_message_in_and_out_is_observed() -> None:
    seen: list[tuple[str, str, dict[str, Any], float]] = []
    clock = FakeClock(5.0)

    async def body() -> None:
        observe = lambda d, n, f, t: seen.append((d, n, f, t))  # noqa: E731
        async with connected(clock=clock, on_message=observe) as (link, fake):
            await link.arm()
            fake.send_raw(b"\x00garbage")
            fake.send_raw(b"\xfe\x09trunc")  # a MAVLink 1 start, cut short
            await until(lambda: sum(n == "BAD_DATA" for _, n, _, _ in seen) >= 2)
        names = {(d, n) for d, n, _, _ in seen}
        assert {("in", "HEARTBEAT"), ("out", "COMMAND_LONG"), ("in", "COMMAND_ACK")} <= names
        out_cmd = next(f for d, n, f, _ in seen if (d, n) == ("out", "COMMAND_LONG"))
        assert out_cmd["command"] == ARM_CMD and out_cmd["_sysid"] == 245
        in_hb = next(f for d, n, f, _ in seen if (d, n) == ("in", "HEARTBEAT"))
        assert in_hb["_sysid"] == 1 and in_hb["autopilot"] == mavlink2.MAV_AUTOPILOT_PX4
        assert all(t == 5.0 for *_, t in seen)

    run(body())


def test_a_raising_observer_does_not_break_the_link() -> None:
    def boom(*_: Any) -> None:
        raise RuntimeError("log writer failed")

    async def body() -> None:
        async with connected(on_message=boom) as (link, _):
            assert (await link.arm()).accepted
            assert link.counters().callback_errors > 0

    run(body())


def _valid_frames() -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mav.heartbeat_encode(2, 12, CUSTOM | ARMED, 6 << 16, 4),
        mav.command_ack_encode(ARM_CMD, 0, 0, 0, 245, 190),
        mav.param_value_encode(b"EKF2_EV_CTRL", 1e-44, 6, 900, 3),
        mav.timesync_encode(0, 42),
        mav.attitude_quaternion_encode(1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mav.statustext_encode(4, b"\xff\xfe not utf-8"),
        mav.extended_sys_state_encode(0, 9),
    ]
    return [m.pack(mav) for m in msgs]


_FRAMES = _valid_frames()


@st.composite
def _datagram(draw: st.DrawFn) -> bytes:
    """Random bytes, or valid frames (concatenated) with random bytes flipped or cut."""
    if draw(st.booleans()):
        return draw(st.binary(max_size=300))
    frames = draw(st.lists(st.sampled_from(_FRAMES), min_size=1, max_size=3))
    data = bytearray(b"".join(frames))
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, len(data) - 1))
        data[i] = draw(st.integers(0, 255))
    return bytes(data[: draw(st.integers(0, len(data)))])


@settings(max_examples=300, deadline=None)
@given(st.lists(_datagram(), min_size=1, max_size=6))
def test_arbitrary_datagrams_never_raise(datagrams: list[bytes]) -> None:
    # Drives the datagram entry point directly (no socket) so hypothesis can try many inputs.
    observed: list[str] = []
    link = Px4Link(fast_config(), on_message=lambda d, n, f, t: observed.append(n))
    for d in datagrams:
        link._endpoint.receive(d, ("127.0.0.1", 14580))
    c = link.counters()
    assert c.datagrams_in == len(datagrams)
    assert link.vehicle is None or link.vehicle.address == ("127.0.0.1", 14580)
    # Every decoded message is accounted for once (dropped under some counter, or handled).
    assert c.messages_in >= c.before_discovery + c.other_system + c.wrongly_targeted
    assert observed.count("BAD_DATA") == c.bad_data + c.truncated_datagrams
    assert c.callback_errors == 0


# --------------------------------------------------------------------------- dialect


def _frame_with_id(msg_id: int, sysid: int, seq: int = 0) -> bytes:
    """A well-formed MAVLink 2 frame with message id ``msg_id`` (payload and CRC arbitrary:
    an id the dialect lacks is reported before its CRC could be checked)."""
    payload = b"\x01\x02\x03\x04"
    header = bytes([0xFD, len(payload), 0, 0, seq, sysid, 1]) + msg_id.to_bytes(3, "little")
    return header + payload + b"\x00\x00"


def test_messages_outside_the_dialect_are_named_by_their_id_and_counted_once_each(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """PX4 v1.15.2 sends ids 8, 380 and 411, which pymavlink's dialect lacks: from the vehicle
    they are counted per id (not as bad input) and logged once per id with the real id;
    from another system they are bad input."""

    async def body() -> None:
        async with connected() as (link, fake):
            with caplog.at_level(logging.INFO, logger="groundstation.edges.mavlink.px4_link"):
                for k in range(5):
                    for msg_id in (8, 380, 411):
                        fake.send_raw(_frame_with_id(msg_id, sysid=1, seq=k))
                fake.send_raw(_frame_with_id(380, sysid=77))
                await until(lambda: link.counters().undecoded_messages == 15)
                await until(lambda: link.counters().unknown_messages == 1)
            assert link.undecoded_ids() == {8: 5, 380: 5, 411: 5}
            said = [r.getMessage() for r in caplog.records if "not in the" in r.getMessage()]
            from_vehicle = [m for m in said if m.startswith("vehicle sends")]
            assert sorted(from_vehicle) == sorted(
                f"vehicle sends MAVLink message id {i}, not in the development dialect: "
                "counted, not decoded"
                for i in (8, 380, 411)
            )
            assert not any("-2" in m for m in said)
            assert any("message id 380" in m and "sysid 77" in m for m in said)

    run(body())


def test_unknown_message_id_reads_the_real_id() -> None:
    from groundstation.edges.mavlink.wire import frame_sender, unknown_message_id

    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    (msg,) = parser.parse_buffer(_frame_with_id(411, sysid=9))
    assert msg.get_msgId() == -2  # pymavlink's placeholder, which the link must not report
    assert unknown_message_id(msg) == 411
    assert frame_sender(bytes(msg.get_msgbuf())) == (9, 1)
