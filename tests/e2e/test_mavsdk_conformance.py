"""Conformance: MAVSDK (a real PX4 client nobody here wrote) flies the mock vehicle.

Real UDP, real time. The mock runs in this process's event loop on an ephemeral port and sends to
a free port where MAVSDK listens (``udpin://``), so parallel tests do not clash with PX4 SITL's
14540/14580. The sequence is the one PX4 v1.15.2 accepts: MAVSDK sets the global origin and
feeds vision through its Mocap plugin (VISION_POSITION_ESTIMATE, NED), arms (retrying while
PX4's EKF2 has not aligned: refused, then accepted), sets an attitude setpoint and calls
``offboard.start()`` 0.5 s later while it streams it at 20 Hz, climbs, has a normal disarm in the
air refused ("Disarming denied: not landed"), lands, and PX4's land detector disarms it (no
forced disarm). One thing is shortened, and only that: EKF2's alignment after boot (PX4: 30 s,
here 3 s + 1 s of convergence, still nonzero, so the refusals are seen). The mock also streams
PX4's messages outside the common dialect (8, 380, 411), which MAVSDK must take in its stride.

MAVSDK 4 is the native binding: ``Mavsdk(Configuration)`` + ``add_any_connection`` +
``first_autopilot`` replace 3.x's ``System().connect(...)``; plugins are built on the system
(``ActionAsync(system)``, ...).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from groundstation.core.rotations import quat_to_euler
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.frames import enu_to_ned, q_enu_flu_to_ned_frd
from groundstation.edges.mavlink.px4_vehicle_side import VehicleLinkConfig
from groundstation.mock.px4_config import MockPx4Config
from groundstation.mock.service import MockConfig, MockMocapConfig, MockVehicleService

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]

T = TypeVar("T")

LAB_ORIGIN = (47.397742, 8.545594, 488.0)
FUSION_DELAY_S = 3.0
"""EKF2 alignment after boot, shortened from PX4's 30 s (see the module docstring)."""
CONVERGENCE_S = 1.0
"""Gap-free vision fusion before EKF2's pre-flight checks pass, shortened from 2 s."""
YAW_DEG = 90.0
"""Heading of the setpoints: east, where the mock's vehicle points at start (ENU yaw 0)."""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _latest(subscribe: Callable[[], AsyncIterator[T]], timeout_s: float = 3.0) -> T:
    """The next update of a MAVSDK subscription (then unsubscribes)."""
    gen = subscribe()
    try:
        return await asyncio.wait_for(gen.__anext__(), timeout_s)
    finally:
        await gen.aclose()  # type: ignore[attr-defined]


async def _until(
    subscribe: Callable[[], AsyncIterator[T]], ok: Callable[[T], bool], timeout_s: float
) -> T:
    """The first update of a subscription that satisfies ``ok`` (TimeoutError after
    ``timeout_s``)."""

    async def scan() -> T:
        async for value in subscribe():
            if ok(value):
                return value
        raise AssertionError("subscription ended")

    return await asyncio.wait_for(scan(), timeout_s)


async def _retry(action: Callable[[], Awaitable[Any]], deadline_s: float) -> float:
    """Call ``action`` until it does not raise ActionError; returns the seconds it took."""
    t0 = time.monotonic()
    while True:
        try:
            await action()
            return time.monotonic() - t0
        except ActionError:
            if time.monotonic() - t0 > deadline_s:
                raise
            await asyncio.sleep(0.25)


async def _feed_vision(service: MockVehicleService, mocap: MocapAsync) -> None:
    """Play the mocap: the true pose as VISION_POSITION_ESTIMATE (NED / FRD) at 30 Hz."""
    while True:
        s = service.px4.vehicle.state
        north, east, down = enu_to_ned(s.p_world_m)
        roll, pitch, yaw = quat_to_euler(q_enu_flu_to_ned_frd(s.q_world_body))
        await mocap.set_vision_position_estimate(
            VisionPositionEstimate(
                time_usec=int(time.time() * 1e6),
                position_body=PositionBody(north, east, down),
                angle_body=AngleBody(roll, pitch, yaw),
                pose_covariance=Covariance([math.nan]),
                reset_counter=0,
            )
        )
        await asyncio.sleep(1.0 / 30.0)


async def _conformance_flight() -> None:
    port = _free_udp_port()
    config = MockConfig(
        link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=port),
        mocap=MockMocapConfig(enabled=False),
        px4=MockPx4Config(ekf2_fusion_delay_s=FUSION_DELAY_S, ev_alignment_s=CONVERGENCE_S),
    )
    service = MockVehicleService(config)
    await service.start()
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    vision: asyncio.Task[None] | None = None
    try:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the mock as an autopilot"
        assert await system.autopilot_type() == Autopilot.PX4
        assert await system.vehicle_type() == Vehicle.MULTICOPTER
        action = ActionAsync(system)
        telemetry = TelemetryAsync(system)
        offboard = OffboardAsync(system)
        param = ParamAsync(system)
        mocap = MocapAsync(system)

        # Parameters: integers travel byte-wise (AUTOPILOT_VERSION says so), floats as floats.
        assert await param.get_param_int("COM_OBL_RC_ACT") == 4
        assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        await param.set_param_float("COM_DISARM_LAND", 0.5)
        await param.set_param_float("MPC_LAND_SPEED", 1.0)
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        assert service.px4.param("COM_DISARM_LAND") == pytest.approx(0.5)
        assert service.px4.param("MPC_LAND_SPEED") == pytest.approx(1.0)

        # Like PX4 with vision only: no origin, no vision -> arming refused.
        with pytest.raises(ActionError):
            await action.arm()
        assert not service.px4.armed

        # MAVSDK waits for the GPS_GLOBAL_ORIGIN echo with the values it sent.
        await asyncio.wait_for(action.set_gps_global_origin(*LAB_ORIGIN), 10.0)
        assert service.px4.origin is not None
        vision = asyncio.get_running_loop().create_task(_feed_vision(service, mocap))
        refused_before = 0
        while True:
            try:
                await action.arm()
                break
            except ActionError:
                refused_before += 1
                assert service.now() < FUSION_DELAY_S + CONVERGENCE_S + 8.0
                await asyncio.sleep(0.25)
        # EKF2-like alignment: refused until vision has been fused (from FUSION_DELAY_S after
        # the mock's boot) and converged (CONVERGENCE_S more), accepted after.
        assert refused_before >= 3
        assert service.now() >= FUSION_DELAY_S + CONVERGENCE_S
        texts = [text for _, text in service.px4.events]
        assert "Preflight Fail: No valid local position estimate" in texts
        assert "Ready for takeoff" in texts
        assert await _until(telemetry.subscribe_armed, bool, 3.0)
        ground = await _latest(telemetry.subscribe_position_velocity_ned)

        # MAVSDK's standard offboard sequence: set a setpoint (MAVSDK streams it at 20 Hz), then
        # start 0.5 s later; PX4 v1.15 accepts it (offboardCheck: a fresh setpoint suffices).
        await offboard.set_attitude(Attitude(0.0, 0.0, YAW_DEG, 0.3))
        await asyncio.sleep(0.5)
        await offboard.start()
        assert service.px4.mode == modes.OFFBOARD
        await _until(telemetry.subscribe_flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0)
        assert await offboard.is_active()

        # Climb: thrust 0.6 > hover 0.5 (the paper vehicle's hover throttle).
        await offboard.set_attitude(Attitude(0.0, 0.0, YAW_DEG, 0.6))
        await asyncio.sleep(1.0)
        climbing = await _latest(telemetry.subscribe_position_velocity_ned)
        assert climbing.position.down_m < ground.position.down_m - 0.5
        assert climbing.velocity.down_m_s < -1.0
        up = await _latest(telemetry.subscribe_position)
        assert up.relative_altitude_m > 0.5
        assert up.latitude_deg == pytest.approx(LAB_ORIGIN[0], abs=1e-5)
        level = await _latest(telemetry.subscribe_attitude_euler)
        assert abs(level.roll_deg) < 2.0 and abs(level.pitch_deg) < 2.0
        assert level.yaw_deg == pytest.approx(YAW_DEG, abs=2.0)

        # Roll right 8 deg (FRD) facing east: the attitude follows, the vehicle drifts south.
        await offboard.set_attitude(Attitude(8.0, 0.0, YAW_DEG, 0.45))
        await asyncio.sleep(0.8)
        tilted = await _latest(telemetry.subscribe_attitude_euler)
        assert tilted.roll_deg == pytest.approx(8.0, abs=1.5)
        drift = await _latest(telemetry.subscribe_position_velocity_ned)
        assert drift.velocity.north_m_s < -0.2
        assert abs(drift.velocity.east_m_s) < 0.1
        q = await _latest(telemetry.subscribe_attitude_quaternion)
        assert math.isclose(math.hypot(q.w, q.x, q.y, q.z), 1.0, abs_tol=1e-3)

        # A normal disarm in the air: PX4's commander refuses it (land detector: not landed).
        with pytest.raises(ActionError):
            await action.disarm()
        assert service.px4.armed
        assert "Disarming denied: not landed" in [text for _, text in service.px4.events]

        # Land: PX4's AUTO.LAND takes over from offboard, descends; its land detector goes
        # through ground contact, maybe landed and landed, and PX4 disarms by itself
        # COM_DISARM_LAND later. Nobody forces a disarm.
        await action.land()
        await _until(telemetry.subscribe_flight_mode, lambda m: m == FlightMode.LAND, 3.0)
        await _until(telemetry.subscribe_landed_state, lambda s: s == LandedState.LANDING, 3.0)
        await _until(telemetry.subscribe_armed, lambda armed: not armed, 30.0)
        assert await _latest(telemetry.subscribe_landed_state) == LandedState.ON_GROUND
        assert service.px4.vehicle.on_ground
        assert not service.px4.armed
        events = [text for _, text in service.px4.events]
        assert "landed" in events and "Disarmed by landing" in events
        assert not any("forced" in text for text in events)
        # Nothing MAVSDK sent was undecodable or crashed a handler.
        stats = service.link.stats()
        assert stats.bad_data == 0 and stats.truncated_datagrams == 0
        assert stats.callback_errors == 0
    finally:
        if vision is not None:
            vision.cancel()
        mavsdk.destroy()
        await service.stop()


def test_mavsdk_connects_arms_flies_offboard_attitude_and_lands() -> None:
    asyncio.run(asyncio.wait_for(_conformance_flight(), timeout=75.0))
