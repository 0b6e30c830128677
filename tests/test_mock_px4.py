"""The mock PX4 on a fake clock: arming, offboard, failsafes, land detector, parameters, EKF2's
alignment and estimate, the messages outside the dialect; plus the vehicle side of the link
(codec and UDP peer behaviour) it depends on.

The test plays the ground station: it feeds decoded messages (our frames) to ``MockPx4.handle``
and steps it at 250 Hz; vision samples are the true pose, as a perfect mocap would give.
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink2

from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.ekf2 import Ekf2Noise, Ekf2Vision, VisionSample, alpha_beta_gains
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.rotations import euler_to_quat, quat_to_euler
from groundstation.core.vehicle import SimulatedVehicle
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.px4_vehicle_side import (
    LinkImpairment,
    Px4VehicleLink,
    VehicleLinkConfig,
)
from groundstation.edges.mavlink.vehicle_codec import (
    decode,
    encode,
)
from groundstation.edges.mavlink.vehicle_messages import (
    AttitudeQuaternionOut,
    AttitudeTargetIn,
    CommandAckOut,
    CommandIn,
    HeartbeatOut,
    Inbound,
    LocalPositionOut,
    Outbound,
    ParamRequestReadIn,
    ParamSetIn,
    ParamValueOut,
    PositionTargetIn,
    Received,
    SetGlobalOriginIn,
    VisionPoseIn,
)
from groundstation.edges.mavlink.wire import (
    EstimatorType,
    GlobalOrigin,
    MavCmd,
    MavResult,
    ParamType,
    SystemStatus,
    pack_param_value,
    unpack_param_value,
)
from groundstation.mock.foreign_dialect import ForeignMessage, frame
from groundstation.mock.land_detector import LandDetector, LandDetectorInput, LandDetectorParams
from groundstation.mock.px4 import FORCE_MAGIC, MockPx4, MockPx4Config

DT = 0.004
GCS = ("127.0.0.1", 14540)
NAN3 = (math.nan, math.nan, math.nan)
HOVER = PAPER_VEHICLE.hover_throttle
LEVEL = (1.0, 0.0, 0.0, 0.0)


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    q = euler_to_quat(roll, pitch, yaw)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


@dataclass
class Bench:
    """A mock PX4 on a fake clock with a scripted ground station."""

    px4: MockPx4
    t: float = 0.0
    vision: bool = False
    vision_type: int = EstimatorType.VISION
    setpoint: Inbound | None = None
    next_vision_t: float = 0.0
    next_sp_t: float = 0.0

    def send(self, msg: Inbound) -> list[Outbound]:
        return self.px4.handle(self.t, Received(self.t, GCS, 255, 190, msg))

    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 1)) -> MavResult:
        p = [*params, *([0.0] * (7 - len(params)))]
        params7 = (p[0], p[1], p[2], p[3], p[4], p[5], p[6])
        out = self.send(CommandIn(command, params7, target[0], target[1], 0, None))
        acks = [o for o in out if isinstance(o, CommandAckOut)]
        assert len(acks) == 1
        return acks[0].result

    def arm(self) -> MavResult:
        return self.command(MavCmd.COMPONENT_ARM_DISARM, 1.0)

    def set_mode(self, mode: modes.Px4Mode) -> MavResult:
        return self.command(MavCmd.DO_SET_MODE, *mode.do_set_mode_params)

    def set_origin(self) -> None:
        self.send(SetGlobalOriginIn(1, GlobalOrigin(47.397742, 8.545594, 488.0)))

    def run(self, duration_s: float) -> None:
        end = self.t + duration_s
        while self.t < end - 1e-9:
            self.t += DT
            if self.vision and self.t >= self.next_vision_t:
                s = self.px4.vehicle.state
                self.send(
                    VisionPoseIn(
                        "odometry",
                        self.t,
                        s.p_world_m,
                        s.q_world_body,
                        self.vision_type,
                        True,
                    )
                )
                self.next_vision_t = self.t + 1.0 / 30.0
            if self.setpoint is not None and self.t >= self.next_sp_t:
                self.send(self.setpoint)
                self.next_sp_t = self.t + 1.0 / 30.0
            self.px4.step(self.t)

    def ready_to_arm(self) -> None:
        self.set_origin()
        self.vision = True
        self.run(2.5)


def make_bench(**config: object) -> Bench:
    """A bench whose EKF2 fuses vision from boot (``ekf2_fusion_delay_s`` = 0: PX4's 30 s
    alignment shortened so each test need not wait it; the alignment tests set it)."""
    config.setdefault("ekf2_fusion_delay_s", 0.0)
    vehicle = SimulatedVehicle(PAPER_VEHICLE, Px4LikeAttitude(Px4AttitudeConfig(), PAPER_VEHICLE))
    return Bench(MockPx4(MockPx4Config(**config), vehicle))  # type: ignore[arg-type]


def attitude_sp(
    thrust: float | None, q: tuple[float, float, float, float] = LEVEL
) -> AttitudeTargetIn:
    return AttitudeTargetIn(1, 1, 0.0, 7, q, None, thrust)


def position_sp(p_local: tuple[float, float, float]) -> PositionTargetIn:
    return PositionTargetIn(1, 1, 0.0, 1, 0, p_local, NAN3, NAN3, 0.0, math.nan)


def fly_up(bench: Bench, height_m: float = 1.0) -> None:
    """Arm in OFFBOARD with an attitude stream and climb to about ``height_m``."""
    bench.ready_to_arm()
    bench.setpoint = attitude_sp(0.3)
    bench.run(1.2)
    assert bench.set_mode(modes.OFFBOARD) == MavResult.ACCEPTED
    assert bench.arm() == MavResult.ACCEPTED
    bench.setpoint = attitude_sp(0.6)
    while bench.px4.vehicle.state.p_world_m[2] < height_m:
        bench.run(0.02)
        assert bench.t < 30.0
    # Brake, then hover (no vertical drag: hover thrust keeps the vertical speed).
    bench.setpoint = attitude_sp(0.35)
    while bench.px4.vehicle.state.v_world_mps[2] > 0.05:
        bench.run(0.004)
        assert bench.t < 30.0
    bench.setpoint = attitude_sp(HOVER)


# -- arming ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("origin", "vision_s", "vision_type", "gap_s", "expected"),
    [
        (False, 3.0, EstimatorType.VISION, 0.0, MavResult.TEMPORARILY_REJECTED),
        (True, 0.0, EstimatorType.VISION, 0.0, MavResult.TEMPORARILY_REJECTED),
        (True, 1.0, EstimatorType.VISION, 0.0, MavResult.TEMPORARILY_REJECTED),
        (True, 3.0, EstimatorType.MOCAP, 0.0, MavResult.TEMPORARILY_REJECTED),
        (True, 3.0, EstimatorType.VISION, 0.5, MavResult.TEMPORARILY_REJECTED),
        (True, 3.0, EstimatorType.VISION, 0.3, MavResult.ACCEPTED),
        (True, 2.5, EstimatorType.VISION, 0.0, MavResult.ACCEPTED),
        (True, 2.5, EstimatorType.VIO, 0.0, MavResult.ACCEPTED),
    ],
)
def test_arming_needs_origin_and_fused_vision(
    origin: bool, vision_s: float, vision_type: int, gap_s: float, expected: MavResult
) -> None:
    b = make_bench()
    if origin:
        b.set_origin()
    b.vision = vision_s > 0.0
    b.vision_type = vision_type
    b.run(vision_s)
    b.vision = False
    b.run(gap_s)
    assert b.arm() == expected
    assert b.px4.armed == (expected == MavResult.ACCEPTED)


def test_origin_by_command_int_and_gps_global_origin_echo() -> None:
    b = make_bench()
    out = b.send(CommandIn(MavCmd.DO_SET_GLOBAL_ORIGIN, (0, 0, 0, 0, 47.5, 8.5, 400.0), 1, 1, 0, 5))
    assert out[0] == CommandAckOut(MavCmd.DO_SET_GLOBAL_ORIGIN, MavResult.ACCEPTED, 255, 190)
    assert b.px4.origin is not None and b.px4.origin.lat_deg == 47.5
    b.vision = True
    b.run(2.5)
    assert b.arm() == MavResult.ACCEPTED


def test_origin_message_for_another_system_is_ignored() -> None:
    b = make_bench()
    b.send(SetGlobalOriginIn(7, GlobalOrigin(47.0, 8.0, 400.0)))
    assert b.px4.origin is None
    assert b.px4.counters["origin_wrong_target"] == 1


def test_test_mode_without_origin_and_vision_arms_at_once() -> None:
    b = make_bench(require_global_origin=False, require_vision=False)
    b.run(0.1)
    assert b.arm() == MavResult.ACCEPTED


def test_vision_far_from_truth_is_gated_out() -> None:
    b = make_bench()
    b.set_origin()
    for _ in range(100):
        b.t += DT
        # An ENU pose sent as NED: x and y swapped, z flipped; wrong by far more than the gate.
        b.send(VisionPoseIn("odometry", b.t, (3.0, -2.0, 1.0), LEVEL, EstimatorType.VISION, True))
        b.px4.step(b.t)
    assert not b.px4.ev_fused(b.t)
    assert b.px4.counters["vision_rejected_gate"] == 100


@pytest.mark.parametrize(
    ("after_s", "fused"), [(0.1, True), (0.39, True), (0.41, False), (1.0, False)]
)
def test_vision_fusion_stops_0p4_s_after_the_last_sample(after_s: float, fused: bool) -> None:
    b = make_bench()
    b.vision = True
    b.run(1.0)
    last = b.px4.ekf2.last_fused_t_s
    assert last is not None
    assert b.px4.ev_fused(last + after_s) == fused


# -- offboard --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("stream", "stream_s", "expected"),
    [
        (None, 0.0, MavResult.TEMPORARILY_REJECTED),
        (attitude_sp(0.3), 0.5, MavResult.ACCEPTED),
        (attitude_sp(None), 1.5, MavResult.TEMPORARILY_REJECTED),
        (attitude_sp(0.3), 1.2, MavResult.ACCEPTED),
        (position_sp((0.0, 0.0, 0.0)), 1.2, MavResult.ACCEPTED),
    ],
)
def test_offboard_switch_while_armed_needs_a_stream_with_thrust(
    stream: Inbound | None, stream_s: float, expected: MavResult
) -> None:
    b = make_bench()
    b.ready_to_arm()
    assert b.arm() == MavResult.ACCEPTED
    b.setpoint = stream
    b.run(max(stream_s, 0.05))
    assert b.set_mode(modes.OFFBOARD) == expected
    assert (b.px4.mode == modes.OFFBOARD) == (expected == MavResult.ACCEPTED)


def test_offboard_switch_while_disarmed_is_accepted_without_setpoints() -> None:
    b = make_bench()
    assert b.set_mode(modes.OFFBOARD) == MavResult.ACCEPTED
    assert b.px4.mode == modes.OFFBOARD
    hb = b.px4.heartbeat()
    assert hb.custom_mode == 6 << 16
    # Arming in OFFBOARD without a stream is refused even when everything else is ready.
    b.ready_to_arm()
    assert b.arm() == MavResult.TEMPORARILY_REJECTED
    b.setpoint = attitude_sp(0.2)
    b.run(1.2)
    assert b.arm() == MavResult.ACCEPTED


def test_attitude_setpoint_without_thrust_is_ignored() -> None:
    b = make_bench()
    b.setpoint = attitude_sp(None)
    b.run(1.0)
    assert not b.px4.offboard_signal_ok(b.t)
    assert b.px4.counters["attitude_without_thrust"] >= 25


def test_setpoints_for_another_system_are_ignored() -> None:
    b = make_bench()
    b.setpoint = AttitudeTargetIn(2, 1, 0.0, 7, LEVEL, None, 0.5)
    b.run(1.0)
    assert not b.px4.offboard_signal_ok(b.t)
    assert b.px4.counters["setpoint_wrong_target"] >= 25


def test_attitude_offboard_climbs_and_tilts_as_commanded() -> None:
    b = make_bench()
    fly_up(b, 1.0)
    b.setpoint = attitude_sp(HOVER, _quat(math.radians(10.0), 0.0, 0.0))
    b.run(1.0)
    roll, pitch, _ = quat_to_euler(b.px4.vehicle.state.q_world_body)
    assert math.degrees(roll) == pytest.approx(10.0, abs=1.0)
    assert abs(math.degrees(pitch)) < 1.0
    # Rolling right-wing-down in FLU (positive roll) accelerates the vehicle towards -y (south).
    assert b.px4.vehicle.state.v_world_mps[1] < -0.3


@pytest.mark.parametrize(
    ("action", "mode_after", "armed_after"),
    [(4, modes.AUTO_LAND, True), (5, modes.AUTO_LOITER, True), (7, None, False)],
)
def test_offboard_loss_triggers_com_obl_rc_act_after_com_of_loss_t(
    action: int, mode_after: modes.Px4Mode | None, armed_after: bool
) -> None:
    b = make_bench(param_overrides=(("COM_OBL_RC_ACT", action),))
    fly_up(b, 1.0)
    b.setpoint = None
    b.run(0.9)
    assert b.px4.mode == modes.OFFBOARD
    b.run(0.2)
    assert b.px4.armed == armed_after
    assert b.px4.failsafe == ("offboard_loss" if armed_after else None)
    if mode_after is not None:
        assert b.px4.mode == mode_after
    assert any("no offboard" in text for _, text in b.px4.events)


def test_offboard_loss_lands_and_disarms_then_mode_returns_to_offboard() -> None:
    b = make_bench()
    fly_up(b, 0.8)
    b.setpoint = None
    b.run(1.1)
    assert b.px4.mode == modes.AUTO_LAND
    b.run(8.0)
    assert not b.px4.armed
    assert b.px4.mode == modes.OFFBOARD
    assert b.px4.vehicle.on_ground


# -- land and disarm -------------------------------------------------------------------------


def test_land_descends_at_land_speed_and_disarms_after_touchdown() -> None:
    b = make_bench()
    fly_up(b, 3.0)
    assert b.command(MavCmd.NAV_LAND) == MavResult.ACCEPTED
    assert b.px4.mode == modes.AUTO_LAND
    b.setpoint = None
    b.run(2.5)
    assert b.px4.vehicle.state.v_world_mps[2] == pytest.approx(-0.7, abs=0.07)
    touchdown = landed = None
    while b.px4.armed and b.t < 60.0:
        b.run(0.02)
        if touchdown is None and b.px4.vehicle.on_ground:
            touchdown = b.t
        if landed is None and b.px4.landed:
            landed = b.t
    assert touchdown is not None and landed is not None
    # Landed no sooner than LNDMC_TRIG_TIME (three stages of 1/3 s) after touchdown, and the
    # auto-disarm COM_DISARM_LAND (2 s) after the land detector says landed.
    assert landed - touchdown >= 1.0
    assert b.t - landed == pytest.approx(2.0, abs=0.05)
    assert any(text == "Disarmed by landing" for _, text in b.px4.events)


def test_disarm_refused_in_air_and_forced_disarm_accepted() -> None:
    b = make_bench()
    fly_up(b, 1.0)
    assert b.command(MavCmd.COMPONENT_ARM_DISARM, 0.0) == MavResult.TEMPORARILY_REJECTED
    assert b.px4.armed
    assert "Disarming denied: not landed" in [text for _, text in b.px4.events]
    assert b.command(MavCmd.COMPONENT_ARM_DISARM, 0.0, FORCE_MAGIC) == MavResult.ACCEPTED
    assert not b.px4.armed


def test_normal_disarm_denied_at_touchdown_until_the_land_detector_fires() -> None:
    b = make_bench(param_overrides=(("COM_DISARM_LAND", -1.0),))
    fly_up(b, 0.5)
    b.command(MavCmd.NAV_LAND)
    b.setpoint = None
    while not b.px4.vehicle.on_ground and b.t < 30.0:
        b.run(0.02)
    # On the ground, but PX4's land detector has not said maybe-landed yet: denied.
    assert not b.px4.land_detector.maybe_landed
    assert b.command(MavCmd.COMPONENT_ARM_DISARM, 0.0) == MavResult.TEMPORARILY_REJECTED
    while not b.px4.land_detector.maybe_landed and b.t < 40.0:
        b.run(0.02)
    assert b.px4.armed  # COM_DISARM_LAND < 0: no auto-disarm
    assert b.command(MavCmd.COMPONENT_ARM_DISARM, 0.0) == MavResult.ACCEPTED
    assert not b.px4.armed


def test_armed_without_takeoff_auto_disarms_after_com_disarm_prflt() -> None:
    b = make_bench(param_overrides=(("COM_DISARM_PRFLT", 3.0),))
    b.ready_to_arm()
    b.arm()
    b.run(2.9)
    assert b.px4.armed
    b.run(0.2)
    assert not b.px4.armed


# -- commands --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("command", "params", "target", "expected"),
    [
        (MavCmd.COMPONENT_ARM_DISARM, (1.0,), (3, 1), MavResult.FAILED),
        (MavCmd.COMPONENT_ARM_DISARM, (1.0,), (1, 100), MavResult.FAILED),
        (MavCmd.COMPONENT_ARM_DISARM, (2.0,), (1, 1), MavResult.UNSUPPORTED),
        (MavCmd.COMPONENT_ARM_DISARM, (0.0,), (1, 1), MavResult.ACCEPTED),
        (MavCmd.DO_FLIGHTTERMINATION, (1.0,), (1, 1), MavResult.DENIED),
        (31000, (), (1, 1), MavResult.UNSUPPORTED),
        (MavCmd.REQUEST_MESSAGE, (148.0,), (1, 1), MavResult.ACCEPTED),
        (MavCmd.REQUEST_MESSAGE, (242.0,), (1, 1), MavResult.FAILED),
        (MavCmd.REQUEST_MESSAGE, (12345.0,), (1, 1), MavResult.UNSUPPORTED),
        (MavCmd.SET_MESSAGE_INTERVAL, (31.0, 10000.0), (1, 1), MavResult.ACCEPTED),
        (MavCmd.SET_MESSAGE_INTERVAL, (12345.0, 10000.0), (1, 1), MavResult.FAILED),
        (MavCmd.REQUEST_AUTOPILOT_CAPABILITIES, (1.0,), (1, 77), MavResult.ACCEPTED),
        (MavCmd.DO_SET_MODE, (1.0, 4.0, 9.0), (1, 1), MavResult.TEMPORARILY_REJECTED),
    ],
)
def test_command_results_are_px4s(
    command: int, params: tuple[float, ...], target: tuple[int, int], expected: MavResult
) -> None:
    b = make_bench()
    assert b.command(command, *params, target=target) == expected


def test_land_mode_accepted_even_without_position() -> None:
    b = make_bench()
    fly_up(b, 1.0)
    b.vision = False
    b.run(0.5)
    assert b.set_mode(modes.AUTO_LOITER) == MavResult.TEMPORARILY_REJECTED
    assert b.set_mode(modes.AUTO_LAND) == MavResult.ACCEPTED


def test_set_message_interval_changes_the_stream_rate() -> None:
    b = make_bench()

    def count_attitude(duration_s: float) -> int:
        n = 0
        end = b.t + duration_s
        while b.t < end - 1e-9:
            b.t += DT
            n += sum(isinstance(o, AttitudeQuaternionOut) for o in b.px4.telemetry(b.t))
        return n

    assert count_attitude(1.0) == pytest.approx(50, abs=1)
    b.command(MavCmd.SET_MESSAGE_INTERVAL, 31.0, 1e6 / 10.0)
    assert count_attitude(1.0) == pytest.approx(10, abs=1)
    b.command(MavCmd.SET_MESSAGE_INTERVAL, 31.0, -1.0)
    assert count_attitude(1.0) == 0


def test_telemetry_reports_armed_mode_and_local_position_only_with_vision() -> None:
    b = make_bench()
    out = b.px4.telemetry(b.t)
    assert not any(isinstance(o, LocalPositionOut) for o in out)
    hb = next(o for o in out if isinstance(o, HeartbeatOut))
    assert not hb.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED
    b.ready_to_arm()
    b.arm()
    b.run(1.0)
    out = b.px4.telemetry(b.t)
    hb = next(o for o in out if isinstance(o, HeartbeatOut))
    assert hb.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED
    assert any(isinstance(o, LocalPositionOut) for o in out)


def test_origin_z_jump_shifts_the_local_frame_not_the_world() -> None:
    b = make_bench(origin_z_jump_m=-3.0)
    assert b.px4.p_local_of_world((1.0, 2.0, 0.5)) == (1.0, 2.0, 0.5)
    b.set_origin()
    assert b.px4.p_local_of_world((1.0, 2.0, 0.5)) == (1.0, 2.0, -2.5)
    assert b.px4.p_world_of_local((1.0, 2.0, -2.5)) == (1.0, 2.0, 0.5)


# -- position control (the px4 baseline) -----------------------------------------------------


def test_position_setpoints_fly_the_vehicle_to_the_target() -> None:
    b = make_bench()
    b.ready_to_arm()
    target = (1.0, -0.5, 1.2)
    b.setpoint = position_sp(b.px4.p_local_of_world(target))
    b.run(1.2)
    assert b.set_mode(modes.OFFBOARD) == MavResult.ACCEPTED
    assert b.arm() == MavResult.ACCEPTED
    # PX4's default gains against the paper's heavy drag: a slow, slightly overshooting approach.
    b.run(6.0)
    assert math.dist(b.px4.vehicle.state.p_world_m, target) < 0.15
    b.run(10.0)
    s = b.px4.vehicle.state
    assert math.dist(s.p_world_m, target) < 0.05
    assert math.hypot(*s.v_world_mps) < 0.02


# -- parameters ------------------------------------------------------------------------------


def test_param_set_and_read_with_bytewise_integers() -> None:
    b = make_bench()
    raw = pack_param_value(3, ParamType.INT32)
    out = b.send(ParamSetIn(1, 1, "COM_OBL_RC_ACT", 3, ParamType.INT32, raw))
    assert len(out) == 1 and isinstance(out[0], ParamValueOut)
    assert (out[0].param_id, out[0].value, out[0].param_type) == (
        "COM_OBL_RC_ACT",
        3,
        ParamType.INT32,
    )
    assert b.px4.param("COM_OBL_RC_ACT") == 3
    # A client that sends an INT32 parameter typed REAL32 gets the float's bit pattern, as on PX4.
    b.send(ParamSetIn(1, 1, "COM_OBL_RC_ACT", 4.0, ParamType.REAL32, 4.0))
    assert b.px4.param("COM_OBL_RC_ACT") == 0x40800000
    read = b.send(ParamRequestReadIn(1, 1, "MPC_THR_HOVER", -1))
    assert isinstance(read[0], ParamValueOut) and read[0].value == pytest.approx(HOVER)
    assert b.send(ParamRequestReadIn(1, 1, "NO_SUCH_PARAM", -1)) == []


# -- codec -----------------------------------------------------------------------------------


def _wire(msg: object) -> object:
    """Pack with one MAVLink instance and parse with another, as over a real link."""
    tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    rx = mavlink2.MAVLink(None)
    parsed = rx.parse_buffer(msg.pack(tx))  # type: ignore[attr-defined]
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


@given(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7), st.floats(-3.1, 3.1), st.floats(0.0, 1.0))
@settings(max_examples=50, deadline=None)
def test_attitude_target_decodes_into_enu_flu(
    roll: float, pitch: float, yaw: float, thrust: float
) -> None:
    from groundstation.edges.mavlink.frames import q_enu_flu_to_ned_frd

    q_enu = _quat(roll, pitch, yaw)
    q_ned = q_enu_flu_to_ned_frd(q_enu)
    tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = tx.set_attitude_target_encode(1234, 1, 1, 7, list(q_ned), 0, 0, 0, thrust)
    d = decode(_wire(msg))
    assert isinstance(d, AttitudeTargetIn)
    assert d.thrust == pytest.approx(thrust, abs=1e-6)
    assert d.q_world_body is not None
    dot = abs(sum(a * b for a, b in zip(d.q_world_body, q_enu, strict=True)))
    assert dot == pytest.approx(1.0, abs=1e-5)


def test_attitude_target_with_throttle_ignore_has_no_thrust() -> None:
    tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = tx.set_attitude_target_encode(0, 1, 1, 7 | 64, [1, 0, 0, 0], 0, 0, 0, 0.5)
    d = decode(_wire(msg))
    assert isinstance(d, AttitudeTargetIn) and d.thrust is None


def test_local_position_and_param_value_encode_as_px4() -> None:
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    lp = _wire(encode(LocalPositionOut(1.5, (1.0, 2.0, 3.0), (0.1, 0.2, -0.3)), tx))
    assert (lp.x, lp.y, lp.z) == pytest.approx((2.0, 1.0, -3.0))  # type: ignore[attr-defined]
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((0.2, 0.1, 0.3))  # type: ignore[attr-defined]
    assert lp.time_boot_ms == 1500  # type: ignore[attr-defined]
    pv = _wire(encode(ParamValueOut("COM_OBL_RC_ACT", 4, ParamType.INT32, 30, 1), tx))
    assert pv.param_id == "COM_OBL_RC_ACT"  # type: ignore[attr-defined]
    assert unpack_param_value(pv.param_value, pv.param_type) == 4  # type: ignore[attr-defined]


def test_position_target_yaw_converts_ned_heading_to_enu() -> None:
    tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    # Heading north in NED (yaw 0) is +90 deg in ENU; x north = y east... position swaps too.
    msg = tx.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0b0000_1111_1111_1000 & ~0x400, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0
    )
    d = decode(_wire(msg))
    assert isinstance(d, PositionTargetIn)
    assert d.p_local_m == pytest.approx((2.0, 1.0, 3.0))
    assert d.yaw_rad == pytest.approx(math.pi / 2)
    assert all(math.isnan(v) for v in d.v_world_mps)


# -- the UDP endpoint ------------------------------------------------------------------------


def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def test_link_answers_the_first_peer_and_its_target_and_can_be_impaired() -> None:
    async def scenario() -> None:
        target = _udp_socket()
        first = _udp_socket()
        second = _udp_socket()
        received: list[Received] = []
        link = Px4VehicleLink(
            VehicleLinkConfig(
                bind_host="127.0.0.1", bind_port=0, target_port=target.getsockname()[1]
            ),
            received.append,
        )
        await link.open()
        try:
            addr = link.local_address
            gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            hb = gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)
            link.send(HeartbeatOut(1, 0, SystemStatus.STANDBY))
            await asyncio.sleep(0.05)
            assert target.recv(512)  # before anybody talks: to the target
            first.sendto(hb, addr)
            await asyncio.sleep(0.05)
            second.sendto(hb + b"\x00garbage", addr)
            await asyncio.sleep(0.05)
            assert link.peer == first.getsockname()
            link.send(HeartbeatOut(1, 0, SystemStatus.STANDBY))
            await asyncio.sleep(0.05)
            assert first.recv(512)
            assert target.recv(512)
            second.settimeout(0.1)
            with pytest.raises(TimeoutError):
                second.recv(512)
            assert len(received) == 2
            stats = link.stats()
            assert stats.foreign_address == 1 and stats.bad_data >= 1
            link.set_impairment(LinkImpairment(loss=1.0))
            first.sendto(hb, addr)
            link.send(HeartbeatOut(1, 0, SystemStatus.STANDBY))
            await asyncio.sleep(0.05)
            assert len(received) == 2
            assert link.stats().dropped_out == 1 and link.stats().dropped_in == 1
        finally:
            link.close()
            for s in (target, first, second):
                s.close()

    asyncio.run(scenario())


# -- the wall-clock service (mock/service.py): faults, mocap, control channel -----------------


@dataclass
class FakeSink:
    """Stands in for the zenoh MocapPublisher."""

    poses: list[tuple[int, float, tuple[float, ...], tuple[float, ...]]]
    raw: list[bytes]

    def start(self) -> None:
        pass

    def close(self) -> None:
        pass

    def publish(self, body: str, t_source_s: float, p: object, q: object, seq: int) -> None:
        self.poses.append((seq, t_source_s, tuple(p), tuple(q)))  # type: ignore[arg-type]

    def publish_raw(self, body: str, payload: bytes) -> None:
        self.raw.append(payload)


@pytest.mark.parametrize(
    ("spec", "field", "value", "duration"),
    [
        ("link-loss", "link_down", True, None),
        ("mocap-dropout@2.5", "mocap_dropout", True, 2.5),
        ("packet-loss=0.25", "packet_loss", 0.25, None),
        ("delay=0.05", "link_delay_s", 0.05, None),
        ("wind=0.2,0,-0.1", "wind_force_n", (0.2, 0.0, -0.1), None),
    ],
)
def test_fault_specs_parse(spec: str, field: str, value: object, duration: float | None) -> None:
    from groundstation.mock.service import MockFaults, apply_fault_changes, parse_fault_spec

    changes, dur = parse_fault_spec(spec)
    assert dur == duration
    assert getattr(apply_fault_changes(MockFaults(), changes), field) == value


@pytest.mark.parametrize(
    "spec", ["no-such-fault", "packet-loss=1.5", "delay=-1", "wind=1,2", "mocap-freeze@0"]
)
def test_bad_fault_specs_are_usage_errors(spec: str) -> None:
    from groundstation.errors import UsageError
    from groundstation.mock.service import MockFaults, apply_fault_changes, parse_fault_spec

    with pytest.raises(UsageError):
        changes, _ = parse_fault_spec(spec)
        apply_fault_changes(MockFaults(), changes)


def test_fan_fault_pushes_along_its_axis() -> None:
    from groundstation.mock.faults import MockFaults, RuntimeDisturbance, apply_fault_changes

    d = RuntimeDisturbance(PAPER_VEHICLE.mass_kg, seed=0)
    d.configure(apply_fault_changes(MockFaults(), {"fan": True, "wind": "0,0.1,0"}))
    ax, ay, _ = d.accel_world_mps2(1.0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    assert ax > 0.1  # the default fan blows east across the origin
    assert ay == pytest.approx(0.1 / PAPER_VEHICLE.mass_kg)


def test_service_publishes_mocap_and_plays_mocap_faults() -> None:
    from groundstation.mock.service import MockConfig, MockVehicleService

    sink = FakeSink([], [])

    async def scenario() -> None:
        config = MockConfig(
            link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=9),
            initial_p_world_m=(1.0, 2.0, 0.0),
        )
        service = MockVehicleService(config, mocap_sink=sink)
        await service.start()
        try:
            await asyncio.sleep(0.5)
            n = len(sink.poses)
            service.apply_faults({"mocap_dropout": True})
            await asyncio.sleep(0.2)
            assert len(sink.poses) <= n + 1
            service.apply_faults({"mocap_dropout": False, "mocap_freeze": True})
            await asyncio.sleep(0.2)
            frozen = sink.poses[-5:]
            service.apply_faults({"mocap_freeze": False, "mocap_nan": True})
            await asyncio.sleep(0.1)
            nan_pose = sink.poses[-1]
            service.apply_faults({"mocap_nan": False, "mocap_garbage": True})
            await asyncio.sleep(0.1)
        finally:
            await service.stop()
        # ~120 Hz (a loaded CI machine may lose a few), identity frame: world = mocap.
        assert 40 <= n <= 70
        seqs = [p[0] for p in sink.poses]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert sink.poses[0][2] == pytest.approx((1.0, 2.0, 0.0), abs=0.005)
        assert len({p[2] for p in frozen}) == 1 and len({p[0] for p in frozen}) == len(frozen)
        assert all(math.isnan(c) for c in nan_pose[2])
        assert sink.raw

    asyncio.run(scenario())


def test_control_channel_sets_timed_faults_and_reports_status() -> None:
    from groundstation.mock.service import MockConfig, MockMocapConfig, MockVehicleService
    from groundstation.mock.service import control_request as request

    async def scenario() -> None:
        config = MockConfig(
            link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=9),
            mocap=MockMocapConfig(enabled=False),
            control_port=0,
        )
        service = MockVehicleService(config)
        await service.start()
        loop = asyncio.get_running_loop()
        try:
            port = service.control_port
            assert port is not None
            status = await loop.run_in_executor(None, request, port, {"cmd": "status"})
            assert status["ok"] and status["status"]["mode"] == "POSCTL"
            assert not status["status"]["armed"]
            reply = await loop.run_in_executor(
                None, request, port, {"cmd": "faults", "set": {"link-loss": True}, "for_s": 0.2}
            )
            assert reply["ok"] and reply["faults"]["link_down"]
            assert service.link.impairment.down
            await asyncio.sleep(0.4)
            assert not service.link.impairment.down
            bad = await loop.run_in_executor(
                None, request, port, {"cmd": "faults", "set": {"x": 1}}
            )
            assert not bad["ok"] and "unknown" in bad["error"]
            param = await loop.run_in_executor(
                None, request, port, {"cmd": "param", "name": "COM_OF_LOSS_T", "value": 0.5}
            )
            assert param["ok"] and service.px4.param("COM_OF_LOSS_T") == 0.5
        finally:
            await service.stop()

    asyncio.run(scenario())


# -- PX4 v1.15's rules: offboard check, EKF2 alignment, land detector, estimate, dialect ------


def _stream_attitude(b: Bench, duration_s: float, hz: float = 20.0) -> None:
    """MAVSDK's offboard stream: the same attitude setpoint every 1/hz s."""
    end = b.t + duration_s
    next_sp = b.t
    while b.t < end - 1e-9:
        b.t += DT
        if b.t >= next_sp:
            b.send(attitude_sp(0.3))
            next_sp = b.t + 1.0 / hz
        b.px4.step(b.t)


@pytest.mark.parametrize(("stream_s", "expected"), [(0.5, MavResult.ACCEPTED), (0.0, None)])
def test_mavsdk_offboard_start_half_a_second_after_the_first_setpoint_is_accepted(
    stream_s: float, expected: MavResult | None
) -> None:
    b = make_bench()
    b.ready_to_arm()
    assert b.arm() == MavResult.ACCEPTED
    if stream_s > 0.0:
        _stream_attitude(b, stream_s)
        assert b.set_mode(modes.OFFBOARD) == expected
        assert b.px4.mode == modes.OFFBOARD
    else:
        # One setpoint and the switch in the same instant: commander's 10 Hz check has not seen
        # it yet, so PX4 still has no offboard signal.
        b.send(attitude_sp(0.3))
        assert b.set_mode(modes.OFFBOARD) == MavResult.TEMPORARILY_REJECTED
        _stream_attitude(b, 0.12)
        assert b.set_mode(modes.OFFBOARD) == MavResult.ACCEPTED


def test_offboard_unavailable_once_the_newest_setpoint_is_older_than_com_of_loss_t() -> None:
    b = make_bench()
    b.ready_to_arm()
    assert b.arm() == MavResult.ACCEPTED
    _stream_attitude(b, 0.3)
    b.run(0.9)  # 0.9 s < COM_OF_LOSS_T = 1 s since the last setpoint
    assert b.px4.offboard_available(b.t)
    b.run(0.25)
    assert not b.px4.offboard_available(b.t)
    assert b.set_mode(modes.OFFBOARD) == MavResult.TEMPORARILY_REJECTED


def test_cold_boot_alignment_refuses_arming_until_ekf2_fuses_and_converges() -> None:
    b = make_bench(ekf2_fusion_delay_s=5.0, ev_alignment_s=2.0)
    b.set_origin()
    b.vision = True
    b.run(0.2)
    # PX4 says it is ready long before vision is fused.
    assert any(text == "Ready for takeoff" for _, text in b.px4.events)
    b.run(4.6)  # t = 4.8 s: no vision fused yet
    assert not b.px4.ev_fused(b.t)
    assert b.px4.counters["vision_before_ekf2_alignment"] > 100
    assert not any(isinstance(o, LocalPositionOut) for o in b.px4.telemetry(b.t + 1.0))
    assert b.arm() == MavResult.TEMPORARILY_REJECTED
    texts = [text for _, text in b.px4.events]
    assert "Preflight Fail: No valid local position estimate" in texts
    assert texts[-2] == "Arming denied: Resolve system health failures first"
    b.run(1.0)  # t = 5.8 s: fused since 5.0 s, not yet converged
    assert b.px4.ev_fused(b.t)
    assert b.arm() == MavResult.TEMPORARILY_REJECTED
    assert "Preflight Fail: horizontal position unstable" in [text for _, text in b.px4.events]
    b.run(1.3)  # t = 7.1 s >= 5 + 2
    assert b.arm() == MavResult.ACCEPTED


def _ld_params(trig_time_s: float = 1.0) -> LandDetectorParams:
    return LandDetectorParams(
        trig_time_s=trig_time_s,
        z_vel_max_mps=0.25,
        xy_vel_max_mps=1.5,
        rot_max_radps=math.radians(20.0),
        thr_min=0.08,
        thr_hover=0.5,
        manthr_min=0.08,
    )


def _ld_in(thrust: float, vz: float = 0.0, vz_sp_down: float = 0.7) -> LandDetectorInput:
    return LandDetectorInput(
        armed=True,
        thrust=thrust,
        climb_rate_control=True,
        vz_sp_down_mps=vz_sp_down,
        v_world_mps=(0.0, 0.0, vz),
        w_body_radps=(0.0, 0.0, 0.0),
    )


def test_land_detector_stages_take_a_third_of_lndmc_trig_time_each() -> None:
    ld = LandDetector()
    p = _ld_params(1.5)
    t = 0.0
    # In flight: hover thrust, descending at 0.7 m/s -> every stage drops at once.
    ld.update(t, _ld_in(0.5, vz=-0.7), p)
    ld.update(t, _ld_in(0.5, vz=-0.7), p)  # each stage reads the one before as it was
    assert not (ld.ground_contact or ld.maybe_landed or ld.landed)
    stages: dict[str, float] = {}
    while t < 3.0:
        t += 0.02
        # On the ground, commanded down, thrust at MPC_THR_MIN (what PX4's position control
        # gives once ground contact is seen).
        ld.update(t, _ld_in(0.08), p)
        for name in ("ground_contact", "maybe_landed", "landed"):
            if name not in stages and getattr(ld, name):
                stages[name] = t
    assert stages["ground_contact"] == pytest.approx(0.5, abs=0.03)
    assert stages["maybe_landed"] == pytest.approx(1.0, abs=0.05)
    assert stages["landed"] == pytest.approx(1.5, abs=0.07)
    # Throttle up: no longer landed at once (PX4 takes that as a take-off).
    ld.update(t + 0.02, _ld_in(0.4, vz_sp_down=math.nan), p)
    ld.update(t + 0.04, _ld_in(0.4, vz_sp_down=math.nan), p)
    assert not ld.landed and not ld.maybe_landed


@pytest.mark.parametrize(
    ("thrust", "vz", "vz_sp_down"),
    [(0.25, 0.0, 0.7), (0.08, -0.3, 0.7), (0.08, 0.0, 0.2), (0.08, 0.0, math.nan)],
)
def test_land_detector_needs_low_thrust_no_movement_and_a_commanded_descent(
    thrust: float, vz: float, vz_sp_down: float
) -> None:
    ld = LandDetector()
    p = _ld_params()
    ld.update(0.0, _ld_in(0.5, vz=-0.7), p)
    for k in range(1, 200):
        ld.update(0.02 * k, _ld_in(thrust, vz=vz, vz_sp_down=vz_sp_down), p)
    assert not ld.ground_contact and not ld.landed


def test_ekf2_estimate_lags_by_the_vision_latency_unless_ekf2_ev_delay_matches() -> None:
    v = 1.0  # m/s along x
    latency_s = 0.05

    def run(ev_delay_s: float) -> float:
        ekf = Ekf2Vision(0.0, 0.0, 0.0, 0.4, 0.0, (0.0, 0.0, 0.0), seed=0)
        noise = Ekf2Noise(ev_delay_s, 0.01, 0.1, True, 0.35, False)
        t, next_vision = 0.0, 0.0
        while t < 10.0:
            t += DT
            ekf.predict(t, (0.0, 0.0, 0.0))
            if t >= next_vision:
                # The pose the mocap saw latency_s ago, arriving now.
                sample = VisionSample(t, (v * (t - latency_s), 0.0, 0.0), None, None, None)
                ekf.fuse(sample, noise, (v, 0.0, 0.0))
                next_vision = t + 1.0 / 30.0
        return ekf.estimate()[0][0] - v * t

    lag_m = run(0.0)
    assert lag_m == pytest.approx(-v * latency_s, abs=0.01)
    assert abs(run(latency_s)) < 0.01


def test_ekf2_noise_floor_and_message_covariance_slow_the_correction() -> None:
    def after_step(evp_noise_m: float, std_m: float | None) -> float:
        ekf = Ekf2Vision(0.0, 0.0, 0.0, 0.4, 0.0, (0.0, 0.0, 0.0), seed=0)
        noise = Ekf2Noise(0.0, evp_noise_m, 0.1, True, 0.35, False)
        t = 0.0
        for k in range(40):  # 30 Hz vision: at 0 until 1 s, then a 0.1 m step; 0.3 s after
            t = k / 30.0
            ekf.predict(t, (0.0, 0.0, 0.0))
            z = 0.1 if t >= 1.0 else 0.0
            ekf.fuse(VisionSample(t, (z, 0.0, 0.0), None, std_m, None), noise, (0.0, 0.0, 0.0))
        return ekf.estimate()[0][0]

    fast = after_step(0.01, None)
    slow = after_step(0.1, None)
    assert fast > 0.07
    assert slow < 0.7 * fast
    # A message standard deviation above the floor is used (EKF2_EV_NOISE_MD = 0).
    assert after_step(0.01, 0.1) == pytest.approx(slow, abs=1e-9)
    a_small, _ = alpha_beta_gains(0.35, 0.1, 1.0 / 30.0)
    a_big, _ = alpha_beta_gains(0.35, 0.01, 1.0 / 30.0)
    assert 0.0 < a_small < a_big < 1.0


@pytest.mark.parametrize("evp_noise", [0.1, 0.01])
def test_px4_position_control_flies_on_the_estimate_not_the_truth(evp_noise: float) -> None:
    b = make_bench(param_overrides=(("EKF2_EVP_NOISE", evp_noise),))
    b.ready_to_arm()
    target = (0.0, 0.0, 1.0)
    b.setpoint = position_sp(b.px4.p_local_of_world(target))
    b.run(0.3)
    assert b.set_mode(modes.OFFBOARD) == MavResult.ACCEPTED
    assert b.arm() == MavResult.ACCEPTED
    b.run(15.0)
    p_est, _ = b.px4.ekf2.estimate()
    truth = b.px4.vehicle.state.p_world_m
    # The controller brings the estimate to the target; the truth is off by the estimate's
    # error (the unlearned accelerometer bias against the noise floor).
    assert math.dist(p_est, target) < 0.03
    offset = math.dist(truth, target)
    if evp_noise == 0.1:
        assert offset > 0.015
    else:
        assert offset < 0.01


def test_foreign_dialect_messages_once_a_second_as_valid_mavlink2_frames() -> None:
    b = make_bench()
    ids: list[list[int]] = []
    t = 0.0
    while t < 5.0:
        t += DT
        due = b.px4.foreign_messages(t, 100, 50)
        if due:
            ids.append([m.msg_id for m in due])
    assert len(ids) == pytest.approx(5, abs=1)
    assert all(i == [8, 380, 411] for i in ids)
    # The frame builder makes what pymavlink makes for a message it knows (HEARTBEAT, CRC
    # extra 50), so the unknown ones are framed the same way.
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    known = tx.heartbeat_encode(2, 12, 0, 0, 3).pack(tx)
    hb = ForeignMessage(0, "HEARTBEAT", 50, struct.pack("<IBBBBB", 0, 2, 12, 0, 3, 3))
    assert frame(hb, 0, 1, 1) == known
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    for msg in b.px4.foreign_messages(10.0, 1, 1):
        parsed = rx.parse_buffer(frame(msg, 7, 1, 1))
        assert parsed is not None and len(parsed) == 1
        assert isinstance(parsed[0], mavlink2.MAVLink_unknown)
        raw = bytes(parsed[0].get_msgbuf())
        assert int.from_bytes(raw[7:10], "little") == msg.msg_id
        assert raw[1] == len(raw) - 12  # header 10 + CRC 2, unsigned


def test_foreign_dialect_messages_can_be_switched_off() -> None:
    b = make_bench(foreign_messages=False)
    assert all(not b.px4.foreign_messages(t / 10.0, 0, 0) for t in range(1, 50))


def test_land_detector_without_a_velocity_estimate_needs_8_s_of_minimum_thrust() -> None:
    ld = LandDetector()
    p = _ld_params()
    blind = LandDetectorInput(
        armed=True,
        thrust=0.08,
        climb_rate_control=True,
        vz_sp_down_mps=0.7,
        v_world_mps=None,
        w_body_radps=(0.0, 0.0, 0.0),
    )
    ld.update(0.0, _ld_in(0.5, vz=-0.7), p)
    ld.update(0.0, _ld_in(0.5, vz=-0.7), p)
    t, landed_t = 0.0, None
    while t < 12.0:
        t += 0.02
        ld.update(t, blind, p)
        if landed_t is None and ld.landed:
            landed_t = t
    assert not ld.ground_contact  # vertical movement unknown counts as moving
    # 8 s of minimum thrust, then maybe landed and landed a third of LNDMC_TRIG_TIME each.
    assert landed_t == pytest.approx(8.0 + 2.0 / 3.0, abs=0.1)  # + one 0.02 s update a stage
