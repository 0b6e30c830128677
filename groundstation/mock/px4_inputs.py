"""What the mock PX4 takes in and flies: EKF2's vision intake (estimator type, frame, gate; the
fusion itself in :mod:`~groundstation.core.ekf2`), the offboard setpoint stream (PX4's
``mavlink_receiver.cpp`` publishes offboard_control_mode with every setpoint; commander's
``HealthAndArmingChecks/checks/offboardCheck.cpp`` calls offboard available while the newest is
younger than COM_OF_LOSS_T, and a position setpoint also needs a valid local position), and the
vehicle command of each mode (PX4's flight tasks on
:class:`~groundstation.core.controllers.px4_position.Px4PositionControl`, flown on EKF2's estimate).

A base class of :class:`~groundstation.mock.px4.MockPx4`, whose state it declares.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

from groundstation.core.controllers.px4_position import (
    Px4PositionControl,
    body_z_to_attitude,
    gains_from_params,
)
from groundstation.core.ekf2 import Ekf2Noise, Ekf2Vision, VisionSample
from groundstation.core.rotations import Quat, Vec3, wrap_pi, yaw_of_quat
from groundstation.core.vehicle import (
    IDLE_COMMAND,
    RigidBodyState,
    SimulatedVehicle,
    VehicleCommand,
)
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.px4_modes import AUTO_RTL, AUTO_TAKEOFF, Px4Mode
from groundstation.edges.mavlink.vehicle_messages import (
    AttitudeTargetIn,
    PositionTargetIn,
    VisionPoseIn,
)
from groundstation.edges.mavlink.wire import EstimatorType, Severity
from groundstation.mock.land_detector import LandDetector
from groundstation.mock.px4_config import MockPx4Config
from groundstation.mock.px4_telemetry import Home

SetpointKind = Literal["attitude", "position"]


class Px4Inputs:
    """Vision and setpoint intake, and flying the current mode."""

    _c: MockPx4Config
    _vehicle: SimulatedVehicle
    _armed: bool
    _mode: Px4Mode
    _landed: bool
    _home: Home | None
    _ekf: Ekf2Vision
    _land: LandDetector
    _ev_error_m: float
    _offboard_ok: bool
    _sp_last_t: float | None
    _sp_kind: SetpointKind | None
    _att_sp_q: Quat | None
    _att_sp_thrust: float
    _pos_sp: PositionTargetIn | None
    _pos_ctl: Px4PositionControl
    _hold_p_world: Vec3
    _hold_yaw: float
    _yaw_sp: float
    _rtl_landing: bool

    def param(self, name: str) -> float | int:
        raise NotImplementedError

    def position_valid(self, t_s: float) -> bool:
        raise NotImplementedError

    def p_world_of_local(self, p_local_m: Vec3) -> Vec3:
        raise NotImplementedError

    def _count(self, key: str) -> None:
        raise NotImplementedError

    def _event(self, t_s: float, text: str, severity: Severity | None = None) -> None:
        raise NotImplementedError

    def _addressed(self, target_system: int, target_component: int) -> bool:
        raise NotImplementedError

    def _enter_mode(self, t_s: float, mode: Px4Mode, *, user: bool) -> None:
        raise NotImplementedError

    def ev_fused(self, t_s: float) -> bool:
        """External vision is being fused at ``t_s``."""
        return self._ekf.fused(t_s)

    def ev_aligned(self, t_s: float) -> bool:
        """Vision fused and EKF2's estimate converged (its pre-flight checks pass)."""
        return self._ekf.converged(t_s)

    def offboard_signal_ok(self, t_s: float) -> bool:
        """offboardCheck.cpp: the newest setpoint is younger than COM_OF_LOSS_T, and a position
        setpoint has a valid local position to fly on."""
        if self._sp_last_t is None or t_s - self._sp_last_t > float(self.param("COM_OF_LOSS_T")):
            return False
        return self._sp_kind != "position" or self.position_valid(t_s)

    def offboard_available(self, t_s: float) -> bool:
        """What commander's last health check (10 Hz) found: a mode switch to OFFBOARD or
        arming in it needs this, and nothing more (no minimum stream time)."""
        return self._offboard_ok

    def _nav_state(self, t_s: float) -> RigidBodyState:
        """The state PX4's controllers fly on: the true attitude and rates (attitude estimation
        is not modelled) with EKF2's position and velocity."""
        s = self._vehicle.state
        if not self._c.require_vision:
            return s
        p, v = self._ekf.estimate()
        return replace(s, p_world_m=p, v_world_mps=v)

    def _ekf_noise(self) -> Ekf2Noise:
        return Ekf2Noise(
            ev_delay_s=float(self.param("EKF2_EV_DELAY")) * 1e-3,
            evp_noise_m=float(self.param("EKF2_EVP_NOISE")),
            evv_noise_mps=float(self.param("EKF2_EVV_NOISE")),
            noise_from_message=int(self.param("EKF2_EV_NOISE_MD")) == 0,
            acc_noise_mps2=float(self.param("EKF2_ACC_NOISE")),
            fuse_velocity=bool(int(self.param("EKF2_EV_CTRL")) & 0b100),
        )

    def _on_attitude_target(self, t_s: float, msg: AttitudeTargetIn) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("setpoint_wrong_target")
            return
        if msg.thrust is None:
            # Recent PX4 ignores attitude setpoints that carry no thrust.
            self._count("attitude_without_thrust")
            return
        if msg.q_world_body is None and msg.w_body_radps is None:
            self._count("attitude_setpoint_invalid")
            return
        if msg.q_world_body is not None:
            self._att_sp_q = msg.q_world_body
        elif self._att_sp_q is None:
            self._att_sp_q = self._vehicle.state.q_world_body
        self._att_sp_thrust = min(1.0, max(0.0, msg.thrust))
        self._setpoint_seen(t_s, "attitude")

    def _on_position_target(self, t_s: float, msg: PositionTargetIn) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self._count("setpoint_wrong_target")
            return
        if not msg.frame_supported:
            self._count("position_setpoint_frame_unsupported")
            return
        values = (*msg.p_local_m, *msg.v_world_mps, *msg.a_world_mps2)
        if all(math.isnan(v) for v in values) and math.isnan(msg.yaw_rate_radps):
            self._count("position_setpoint_empty")
            return
        if self._sp_kind != "position":
            self._pos_ctl.reset()
        self._pos_sp = msg
        self._setpoint_seen(t_s, "position")

    def _setpoint_seen(self, t_s: float, kind: SetpointKind) -> None:
        # mavlink_receiver.cpp publishes offboard_control_mode (timestamp now) with every
        # setpoint it accepts, whatever the current mode.
        self._sp_last_t = t_s
        self._sp_kind = kind

    def _on_vision(self, t_s: float, msg: VisionPoseIn) -> None:
        if msg.estimator_type not in (
            EstimatorType.VISION,
            EstimatorType.VIO,
            EstimatorType.UNKNOWN,
        ):
            # PX4 routes MOCAP-typed odometry to vehicle_mocap_odometry, which EKF2 ignores.
            self._count(f"vision_ignored_estimator_type:{msg.estimator_type}")
            return
        if not msg.frame_supported:
            self._count("vision_ignored_frame")
            return
        if not all(math.isfinite(c) for c in msg.p_vision_m):
            self._count("vision_not_finite")
            return
        if int(self.param("EKF2_EV_CTRL")) & 0b11 == 0:
            self._count("vision_position_fusion_disabled")
            return
        # The vision frame is the lab's world frame (in NED on the wire), not PX4's local frame,
        # which may have jumped in z when the origin was set; EKF2 absorbs that offset.
        err = math.dist(self._vehicle.state.p_world_m, msg.p_vision_m)
        if self._c.ev_gate_m > 0.0 and err > self._c.ev_gate_m:
            # Stands in for EKF2's innovation gate, which finds a wrong frame once the vehicle
            # moves against its IMU; the mock's IMU is the truth, so it checks at once.
            self._count("vision_rejected_gate")
            return
        sample = VisionSample(
            t_s, msg.p_vision_m, msg.v_world_mps, msg.position_std_m, msg.velocity_std_mps
        )
        result = self._ekf.fuse(sample, self._ekf_noise(), self._vehicle.state.v_world_mps)
        if result == "waiting":
            self._count("vision_before_ekf2_alignment")
            return
        if result == "started":
            self._event(t_s, "EV fusion started: position reset to vision", Severity.INFO)
        self._ev_error_m = err

    def _flight_command(self, t_s: float, dt: float) -> VehicleCommand:
        if not self._armed:
            return IDLE_COMMAND
        s = self._nav_state(t_s)
        mode = self._mode
        nan3: Vec3 = (math.nan, math.nan, math.nan)
        if mode == modes.OFFBOARD:
            if self._sp_kind == "attitude" and self._att_sp_q is not None:
                return VehicleCommand(self._att_sp_q, self._att_sp_thrust)
            if self._sp_kind == "position" and self._pos_sp is not None:
                return self._fly_position_setpoint(dt, s, self._pos_sp)
            return IDLE_COMMAND
        if mode == modes.AUTO_LAND or (mode == AUTO_RTL and self._rtl_landing):
            return self._fly_land(dt, s)
        if mode == AUTO_RTL:
            assert self._home is not None
            home = self.p_world_of_local(self._home.p_local_m)
            target: Vec3 = (home[0], home[1], self._hold_p_world[2])
            if math.hypot(s.p_world_m[0] - home[0], s.p_world_m[1] - home[1]) < 0.3:
                self._rtl_landing = True
                self._hold_p_world = s.p_world_m
            return self._pos_ctl.update(
                dt,
                s.p_world_m,
                s.v_world_mps,
                target,
                nan3,
                nan3,
                self._hold_yaw,
                gains_from_params(self.param),
            )
        if mode == AUTO_TAKEOFF:
            home_up = self.p_world_of_local(self._home.p_local_m)[2] if self._home else 0.0
            z_target = home_up + float(self.param("MIS_TAKEOFF_ALT"))
            gains = replace(
                gains_from_params(self.param), z_vel_max_up_mps=float(self.param("MPC_TKO_SPEED"))
            )
            target = (self._hold_p_world[0], self._hold_p_world[1], z_target)
            if abs(s.p_world_m[2] - z_target) < 0.1:
                self._enter_mode(t_s, modes.AUTO_LOITER, user=True)
            return self._pos_ctl.update(
                dt, s.p_world_m, s.v_world_mps, target, nan3, nan3, self._hold_yaw, gains
            )
        # Hold: LOITER and, with no RC, every manual mode.
        if self._landed:
            return IDLE_COMMAND
        return self._pos_ctl.update(
            dt,
            s.p_world_m,
            s.v_world_mps,
            self._hold_p_world,
            nan3,
            nan3,
            self._hold_yaw,
            gains_from_params(self.param),
        )

    def _fly_land(self, dt: float, s: RigidBodyState) -> VehicleCommand:
        if self._landed:
            return IDLE_COMMAND
        if self._land.ground_contact or self._land.maybe_landed:
            # MulticopterPositionControl: flying but ground contact -> an empty setpoint with a
            # large downward acceleration (thrust to MPC_THR_MIN) and the integrators reset, so
            # the land detector can see maybe-landed.
            self._pos_ctl.reset()
            level = body_z_to_attitude((0.0, 0.0, 1.0), yaw_of_quat(s.q_world_body))
            return VehicleCommand(level, float(self.param("MPC_THR_MIN")))
        nan = math.nan
        return self._pos_ctl.update(
            dt,
            s.p_world_m,
            s.v_world_mps,
            (self._hold_p_world[0], self._hold_p_world[1], nan),
            (nan, nan, -float(self.param("MPC_LAND_SPEED"))),
            (nan, nan, nan),
            self._hold_yaw,
            gains_from_params(self.param),
        )

    def _fly_position_setpoint(
        self, dt: float, s: RigidBodyState, sp: PositionTargetIn
    ) -> VehicleCommand:
        p_world = self.p_world_of_local(sp.p_local_m)
        if math.isfinite(sp.yaw_rad):
            self._yaw_sp = sp.yaw_rad
        elif math.isfinite(sp.yaw_rate_radps):
            self._yaw_sp = wrap_pi(self._yaw_sp + sp.yaw_rate_radps * dt)
        return self._pos_ctl.update(
            dt,
            s.p_world_m,
            s.v_world_mps,
            p_world,
            sp.v_world_mps,
            sp.a_world_mps2,
            self._yaw_sp,
            gains_from_params(self.param),
        )
