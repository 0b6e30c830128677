"""PX4's side of the ``px4`` baseline in the fast sim: EKF2's vision estimate and PX4's position
control, flying the newest position/velocity/acceleration setpoint the ground station sent.

What the live service does with ``--controller px4`` (``live/tick.py``): every control tick it
sends the reference sampled at the tick (position, velocity and acceleration feed-forward, yaw)
as SET_POSITION_TARGET_LOCAL_NED, and forwards each mocap pose as ODOMETRY with its estimator's
velocity and 1-sigma (``live/vision.py``). On the vehicle, EKF2 fuses the vision
(``core/ekf2.py``, the mock PX4's estimator) and mc_pos_control runs PX4's cascade
(``core/controllers/px4_position.py``) at :data:`PX4_POSITION_RATE_HZ` on EKF2's position and
velocity (the true attitude, as in the mock) and hands its attitude and thrust to the attitude
loop. Both are the mock's code, with the mock's IMU model and the EKF2 parameters a lab sets
(README "Flying a real PX4"): vision noise floor EKF2_EVP_NOISE 0.01 m, EKF2_EV_DELAY the mocap
latency, vision velocity fused. EKF2 is taken as aligned when the trial starts (in the lab,
arming waits for that), so fusion starts with the first pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation.core.controllers.px4_position import (
    PX4_POSITION_RATE_HZ,
    Px4PositionControl,
    default_gains,
)
from groundstation.core.ekf2 import Ekf2Noise, Ekf2Vision, VisionSample
from groundstation.core.params import VehicleParams
from groundstation.core.rotations import Vec3
from groundstation.core.signals import FloatArray, PoseSample, ReferenceSample
from groundstation.core.vehicle import RigidBodyState, VehicleCommand


@dataclass(frozen=True)
class Px4OnboardConfig:
    """PX4's estimator and position-control settings the sim's ``px4`` baseline flies with."""

    rate_hz: float = PX4_POSITION_RATE_HZ
    """Position-control rate, Hz (mc_pos_control's 50 Hz)."""
    evp_noise_m: float = 0.01
    """EKF2_EVP_NOISE, m (the lab value; PX4's default 0.1 m makes the estimate wander)."""
    evv_noise_mps: float = 0.1
    """EKF2_EVV_NOISE, m/s (PX4's default)."""
    acc_noise_mps2: float = 0.35
    """EKF2_ACC_NOISE, m/s^2 (PX4's default)."""
    ev_timeout_s: float = 0.4
    """Vision fusion stops this long after the last sample, s (the mock's)."""
    imu_noise_mps2: float = 0.05
    """White accelerometer noise of the IMU, 1-sigma, m/s^2 (the mock's)."""
    imu_bias_mps2: Vec3 = (0.02, -0.015, 0.01)
    """Residual accelerometer bias, world ENU, m/s^2 (the mock's)."""


class Px4Onboard:
    """EKF2 + mc_pos_control on virtual time: feed vision with :meth:`on_vision`, setpoints
    with :meth:`set_setpoint`, and call :meth:`step` every ``1 / rate_hz``."""

    def __init__(
        self,
        config: Px4OnboardConfig,
        params: VehicleParams,
        ev_delay_s: float,
        position_std_m: float,
        seed: int,
        t0_s: float = 0.0,
    ) -> None:
        self.config = config
        self._gains = default_gains(params.hover_throttle)
        self._noise = Ekf2Noise(
            ev_delay_s=ev_delay_s,
            evp_noise_m=config.evp_noise_m,
            evv_noise_mps=config.evv_noise_mps,
            noise_from_message=True,
            acc_noise_mps2=config.acc_noise_mps2,
            fuse_velocity=True,
        )
        self._position_std_m = position_std_m
        self.ekf = Ekf2Vision(
            t0_s, 0.0, 0.0, config.ev_timeout_s, config.imu_noise_mps2, config.imu_bias_mps2, seed
        )
        self.cascade = Px4PositionControl()
        self._setpoint: ReferenceSample | None = None
        self._t_last: float | None = None
        self._v_last: Vec3 = (0.0, 0.0, 0.0)

    def on_vision(
        self,
        t_arrival_s: float,
        pose: PoseSample,
        v_world_mps: Vec3 | None,
        velocity_std_mps: float | None,
        v_true_world_mps: Vec3,
    ) -> None:
        """One ODOMETRY as the ground station sends it: the mocap pose, its estimator's
        velocity and 1-sigma; ``v_true_world_mps`` seeds EKF2's velocity when fusion starts."""
        p = pose.p_world_m
        sample = VisionSample(
            t_arrival_s,
            (float(p[0]), float(p[1]), float(p[2])),
            v_world_mps,
            self._position_std_m,
            velocity_std_mps,
        )
        self.ekf.fuse(sample, self._noise, v_true_world_mps)

    def set_setpoint(self, reference: ReferenceSample) -> None:
        """The newest position target (PX4 holds it until the next)."""
        self._setpoint = reference

    def step(self, t_s: float, state: RigidBodyState) -> VehicleCommand | None:
        """EKF2's prediction to ``t_s`` (the IMU sees the true acceleration since the last
        step), then one cascade step on its estimate; None until vision is fused and a
        setpoint has come (the vehicle keeps its command)."""
        v = state.v_world_mps
        if self._t_last is not None and t_s > self._t_last:
            dt = t_s - self._t_last
            a = (
                (v[0] - self._v_last[0]) / dt,
                (v[1] - self._v_last[1]) / dt,
                (v[2] - self._v_last[2]) / dt,
            )
            self.ekf.predict(t_s, a)
        dt_step = 1.0 / self.config.rate_hz if self._t_last is None else t_s - self._t_last
        self._t_last, self._v_last = t_s, v
        sp = self._setpoint
        if sp is None or not self.ekf.fused(t_s):
            return None
        p_est, v_est = self.ekf.estimate()
        return self.cascade.update(
            dt_step,
            p_est,
            v_est,
            _vec3(sp.p_world_m),
            _vec3(sp.v_world_mps),
            _vec3(sp.a_world_mps2),
            sp.yaw_rad,
            self._gains,
        )

    def estimate_offset_m(self, p_world_m: Vec3) -> float:
        """Distance from EKF2's position to ``p_world_m`` (the ground station's estimate), m."""
        p, _ = self.ekf.estimate()
        return math.dist(p, p_world_m)


def _vec3(a: FloatArray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))
