"""Pose estimator: per-axis constant-velocity Kalman filter on mocap positions.

Per world axis, state (p, v), model p' = v, v' = white acceleration of spectral density
``accel_psd`` ((m/s^2)^2 / Hz), measurement p with std ``position_std_m``. The three axes share
one covariance (same model, same sample times), so it is propagated once. Attitude is the newest
pose's (mocap attitude is far better than anything we would filter it with here).
:meth:`estimate` predicts to any later instant: the control tick's, so the controller acts on the
state at the moment its setpoint is computed, not at the moment the pose was taken.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.signals import Estimate, PoseSample


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model of the Kalman filter."""

    position_std_m: float = 0.001
    """Mocap position noise, 1-sigma, m."""
    accel_psd: float = 4.0
    """Process noise: white-acceleration spectral density, (m/s^2)^2/Hz."""
    initial_velocity_std_mps: float = 1.0
    """1-sigma of the velocity before the second pose, m/s."""


class PoseEstimator:
    """Feeds on poses (in time order), answers estimates at any later instant."""

    def __init__(self, config: EstimatorConfig) -> None:
        self._c = config
        self.reset()

    def reset(self) -> None:
        """Forget everything (the next pose initializes the filter)."""
        self._t: float | None = None
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._P11 = self._P12 = self._P22 = 0.0
        self._q_world_body = np.array([1.0, 0.0, 0.0, 0.0])

    @property
    def initialized(self) -> bool:
        """True once a pose has been taken."""
        return self._t is not None

    @property
    def velocity_std_mps(self) -> float | None:
        """1-sigma of the velocity estimate per axis (sqrt of the filter's P22), m/s; None
        before the first pose."""
        return None if self._t is None else float(np.sqrt(self._P22))

    @property
    def last_pose_t_s(self) -> float | None:
        """Stamp of the newest pose taken, s."""
        return self._t

    def update(self, pose: PoseSample) -> bool:
        """Take a pose; returns False (and ignores it) if it is not newer than the last one."""
        c = self._c
        if self._t is None:
            self._t = pose.t_s
            self._p = [float(x) for x in pose.p_world_m]
            self._v = [0.0, 0.0, 0.0]
            self._P11 = c.position_std_m**2
            self._P12 = 0.0
            self._P22 = c.initial_velocity_std_mps**2
            self._q_world_body = pose.q_world_body
            return True
        dt = pose.t_s - self._t
        if dt <= 0.0:
            return False
        q = c.accel_psd
        # Predict: F = [[1, dt], [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]].
        p11 = self._P11 + 2 * dt * self._P12 + dt * dt * self._P22 + q * dt**3 / 3
        p12 = self._P12 + dt * self._P22 + q * dt * dt / 2
        p22 = self._P22 + q * dt
        s = p11 + c.position_std_m**2
        k1, k2 = p11 / s, p12 / s
        # Per axis: predicted p~ = p + dt v, innovation r = z - p~, p = p~ + k1 r, v = v + k2 r.
        # Written out for the three axes: this runs on every pose (120 Hz), where a loop's
        # indexing cost more than its arithmetic.
        z0, z1, z2 = pose.p_world_m.tolist()
        (p0, p1, p2), (v0, v1, v2) = self._p, self._v
        p0, p1, p2 = p0 + dt * v0, p1 + dt * v1, p2 + dt * v2
        r0, r1, r2 = z0 - p0, z1 - p1, z2 - p2
        self._p = [p0 + k1 * r0, p1 + k1 * r1, p2 + k1 * r2]
        self._v = [v0 + k2 * r0, v1 + k2 * r1, v2 + k2 * r2]
        self._P11 = (1 - k1) * p11
        self._P12 = (1 - k1) * p12
        self._P22 = p22 - k2 * p12
        self._t = pose.t_s
        self._q_world_body = pose.q_world_body
        return True

    def estimate(self, t_s: float) -> Estimate | None:
        """State predicted to ``t_s`` (constant velocity); None before the first pose."""
        if self._t is None:
            return None
        dt = t_s - self._t
        # p + dt v on floats, then one array: numpy's per-call overhead on 3-vectors would be most
        # of this call's cost on every control tick.
        (px, py, pz), (vx, vy, vz) = self._p, self._v
        return Estimate(
            t_s=t_s,
            p_world_m=np.array([px + dt * vx, py + dt * vy, pz + dt * vz]),
            v_world_mps=np.array(self._v),
            q_world_body=self._q_world_body,
        )
